"""Command-line overrides for example scripts: `--key value` for any known key, `--config file.yaml`, `--resume`.

Precedence: the script's kwargs dict < the YAML file < the command line. On `--resume FOLDER` the base is the
folder's config.json instead of the script's dict (command-line keys, e.g. a larger max_iteration, still apply), and
so is a run's config.json given as `--config` (a file with every derived key, `algorithm` and `env_id`).
"""
from __future__ import annotations

import argparse
import json
import os
import re
import sys
from typing import Any, Callable, Collection, Sequence

import yaml

from gops_dsacd.utils.config import (KEYS, RAY_DEFAULTS, RAY_TRAINERS, TYPE_WORDS, ConfigError, config_errors,
                                     import_plugins, keys_read_by, raise_config_errors, unknown_key_message,
                                     unread_algorithm_keys, validate_config)
from gops_dsacd.utils.init_args import DERIVED_KEYS, TRAINING_DEFAULTS, load_config

TRUE_WORDS, FALSE_WORDS = {"true", "1", "yes", "on"}, {"false", "0", "no", "off"}
NONE_WORDS = {"none", "null"}


def parse_value(key: str, text: str) -> Any:
    """Turn a command-line string into the key's type ("false" is False, "256,256" is [256, 256])."""
    spec = KEYS[key]
    low = text.strip().lower()
    if low in NONE_WORDS and (spec.optional or spec.type == "any"):
        return None
    try:
        if spec.type == "bool":
            if low in TRUE_WORDS:
                return True
            if low in FALSE_WORDS:
                return False
            raise ValueError
        if spec.type == "int":
            return int(text)
        if spec.type == "float":
            return float(text)
        if spec.type in ("int_list", "str_list"):  # 256,256 or [256, 256]; collision,off_road
            item = int if spec.type == "int_list" else str
            parsed = yaml.load(text if text.strip().startswith("[") else f"[{text}]", Loader=_YamlLoader)
            if not isinstance(parsed, list) or not all(isinstance(v, item) for v in parsed):
                raise ValueError
            return parsed
        if spec.type in ("dict", "any"):
            parsed = yaml.load(text, Loader=_YamlLoader)  # 1e-3 a number, as in a --config file
            glued = [k for k, v in parsed.items() if isinstance(k, str) and ":" in k and v is None] \
                if isinstance(parsed, dict) else []
            if glued:  # YAML reads {a:1} as the key "a:1" with no value: the space after the colon is missing
                raise ConfigError(f"--{key} {text!r}: {glued[0]!r} reads as a key without a value; write a space "
                                  f"after the colon, e.g. {{{glued[0].replace(':', ': ', 1)}}}")
            if key == "plugins" and isinstance(parsed, str):  # --plugins my_pkg.register[,other]: a list too
                return [m.strip() for m in parsed.split(",") if m.strip()]
            return parsed
        return text
    except yaml.YAMLError as exc:
        problem = getattr(exc, "problem", None)
        raise ConfigError(f"--{key} {text!r} is not {_words(spec.type)}" + (f": {problem}" if problem else "")) \
            from None
    except ConfigError:
        raise
    except ValueError:
        raise ConfigError(f"--{key} {text!r} is not {_words(spec.type)}") from None


def _words(t: str) -> str:
    return {"bool": "true or false", "int": "an integer", "float": "a number",
            "int_list": "a list of integers like 256,256", "str_list": "a list of names like collision,off_road",
            "dict": "a YAML mapping"}.get(t, t)


def join_negative_values(argv: Sequence[str], keys: Collection[str] = KEYS) -> list[str]:
    """`--key -1,1` -> `--key=-1,1` for the given option names (default: the config keys): argparse takes a value
    that starts with "-" and is not a plain negative number (a list like the mirror signs) for an option name."""
    out: list[str] = []
    for tok in argv:
        if out and out[-1].startswith("--") and "=" not in out[-1] and out[-1][2:] in keys \
                and re.fullmatch(r"-\d[\d.eE+-]*(,\s*-?\d[\d.eE+-]*)*", tok):
            out[-1] = f"{out[-1]}={tok}"
        else:
            out.append(tok)
    return out


# keys whose default changed after runs were made that did not record them: (algorithm, the earlier default), so
# that --resume of such a run continues it under the rule it started with (train.py now records them)
EARLIER_DEFAULTS: dict[str, tuple[str, Any]] = {"value_target_statistics": ("DSACD", "copy")}


class _YamlLoader(yaml.SafeLoader):
    """YAML 1.1 reads 1e-3 (no dot, or an unsigned exponent) as a string; YAML 1.2 and Python read it as a number,
    and so do we, so that a value means the same in a --config file as on the command line. A key given twice in
    one mapping is refused (PyYAML keeps the last one silently)."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict:
        if isinstance(node, yaml.MappingNode):
            self.flatten_mapping(node)  # merge keys (<<: *anchor) first, as SafeLoader does
        seen: set = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            try:
                duplicate = key in seen
                seen.add(key)
            except TypeError:  # an unhashable key, e.g. a list: a YAML error, not a traceback
                raise yaml.constructor.ConstructorError(None, None, "a list or mapping cannot be a mapping key",
                                                        key_node.start_mark) from None
            if duplicate:
                raise yaml.constructor.ConstructorError(None, None, f"key {key!r} is given twice",
                                                        key_node.start_mark)
        return super().construct_mapping(node, deep)


_YamlLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float", re.compile(r"^[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"), list("-+0123456789"))


def load_yaml(path: str) -> Any:
    """The file's content; a missing or unreadable file, bad YAML or a key given twice stop with a ConfigError."""
    try:
        with open(path) as f:
            return yaml.load(f, Loader=_YamlLoader)
    except OSError as exc:
        raise ConfigError(f"--config {path!r}: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"--config {path!r} is not valid YAML: {' '.join(str(exc).split())[:300]}") from None


def _key_help(key: str, defaults: dict[str, Any]) -> str:
    """--help's line for a key: its meaning, what it allows, and the value the script sets."""
    s = KEYS[key]
    parts = [p for p in (s.doc, f"allowed: {s.allowed}" if s.allowed else "") if p]
    parts.append(f"this script: {defaults[key]!r}" if key in defaults else "not set by this script")
    return "; ".join(parts)


def _import_named_plugins(defaults: dict[str, Any], argv: list[str]) -> list[str]:
    """Import the `plugins` that the script, --plugins, the --config file or the --resume run name, before the
    parser is built from KEYS: their register_keys() calls add command-line flags. Returns them all, in order,
    once each: the run records every one (a --plugins that replaced the resumed run's list left a config.json that
    no longer rebuilt the run, whose names the dropped module registers)."""
    pre = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    for flag in ("--config", "--resume", "--plugins"):
        pre.add_argument(flag)
    ns, _ = pre.parse_known_args(argv)
    named = [defaults.get("plugins")]
    if ns.plugins is not None:
        named.append(parse_value("plugins", ns.plugins))
    try:
        if ns.config:
            from_file = load_yaml(ns.config)
            named.append(from_file.get("plugins") if isinstance(from_file, dict) else None)
        if ns.resume and os.path.isfile(os.path.join(ns.resume, "config.json")):
            named.append(load_config(ns.resume).get("plugins"))
    except ConfigError:  # an unreadable file is reported by the parse proper, after --help has had its say
        pass
    imported: list[str] = []
    for modules in named:
        import_plugins(modules)
        imported += [m for m in modules or () if m not in imported]
    return imported


def parse_args(defaults: dict[str, Any], argv: Sequence[str] | None = None) -> dict[str, Any]:
    argv = join_negative_values(sys.argv[1:] if argv is None else argv)
    if "--" in argv:  # argparse reads what follows as positionals, and there are none: "--seed" was reported unknown
        rest = argv[argv.index("--") + 1:]
        raise ConfigError(f"'--' ends the options, and this script takes no other arguments: put "
                          f"{' '.join(rest) or 'the keys'} before it (or drop the '--')")
    plugins = _import_named_plugins(defaults, argv)
    parser = argparse.ArgumentParser(description="Train with the kwargs of this script; any key can be overridden.",
                                     epilog="Example: --max_iteration 2000 --seed 3 --policy_hidden_sizes 64,64",
                                     allow_abbrev=False)  # --max_iter must not silently mean --max_iteration
    parser.add_argument("--config", help="YAML file of key: value overrides")
    parser.add_argument("--resume", help="results folder of an earlier run to continue from its checkpoint")
    parser.add_argument("--list_keys", action="store_true",
                        help="print every known key (type, allowed values, meaning, the value this command runs "
                             "with: the script's, --config's, the command line's or the default) and exit")
    user_keys = sorted(k for k, s in KEYS.items() if not s.derived)
    for key in user_keys:
        parser.add_argument(f"--{key}", dest=key, default=None, metavar=KEYS[key].type.upper(),
                            help=_key_help(key, defaults).replace("%", "%%"))
    ns, unknown = parser.parse_known_args(argv)
    if ns.list_keys:  # the listing comes even where the command has an error (the unknown-key one sends users here)
        try:
            args, error = _command_args(ns, unknown, defaults, user_keys), ""
        except ConfigError as exc:
            args, error = dict(defaults), str(exc)
        _list_keys(args, user_keys, error)
        raise SystemExit(0)
    args = _command_args(ns, unknown, defaults, user_keys)
    if plugins:  # the command's own list first, then any other module imported above
        args["plugins"] = [*(args.get("plugins") or ()), *(m for m in plugins if m not in (args.get("plugins") or ()))]
    return args


def merge_env_kwargs(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    """env_kwargs given on top of a script's (or a run's): each key replaces the base's, a mapping value
    (reward_weights, style_probs) updates the base's mapping entry by entry, and null drops a key (or an entry),
    leaving it to the env's default. (A whole replacement dropped the script's other keys without a word: a
    crossroads script's lateral weight of 1.0 went back to the env's 0.1.)"""
    out = dict(base)
    for key, value in override.items():
        prev = out.get(key)
        if value is None:
            out.pop(key, None)
        elif isinstance(value, dict):  # null entries dropped here too, with or without a base mapping
            out[key] = {k: v for k, v in {**(prev if isinstance(prev, dict) else {}), **value}.items()
                        if v is not None}
        else:
            out[key] = value
    return out


def _command_args(ns: argparse.Namespace, unknown: list[str], defaults: dict[str, Any],
                  user_keys: list[str]) -> dict[str, Any]:
    """The kwargs of the parsed command: the script's dict (or --resume's run), --config, then the command line."""
    flags = [u for u in unknown if u.startswith("--")]
    if unknown and not flags:
        raise ConfigError(f"unexpected command-line argument {unknown[0]!r}")
    if ns.resume:
        run = _resumable_config(ns.resume)
        args = run_args(run)
        args["resume_from"] = os.path.abspath(ns.resume)
        args["save_folder"] = os.path.abspath(ns.resume)
    else:
        args = dict(defaults)
    base_env_kwargs = (args.get("env_id"), args.get("env_kwargs"))  # what a --config or --env_kwargs goes over
    file_env_kwargs = None  # a plain --config file's env_kwargs, as it gives them
    source = "the run's" if ns.resume else "the script's"
    if ns.config:
        from_file = load_yaml(ns.config) or {}
        if not isinstance(from_file, dict):
            raise ConfigError(f"--config {ns.config!r} must hold a mapping of key: value, got {type(from_file).__name__}")
        a_run_s = all(k in from_file for k in (*DERIVED_KEYS, "algorithm", "env_id"))
        if ns.resume and a_run_s:  # its save_folder was then blamed as if given on the command line
            raise ConfigError(f"--config {ns.config} is a run's config.json, with --resume {ns.resume}, whose own "
                              "config.json is read already; allowed: --resume alone, with flags (or a --config "
                              "file) of only the keys to change")
        if ns.resume and "save_folder" in from_file:
            raise ConfigError(f"--config {ns.config} sets save_folder={from_file['save_folder']!r} with --resume "
                              f"{ns.resume}: a resumed run continues in its own folder; leave save_folder out of "
                              "the file")
        if not ns.resume and a_run_s:
            # a run's config.json (it records the keys derived from its env): that run again, as --resume reads
            # it, not the script's dict with the file on top. Keys the file lacks take the defaults the run had
            # (EARLIER_DEFAULTS, then today's), never the script's, and the env derives its own keys again.
            args = run_args(from_file)
            # a new run, in a folder of its own: the file's save_folder is that run's (a run moved elsewhere had
            # its old path made again and trained into)
            dropped = args.pop("save_folder", None)
            if dropped is not None and getattr(ns, "save_folder", None) is None:  # said, not only in the README
                print(f"note: --config {ns.config} is a run's config.json: this is a new run in a new folder, not "
                      f"{dropped} (continue that run with --resume <its folder>)", file=sys.stderr)
            env_id = getattr(ns, "env_id", None)
            if env_id is not None and getattr(ns, "env_kwargs", None) is None \
                    and parse_value("env_id", env_id) != from_file["env_id"]:
                args["env_kwargs"] = {}  # the file's env_kwargs (its env's defaults too) belong to its own env
            other = getattr(ns, "algorithm", None)
            if other is not None and parse_value("algorithm", other) != from_file["algorithm"]:
                # the file holds the run's algorithm's own defaults too (delay_update, learning rates, ...)
                raise ConfigError(f"--algorithm {other} with --config of a {from_file['algorithm']} run's "
                                  f"config.json ({ns.config}): the file records that algorithm's defaults, which "
                                  f"{other} would take as given; allowed: the run's algorithm "
                                  f"({from_file['algorithm']}), or start from a script of {other} (example_train/)")
        else:
            args.update(from_file)
            given = file_env_kwargs = from_file.get("env_kwargs")  # as the file gives them, before any merge
            if args.get("env_id") != base_env_kwargs[0] and "env_kwargs" not in from_file:
                if args.pop("env_kwargs", None):  # the script's belong to the script's env, not the file's
                    print(f"note: --config {ns.config} sets env_id={args.get('env_id')!r}: the script's env_kwargs "
                          f"{base_env_kwargs[1]} (for {base_env_kwargs[0]!r}) are left out", file=sys.stderr)
            elif isinstance(given, dict) and isinstance(base_env_kwargs[1] or {}, dict) \
                    and args.get("env_id") == base_env_kwargs[0]:
                args["env_kwargs"] = merge_env_kwargs(base_env_kwargs[1] or {}, given)
        source = ("the run's" if ns.resume else "the --config file's" if ns.config and "env_kwargs" in from_file
                  else "the script's")
        base_env_kwargs = (args.get("env_id"), args.get("env_kwargs"))
    parse_errors = [unknown_key_message(flag.lstrip("-").split("=")[0]) for flag in flags]
    for key in user_keys:
        text = getattr(ns, key)
        if text is not None:
            try:
                args[key] = parse_value(key, text)
            except ConfigError as exc:  # reported with the other keys' errors below, all in one go
                parse_errors.append(str(exc))
                args.pop(key, None)
    if getattr(ns, "env_id", None) is not None and getattr(ns, "env_kwargs", None) is None and not ns.resume \
            and args.get("env_id") != base_env_kwargs[0] and args.get("env_kwargs"):
        # as a --config that changes env_id: the env_kwargs the script wrote for its env are left out (they went
        # to the new env unsaid, or failed there with "do not fit"); a --config file's own stay, as it gave them
        kept = file_env_kwargs if isinstance(file_env_kwargs, dict) else None
        script_part = defaults.get("env_kwargs")
        if kept is None:
            args.pop("env_kwargs")
        else:
            args["env_kwargs"] = dict(kept)
        if script_part:
            print(f"note: --env_id {args.get('env_id')} changes env_id: the script's env_kwargs {script_part} (for "
                  f"{base_env_kwargs[0]!r}) are left out"
                  + (f"; the --config file's {kept} are kept" if kept is not None else
                     "; give --env_kwargs for the new env"), file=sys.stderr)
    given = args.get("env_kwargs") if getattr(ns, "env_kwargs", None) is not None else None
    if isinstance(given, dict) and isinstance(base_env_kwargs[1] or {}, dict) \
            and args.get("env_id") == base_env_kwargs[0]:
        args["env_kwargs"] = merge_env_kwargs(base_env_kwargs[1] or {}, given)
        if args["env_kwargs"] != given:  # said: the other way round is what some users expect
            result = str(args["env_kwargs"])
            if len(result) > 300:  # a run's recorded env_kwargs hold every default: the count, not the dump
                kept = len(set(base_env_kwargs[1] or {}) - set(given))
                result = f"{len(args['env_kwargs'])} keys, {kept} of them as before"
            print(f"note: --env_kwargs {getattr(ns, 'env_kwargs')} goes over {source} env_kwargs (a key set to "
                  f"null drops it): env_kwargs={result}", file=sys.stderr)
    if parse_errors:
        raise_config_errors(parse_errors + config_errors(args, allow_derived=True))
    if ns.resume:
        check_resume_overrides(run, args)
        _note_edited_script_values(defaults, run_args(run), ns, user_keys)
    return validate_config(args, allow_derived=True)  # derived keys of a hand-written --config must match the env


def _recorded_as(value: Any, recorded: Any) -> bool:
    """Whether config.json's `recorded` holds `value` as given: tuples come back as lists, and a mapping (env_kwargs)
    is recorded with the defaults it left out."""
    if isinstance(value, dict) and isinstance(recorded, dict):
        return all(k in recorded and _recorded_as(v, recorded[k]) for k, v in value.items())
    if isinstance(value, (list, tuple)) and isinstance(recorded, (list, tuple)):
        return len(value) == len(recorded) and all(map(_recorded_as, value, recorded))
    return value == recorded


def _note_edited_script_values(script: dict[str, Any], run: dict[str, Any], ns: argparse.Namespace,
                               user_keys: list[str]) -> None:
    """--resume reads the run's config.json, not the script's dict: a script edited since the run started (a
    learning rate changed, a key removed) went on with the run's values without a word. Said on stderr for the
    keys whose script value differs from the one the script had when the run started (sessions.json records it)
    and from the run's own; keys given on this command line (or in its --config file) are not named. No record (a
    run started by train() from Python): no note."""
    from gops_dsacd.utils.run_sessions import recorded_script_kwargs

    before = recorded_script_kwargs(ns.resume)
    if not script or not before or script.get("algorithm", run.get("algorithm")) != run.get("algorithm"):
        return  # no record, or another script (another algorithm's): not an edit of the run's
    given = {k for k in user_keys if getattr(ns, k, None) is not None} | {"save_folder", "resume_from"}
    if ns.config:
        given |= set(load_yaml(ns.config) or {})

    def same(a: Any, b: Any) -> bool:  # as JSON has them: tuples are lists
        return json.dumps(a, sort_keys=True, default=str) == json.dumps(b, sort_keys=True, default=str)

    def drops(value: Any, start: Any) -> bool:  # a mapping entry the script had at the start and removed since
        return isinstance(value, dict) and isinstance(start, dict) and any(
            k not in value or drops(value[k], v) for k, v in start.items())

    edited = [f"{k}={script[k]!r} (the run's: {run[k]!r})" for k in sorted(script)
              if k not in given and k in run and not (k in before and same(script[k], before[k]))
              and (not _recorded_as(script[k], run[k]) or drops(script[k], before.get(k)))]
    edited += [f"{k} removed (the run's: {run[k]!r})" for k in sorted(before)
               if k not in script and k not in given and k in run]
    if edited:
        more = f" and {len(edited) - 6} more" if len(edited) > 6 else ""
        verb = "is" if len(edited) == 1 else "are"
        print(f"note: --resume {ns.resume} continues with the run's own config.json: the script's "
              f"{', '.join(edited[:6])}{more}, edited since the run started, {verb} not used; give a key on the "
              "command line to change it (those a resume allows)", file=sys.stderr)


def _built_defaults(args: dict[str, Any]) -> tuple[dict[str, Any], set[str], str]:
    """The defaults the algorithm and networks of `args` take, from building them once (the env too; nothing is
    written), the algorithm keys they do not read, and "" or why they could not be built."""
    try:
        from gops_dsacd.create_pkg.create_trainer import config_defaults  # lazy: these import torch and the envs
        from gops_dsacd.train import build_algorithm

        alg = build_algorithm(args)
        return config_defaults(alg), set(unread_algorithm_keys(KEYS, keys_read_by(alg))), ""
    except Exception as exc:  # noqa: BLE001 - a listing must not fail on what only a run would need
        return {}, set(), f"{type(exc).__name__}: {exc}"


def _list_keys(args: dict[str, Any], user_keys: list[str], error: str = "") -> None:
    """--list_keys: every key with its type, allowed values, meaning and the value this command runs with (the
    script's values, where the command has an `error`, which is printed after them)."""
    built, unread, why = _built_defaults(args)
    print(f"{'key':28s} {'type':9s} allowed | meaning | value for this command (the script, --config or --resume, "
          "and the command line), or the default it takes")
    shared = {**TRAINING_DEFAULTS, **RAY_DEFAULTS}  # the other keys' defaults are each algorithm's or network's
    for key in user_keys:
        s = KEYS[key]
        value = (repr(args[key]) if key in args else f"(not set: the default, {shared[key]!r})"
                 if key in shared else f"(not set: {args.get('algorithm')}'s or its networks' default, "
                 f"{built[key]!r})" if key in built else f"(not read by {args.get('algorithm')} and its networks)"
                 if key in unread else "(not set: the algorithm's or network's default)")
        if key in args and key in unread:
            value += f" (not read by {args.get('algorithm')} and its networks: it changes nothing)"
        allowed = s.allowed or TYPE_WORDS.get(s.type, "any value")
        print(f"{key:28s} {s.type:9s} {allowed} | {s.doc or '-'} | {value}")
    if why:
        print(f"# the algorithm's and networks' own defaults are not shown: building them failed ({why})")
    if error:
        print("# the command has an error, so the values above are the script's alone:\n"
              + "\n".join(f"#   {line}" for line in error.splitlines()))


# What a resumed run cannot change: the checkpoint's networks, chains and envs were built from these. (Shapes that
# differ would fail to load; a chain length or schedule that differs would load and silently sample another chain.)
_NETWORK_KEYS = ("func_type", "func_name", "hidden_sizes", "hidden_activation", "output_activation", "num_steps",
                 "schedule", "beta_min", "beta_max", "beta_start", "beta_end", "cosine_s", "time_dim", "time_hidden",
                 "mean_estimator", "mean_head_body", "chain_target", "norm_mode", "std_type", "sampling_variance",
                 "norm_scale", "norm_shift")  # a fixed scale lives in the checkpoint's buffers, which win on load
# seed: the RNG states come from the checkpoint, but the evaluation episodes are seeded from it, so a new seed
# would make the later evaluation rows incomparable with the earlier ones
# auto_alpha: the checkpoint holds alpha's optimizer or not (turned on, the resume failed with a bare KeyError;
# turned off, alpha went back to its initial value silently); policy_act_distribution: the policy's outputs were
# learned as pre-tanh means or as actions
RESUME_FIXED_KEYS = tuple(k for k in ("algorithm", "env_id", "env_kwargs", "vector_env_num", "reward_scale", "seed",
                                      "auto_alpha", "policy_act_distribution",
                                      # the evaluations before and after would not compare, and the best networks
                                      # are picked across them (50-step episodes made a run's "best")
                                      "max_episode_steps", "eval_deterministic",
                                      "num_eval_episode",  # returns and failure counts over other episodes
                                      # the checkpoint's fewest failures were counted over these keys, under this rule
                                      "eval_failure_keys", "best_network_criterion",
                                      "buffer_warm_size",  # a larger one ran a second random-action phase mid-run
                                      "trainer", "num_samplers", "num_buffers", "num_algs",  # the Ray actors' states
                                      *(f"{net}_{k}" for net in ("value", "policy") for k in _NETWORK_KEYS))
                          if k in KEYS)


def _resumable_config(folder: str) -> dict[str, Any]:
    """config.json of a results folder that holds a checkpoint, or a ConfigError saying what is missing."""
    if os.path.isfile(folder) and os.path.basename(os.path.dirname(os.path.abspath(folder))) == "checkpoint":
        raise ConfigError(f"--resume {folder!r} is the checkpoint file; allowed: the results folder that holds it, "
                          f"--resume {os.path.dirname(os.path.dirname(os.path.abspath(folder)))}")
    if os.path.isfile(folder):  # config.json, a network file: "no such folder" read as if the path were wrong
        run_folder = os.path.dirname(os.path.abspath(folder))
        while not os.path.isfile(os.path.join(run_folder, "config.json")) and os.path.dirname(run_folder) != run_folder:
            run_folder = os.path.dirname(run_folder)  # <run>/apprfunc/apprfunc_10.pkl: the run, not apprfunc/
        if not os.path.isfile(os.path.join(run_folder, "config.json")):
            run_folder = "<the results folder of an earlier run>"
        raise ConfigError(f"--resume {folder!r} is a file; allowed: the results folder of an earlier run, "
                          f"--resume {run_folder}")
    if not os.path.isdir(folder):
        raise ConfigError(f"--resume {folder!r}: no such folder; allowed: the results folder of an earlier run")
    try:
        run = load_config(folder)
    except FileNotFoundError as exc:
        raise ConfigError(f"--resume {folder!r}: {exc}") from None
    from gops_dsacd.trainer.checkpoint import checkpoint_path  # lazy: the trainer package imports torch
    if not os.path.isfile(checkpoint_path(folder)):
        raise ConfigError(f"--resume {folder!r}: no checkpoint at {checkpoint_path(folder)!r} (the run stopped "
                          "before its first checkpoint_interval); start it again: remove the folder first (rm -r "
                          f"{folder}) or give another --save_folder")
    return run


def run_args(run: dict[str, Any]) -> dict[str, Any]:
    """A run's config.json as the kwargs that continue it: the derived keys left out (init_args sets them again)
    and the defaults of keys that config.json did not record yet (EARLIER_DEFAULTS) filled in."""
    args = {k: v for k, v in run.items() if k not in DERIVED_KEYS}
    for key, (algorithm, earlier) in EARLIER_DEFAULTS.items():
        if args.get("algorithm") == algorithm and key not in args:  # made before config.json recorded the key
            args[key] = earlier
    return args


def check_resume_overrides(run: dict[str, Any], args: dict[str, Any]) -> None:
    """A resumed run continues in its own folder, with its own networks and envs. run: the run's config.json;
    args: the resumed run's kwargs (train.build checks them again, for callers of train() without parse_args)."""
    folder = os.path.abspath(os.path.expanduser(args["resume_from"]))
    if os.path.abspath(os.path.expanduser(str(args.get("save_folder")))) != folder:
        raise ConfigError(f"save_folder={args.get('save_folder')!r} with --resume {folder!r}: a resumed run "
                          "continues in its own folder; leave save_folder out, or start a new run from this one "
                          f"with --config {os.path.join(folder, 'config.json')} --save_folder <new folder> "
                          f"--ini_network_dir <a .pkl of {os.path.join(folder, 'apprfunc')}>")
    if run.get("trainer") in RAY_TRAINERS:  # runs before 2026-12-24 left the Ray keys' defaults out of config.json
        run = {**RAY_DEFAULTS, **run}
    # keys an older config.json lacks: what the run was built with, the network constructors' defaults (or the
    # earlier default where one changed), so that a resume cannot change them unseen
    from gops_dsacd.create_pkg.create_apprfunc import network_config_keys  # lazy: it imports torch

    run = {**run, **run_args(run)}
    if "obsv_dim" in run and "action_dim" in run:  # every config.json written by train() has them
        run = {**network_config_keys(run), **run}
    # the fixed scale is read only by a fixed normalisation (running statistics come from the checkpoint anyway),
    # the other schedules' arguments by none, the mean head's body only with a head: changing them changes nothing
    from gops_dsacd.utils.diffusion import unused_schedule_args

    unread = {"value_norm_scale", "value_norm_shift"} if run.get("value_norm_mode") != "fixed" else set()
    for net in ("value", "policy"):
        if f"{net}_schedule" in run:
            unread |= {f"{net}_{a}" for a in unused_schedule_args(run[f"{net}_schedule"])}
    if run.get("value_mean_estimator", "mean_head") != "mean_head":
        unread.add("value_mean_head_body")
    changed = [k for k in RESUME_FIXED_KEYS if k in args and k not in unread and args[k] != run.get(k, args[k])]
    if "max_episode_steps" in changed and None in (args["max_episode_steps"], run.get("max_episode_steps")):
        from gops_dsacd.create_pkg.create_env import effective_episode_limit  # lazy: it imports the envs

        if effective_episode_limit(args) == effective_episode_limit(run):  # None: the task's own limit, given
            changed.remove("max_episode_steps")
    if changed:
        pairs = ", ".join(f"{k}={args[k]!r} (the run has {run[k]!r})" for k in changed)
        raise ConfigError(f"--resume cannot change what the checkpoint was built with: {pairs}; start a new run "
                          f"with --config {os.path.join(folder, 'config.json')} --save_folder <new folder> instead")


def parse_set_overrides(items: Sequence[str], controlled: dict[str, str]) -> dict[str, Any]:
    """The benchmarks' repeatable `--set KEY=VALUE`: {key: value}, each parsed as a train flag and checked against
    its key's rule. Raises ConfigError naming the item: not KEY=VALUE, an unknown key, a key in `controlled` (key ->
    the option that sets it instead), or a value its key does not allow."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or key not in KEYS:
            raise ConfigError(f"--set {item!r}: " + ("expected KEY=VALUE" if not sep else unknown_key_message(key)))
        if key in controlled:
            raise ConfigError(f"--set {item!r}: {key} is set by the benchmark for every run; use {controlled[key]}")
        try:
            out[key] = validate_config({key: parse_value(key, text)})[key]
        except ConfigError as e:
            raise ConfigError(f"--set {item!r}: {e}") from None
    return out


def _int_in(text: str, low: int, high: int | None, allowed: str) -> int:
    """The integer of `text` in [low, high) for argparse (argparse's error names the option)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < low or (high is not None and value >= high):
        raise argparse.ArgumentTypeError(f"{value}: allowed: {allowed}")
    return value


def layer_widths(text: str) -> str:
    """argparse type of the benchmarks' --hidden: comma-separated layer widths of at least 1 ("256,256,256"),
    returned as given (the scripts pass the text on)."""
    try:
        widths = [int(w) for w in text.split(",")]
    except ValueError:
        widths = []
    if not widths or min(widths) < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: allowed: comma-separated layer widths of at least 1, e.g. "
                                         "256,256,256")
    return text


def check_out(parser: argparse.ArgumentParser, out: str | None, kind: str) -> None:
    """--out checked before any work (a bad one failed with a traceback after every episode had run): kind "folder"
    (made if missing; not an existing file) or "file" (not an existing folder; its folder must exist)."""
    if out is None:
        return
    if kind == "folder" and os.path.exists(out) and not os.path.isdir(out):
        parser.error(f"--out {out!r} is a file; allowed: a folder (made if missing)")
    if kind == "file":
        if os.path.isdir(out):
            parser.error(f"--out {out!r} is a folder; allowed: a file name (in a folder that exists)")
        if not os.path.isdir(os.path.dirname(os.path.abspath(out))):
            parser.error(f"--out {out}: its folder {os.path.dirname(os.path.abspath(out))!r} does not exist")


def positive_int(text: str) -> int:
    """argparse type of the benchmarks' counts and sizes: an integer of at least 1."""
    return _int_in(text, 1, None, "an integer of at least 1")


def env_seed(text: str) -> int:
    """argparse type of the example_run scripts' --seed: an integer gymnasium takes as a reset seed, 0 to
    2**32 - 1 (a negative one failed deep in gymnasium with an error that named no option)."""
    return _int_in(text, 0, 2 ** 32, "an integer from 0 to 2**32 - 1")


def user_code_location(exc: BaseException, script: str | None = None) -> str:
    """" (raised in FILE:LINE)" for the innermost frame of the traceback in the user's own code (a plugin's env or
    algorithm: neither this package, nor an installed library, nor Python's, nor `script`: the file of the script
    whose main is running, wherever it was copied to), else "": the one-line errors of the scripts then still say
    where a plugin's error came from."""
    import sysconfig
    import traceback

    package = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    repository = os.path.dirname(package)  # its scripts: example_run's main is in the traceback of every error
    ours = {package, *(os.path.join(repository, d) for d in ("example_run", "example_train", "benchmarks"))}
    ours |= {os.path.abspath(sysconfig.get_paths()[k]) for k in ("stdlib", "platstdlib", "purelib", "platlib")}
    mine = None if script is None else os.path.abspath(script)
    # a compiled module's frame names a source file that is not there (numpy/random/_generator.pyx): a library's
    frames = [f for f in traceback.extract_tb(exc.__traceback__)
              if os.path.isfile(f.filename) and os.path.abspath(f.filename) != mine
              and not os.path.abspath(f.filename).startswith(tuple(p + os.sep for p in ours))]
    return f" (raised in {frames[-1].filename}:{frames[-1].lineno})" if frames else ""


class HelpWithDefaults(argparse.HelpFormatter):
    """The example_run tools' --help: each option's default where its help does not state one already (a default
    that fails for a run, --transient 3 s against 2-s episodes, was invisible), not for flags or None."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if "default" in text or any(action.default is v for v in (None, False, argparse.SUPPRESS)) \
                or not action.option_strings:
            return text
        return f"{text} (default: %(default)s)"


def _import_plugin_list(text: str) -> list[str]:
    """--plugins of an example_run script: the modules, imported as they are parsed (before any folder is read)."""
    try:
        modules = parse_value("plugins", text)  # a,b or [a, b], as training's --plugins
        import_plugins(modules)
    except ConfigError as exc:  # argparse would print only "invalid value"
        raise argparse.ArgumentTypeError(str(exc)) from None
    return modules


def add_plugins_argument(parser: argparse.ArgumentParser) -> None:
    """--plugins MOD[,MOD]: modules to import before the run is loaded, beside those its config.json names (for a
    run whose names were registered where config.json does not say: an older run, or one registered by its own
    script)."""
    parser.add_argument("--plugins", type=_import_plugin_list, default=None, metavar="MODULE[,MODULE]",
                        help="modules that register the run's names, imported before it is loaded, beside the "
                             "plugins its config.json names")


def run_cli(main: Callable[[], Any]) -> Any:
    """Run an example_run script's main: a wrong folder, iteration or value exits with one line naming it (the
    messages say what is allowed), not a traceback."""
    script = getattr(getattr(main, "__code__", None), "co_filename", None)  # a copied script is not user code
    try:
        return main()
    except (FileNotFoundError, ValueError) as exc:
        raise SystemExit(f"error: {exc}{user_code_location(exc, script)}") from None
