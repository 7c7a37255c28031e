"""The calling sequence of every off-policy example_train script, in one place."""
from __future__ import annotations

import json
import math
import os
import signal
import sys
import warnings
from typing import Any, Sequence

import numpy as np
import torch

from gops_dsacd.create_pkg.create_alg import create_alg
from gops_dsacd.create_pkg.create_buffer import create_buffer
from gops_dsacd.create_pkg.create_env import create_env
from gops_dsacd.create_pkg.create_evaluator import create_evaluator
from gops_dsacd.create_pkg.create_sampler import create_sampler
from gops_dsacd.create_pkg.create_trainer import config_defaults, create_trainer
from gops_dsacd.create_pkg.check_names import check_names
from gops_dsacd.create_pkg.registry import UnknownNameError
from gops_dsacd.trainer.off_serial_trainer import NonFiniteError, RunFinished
from gops_dsacd.trainer.ray_actors import ActorLostError  # imports without Ray
from gops_dsacd.utils.cli import check_resume_overrides, parse_args, run_args, user_code_location
from gops_dsacd.utils.config import (RAY_DEFAULTS, RAY_TRAINERS, ConfigError, MissingDependencyError, OneLineWarning,
                                     keys_read_by, unread_algorithm_keys, validate_config)
from gops_dsacd.utils.init_args import (TRAINING_DEFAULTS, check_training_args, init_args, load_config,
                                       make_results_folder, refuse_a_folder_with_a_run, save_config)
from gops_dsacd.utils.run_lock import LOCK_FILE, RunFolderLock
from gops_dsacd.utils.run_sessions import record_script_kwargs, record_session


def check_initial_networks(alg: Any, path: str | None, args: dict[str, Any] | None = None) -> None:
    """ini_network_dir (a saved apprfunc .pkl) loads into these networks: checked before the results folder is made.
    args: the run's kwargs, to name its networks beside the file's where they differ."""
    if not path:
        return
    if not os.path.isfile(path):
        raise ConfigError(f"ini_network_dir={path!r} is not a file; allowed: a saved networks file such as "
                          "<run>/apprfunc/apprfunc_<iteration>.pkl")
    # a fixed return scale of the value networks is a buffer: the file's would win over this run's keys unseen
    fixed = {name: (float(m.z_mean), float(m.z_std)) for name, m in alg.networks.named_modules()
             if getattr(m, "norm_mode", None) == "fixed"}
    try:
        state = torch.load(path, map_location="cpu")
    except Exception as exc:  # noqa: BLE001 - torch's advice ("weights_only=False will likely succeed") misleads here
        import zipfile

        if not zipfile.is_zipfile(path):  # torch.save writes a zip archive
            detail = "not a file torch.save wrote"
        elif "Weights only load failed" in str(exc):
            detail = "it holds more than tensors: torch's weights-only loader refused it"
        else:
            detail = f"{type(exc).__name__}: {(str(exc).strip().splitlines() or [''])[0][:200]}"
        checkpoint = (" (a checkpoint: continue its run with --resume <run folder>, or warm-start from a file of "
                      "<run>/apprfunc/)" if os.path.basename(path) == "checkpoint.pt" else "")
        raise ConfigError(f"ini_network_dir={path!r} is not a networks file ({detail}){checkpoint}; allowed: a "
                          "saved networks file such as <run>/apprfunc/apprfunc_<iteration>.pkl") from None
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise ConfigError(f"ini_network_dir={path!r} holds a {type(state).__name__}, not the networks' tensors; "
                          "allowed: a saved networks file such as <run>/apprfunc/apprfunc_<iteration>.pkl")
    before = {k: v.clone() for k, v in alg.networks.state_dict().items() if k == "log_alpha"}
    try:  # the trainer loads it again, the same way
        alg.networks.load_state_dict(state)
    except Exception as exc:  # noqa: BLE001 - any mismatched file is the user's key to fix
        raise ConfigError(f"ini_network_dir={path!r} does not load into the {type(alg).__name__} networks of this "
                          f"run ({_networks_of({**config_defaults(alg), **(args or {})})}){_file_networks(path)}: "
                          f"{_state_dict_mismatch(alg.networks.state_dict(), state, exc)}") from None
    differences = _network_key_differences(path, args or {})
    if differences:
        warnings.warn(InitialNetworksWarning(
            f"ini_network_dir={path!r} comes from a run whose networks were built with {', '.join(differences)}: "
            "the weights load into this run's networks but were trained for the file's settings (a diffusion "
            "chain's steps and schedule give its time input another meaning)"), stacklevel=2)
    _warn_of_a_loaded_alpha(alg, path, before, args or {})
    for name, (shift, scale) in fixed.items():
        m = alg.networks.get_submodule(name)
        if (float(m.z_mean), float(m.z_std)) != (shift, scale):
            raise ConfigError(f"ini_network_dir={path!r} holds value networks whose return statistics are "
                              f"z_mean={float(m.z_mean)!r}, z_std={float(m.z_std)!r}; this run fixes "
                              f"value_norm_shift={shift!r}, value_norm_scale={scale!r}: set the file's values (the "
                              "networks' outputs are in that scale)")


def _file_run_config(path: str) -> dict[str, Any] | None:
    """config.json of the run a networks file belongs to (<run>/apprfunc/x.pkl), or None (a file outside a run
    folder, an unreadable config)."""
    config = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(path))), "config.json")
    try:
        with open(config) as f:
            run = json.load(f)
    except (OSError, ValueError):
        return None
    return run if isinstance(run, dict) else None


def _warn_of_a_loaded_alpha(alg: Any, path: str, before: dict[str, torch.Tensor], args: dict[str, Any]) -> None:
    """A trained alpha (auto_alpha) comes with the file and replaces the run's starting alpha: said, since
    config.json records the run's alpha (a fixed alpha stays the configured one, ActorTwinCritic.load_state_dict)."""
    if "log_alpha" not in before:
        return
    mine, loaded = float(before["log_alpha"]), float(alg.networks.state_dict()["log_alpha"])
    if abs(loaded - mine) <= 1e-6:
        return
    theirs = (_file_run_config(path) or {}).get("algorithm")
    mine_name = args.get("algorithm", type(alg).__name__)  # the registered name, as config.json records it
    other = f" (trained by {theirs}, this run is {mine_name})" if theirs and theirs != mine_name else ""
    warnings.warn(InitialNetworksWarning(
        f"ini_network_dir={path!r} holds a trained entropy coefficient alpha={math.exp(loaded):.4g}{other}: with "
        f"auto_alpha this run starts from it, not from its alpha={math.exp(mine):.4g} (config.json records the "
        "latter); auto_alpha=False keeps the configured alpha fixed"), stacklevel=3)


def _networks_of(run: dict[str, Any]) -> str:
    nets = [f"{role} {run[f'{role}_func_type']}/{run[f'{role}_func_name']}" for role in ("value", "policy")
            if f"{role}_func_type" in run and f"{role}_func_name" in run]
    return ", ".join([str(run.get("algorithm", "?")), *nets])


class UnrecordedNetworkArgumentWarning(OneLineWarning):
    """A network constructor argument without a config key: config.json cannot record it (a plugin network's)."""


def warn_unrecorded_network_args(args: dict[str, Any]) -> None:
    from gops_dsacd.create_pkg.create_apprfunc import unrecorded_network_args

    found = unrecorded_network_args(args)
    if found:
        warnings.warn(UnrecordedNetworkArgumentWarning(
            f"network arguments without a config key, which config.json cannot record: {'; '.join(found.values())} "
            f"(a later change of such a default alters a rebuild or resume unseen); register the keys "
            f"({', '.join(sorted(found))}) with "
            "gops_dsacd.utils.config.register_keys in the run's plugins module to record them"), stacklevel=3)


class InitialNetworksWarning(OneLineWarning):
    """ini_network_dir's weights load, but its run built them with other network keys (same shapes)."""


def _network_key_differences(path: str, args: dict[str, Any]) -> list[str]:
    """`key=file's value (this run: value)` for every network key the file's run recorded (config.json of
    <run>/apprfunc/x.pkl) with another value than this run's: the schedule, steps or activation of a diffusion
    policy change what its weights mean without changing their shapes, so the load itself cannot tell."""
    from gops_dsacd.create_pkg.create_apprfunc import network_config_keys

    theirs = _file_run_config(path)
    if theirs is None:  # a file outside a run folder
        return []
    try:
        mine = network_config_keys(args)
    except (ValueError, TypeError, KeyError):  # a run of unknown networks
        return []
    return [f"{k}={theirs[k]!r} (this run: {mine[k]!r})" for k in sorted(mine)
            if k in theirs and theirs[k] != mine[k]]


def _file_networks(path: str) -> str:
    """'; the file comes from a run of ...' where the file sits in a results folder (<run>/apprfunc/x.pkl)."""
    run = _file_run_config(path)
    return "" if run is None else f"; the file comes from a run of {_networks_of(run)}"


def _state_dict_mismatch(mine: dict[str, Any], theirs: dict[str, Any], exc: Exception) -> str:
    """Which tensors are missing, extra or of another shape, a few of each named (torch's text ran to pages)."""
    missing = [k for k in mine if k not in theirs]
    extra = [k for k in theirs if k not in mine]
    shapes = [f"{k} {tuple(theirs[k].shape)} (this run: {tuple(mine[k].shape)})" for k in mine
              if k in theirs and tuple(theirs[k].shape) != tuple(mine[k].shape)]
    parts = [f"{len(v)} {what}: {', '.join(v[:3])}{', ...' if len(v) > 3 else ''}"
             for what, v in (("missing", missing), ("not of these networks", extra), ("of another shape", shapes))
             if v]
    return "; ".join(parts) if parts else f"{type(exc).__name__}: {' '.join(str(exc).split())[:200]}"


def try_first_step(env: Any, seed: int, env_id: str | None = None,
                   env_kwargs: dict[str, Any] | None = None, failure_keys: Sequence[str] = ()) -> np.ndarray:
    """One reset and one step with the middle action, on the throwaway env of the checks: an env that fails there
    (a bad env_kwargs value that only its step reads, a bug) fails before the results folder exists, so it does
    not block a rerun. Its own error surfaces with its traceback, and with a note naming the env_kwargs where
    there are any (a Gymnasium env's `{g: abc}` said only "unsupported operand type(s) for /: 'str' and 'float'").
    The global RNGs are put back (init_args seeded them). Returns the first observation. failure_keys (the run's
    eval_failure_keys) must be keys of that step's info: a misspelt one failed at the first evaluation."""
    from gops_dsacd.trainer.checkpoint import rng_states, set_rng_states

    states = rng_states()
    try:
        first, _ = env.reset(seed=seed)
        space = env.action_space  # a bounded 1-D Box: the action wrapper refused anything else
        info = env.step(((space.low.astype(np.float64) + space.high) / 2).astype(space.dtype))[4]
    except (TypeError, ValueError) as exc:
        if env_kwargs and hasattr(exc, "add_note"):  # Python 3.11 on
            exc.add_note(f"(raised by the first reset and step of env_id={env_id!r} with env_kwargs={env_kwargs!r}: "
                         "check those values)")
        raise
    finally:
        set_rng_states(states)
    missing = [k for k in failure_keys if k not in info]
    if missing:  # outside the try: the env_kwargs note would blame values that are not at fault
        raise ConfigError(f"eval_failure_keys {missing} are not in the step info of env_id={env_id!r}; allowed: "
                          f"its keys {sorted(info)} (a key must be in every step's info)")
    return np.asarray(first, dtype=np.float32)


def try_first_action(alg: Any, obs: np.ndarray, args: dict[str, Any]) -> None:
    """The networks' first use, on two copies of the env's first observation: an action (and, where evaluations
    record the value bias, the critic's estimate), before the results folder exists. A plugin network without a
    forward, or a policy whose output the algorithm cannot read, failed deep inside the trainer after the folder
    was written, blocking a rerun. RNGs and the value networks' last-sample record are put back."""
    from gops_dsacd.trainer.checkpoint import rng_states, set_rng_states

    networks = alg.networks
    device = next((p.device for p in networks.parameters()), torch.device("cpu"))
    states = rng_states()
    kept = {m: m._last_samples for m in networks.modules() if hasattr(m, "_last_samples")}
    where = "acting"
    try:
        with torch.no_grad():
            batch = torch.as_tensor(np.stack([obs, obs]), device=device)
            act = networks.act(batch, deterministic=False)
            want = (2, int(args["action_dim"]))
            if tuple(act.shape) != want:
                raise ValueError(f"act gave actions of shape {tuple(act.shape)} for 2 observations; allowed: {want}")
            q1 = getattr(networks, "q1", None)
            if isinstance(q1, torch.nn.Module) and getattr(type(q1), "role", None) is None:
                # a plugin Q network without a role is checked by nothing else: a [B, 1] output broadcast the TD
                # target to [B, B] and trained on silently
                where = "evaluating the value network (a plugin's, without a role)"
                out = q1(batch, act)
                if tuple(out.shape) not in ((2,), (2, 2)):
                    raise ValueError(f"it gave shape {tuple(out.shape)} for 2 (obs, act) pairs; allowed: (2,) for a "
                                     "scalar Q (squeeze a last dim of 1) or (2, 2) for a return distribution's "
                                     "(mean, std)")
            if args.get("record_value_bias", True):
                where = "estimating Q (record_value_bias=False skips it)"
                q = networks.estimate_q(batch, act)
                if tuple(q.shape) != (2,):
                    raise ValueError(f"estimate_q gave shape {tuple(q.shape)} for 2 (obs, act) pairs; allowed: (2,)")
    except Exception as exc:  # noqa: BLE001 - any failure of the networks is named with them, before any file
        raise ConfigError(f"the networks of this run ({_networks_of(args)}) fail on the env's first observation "
                          f"while {where}: {type(exc).__name__}: {exc}{user_code_location(exc)}") from exc
    finally:
        set_rng_states(states)
        for m, value in kept.items():
            m._last_samples = value


def _env_kwargs_notes(exc: BaseException) -> str:
    """The notes create_env and try_first_step add to an env's error on a run's env_kwargs, as " (...)" text."""
    notes = [n for n in getattr(exc, "__notes__", []) if " with env_kwargs=" in n and n.startswith("(raised ")]
    return "".join(" " + n for n in notes)


class UnreadKeyWarning(OneLineWarning):
    """Given keys that the chosen algorithm and networks do not read (filter it like any warning)."""


def warn_unread_keys(given: list[str], alg: Any, args: dict[str, Any]) -> None:
    """UnreadKeyWarning naming the given algorithm keys that this algorithm and its networks do not read (keys of
    another algorithm's script after --algorithm, or of a network type not chosen), and the Ray trainers' keys
    given to another trainer: they change nothing."""
    unread = unread_algorithm_keys(given, keys_read_by(alg))
    if unread:
        value, policy = (f"{args.get(k + '_func_type')}/{args.get(k + '_func_name')}" for k in ("value", "policy"))
        warnings.warn(f"{args['algorithm']} with value network {value} and policy {policy} does not read "
                      f"{', '.join(unread)}: {'this key changes' if len(unread) == 1 else 'these keys change'} "
                      "nothing in this run", UnreadKeyWarning, stacklevel=3)
    trainer = args.get("trainer", TRAINING_DEFAULTS["trainer"])
    ray_keys = sorted(k for k in given if k in RAY_DEFAULTS)
    if ray_keys and trainer not in RAY_TRAINERS:
        warnings.warn(f"trainer {trainer!r} does not read {', '.join(ray_keys)}: only the Ray trainers "
                      f"({', '.join(RAY_TRAINERS)}) do; {'it changes' if len(ray_keys) == 1 else 'they change'} "
                      "nothing in this run", UnreadKeyWarning, stacklevel=3)
    if trainer in RAY_TRAINERS and "learner_num_cpus" in given and int(args.get("num_algs", 1)) == 1:
        warnings.warn("learner_num_cpus is read with num_algs > 1 only (one learner runs in the driver): it changes "
                      "nothing in this run", UnreadKeyWarning, stacklevel=3)


def _close_quietly(*parts: Any) -> None:
    """Close what was built before a failure; an error while closing must not hide the failure."""
    for part in parts:
        close = getattr(part, "close", None)
        if callable(close):
            try:
                close()
            except Exception:  # noqa: BLE001 - the original error is the one to report
                pass


def build_algorithm(args: dict[str, Any]) -> Any:
    """The algorithm of a run's kwargs as a run builds it (the env once, for its sizes, then closed), with nothing
    written: for what a command needs to know of it before any run (its own defaults, the keys it reads)."""
    env = create_env(**args)
    try:
        built = init_args(env, make_folder=False, **args)
    finally:
        env.close()
    return create_alg(**built)


def build(args: dict[str, Any]) -> Any:
    """Everything up to the trainer, in GOPS's order. Nothing is written to disk until the algorithm is built (its
    own checks of the network and algorithm combination run there): a bad combination leaves no folder behind. A
    resumed run rewrites config.json only once its checkpoint has loaded, so a resume that fails (an override that
    changes the networks' shapes, another algorithm) leaves the folder usable."""
    args = validate_config(args, allow_derived=True)
    given = list(args)
    changed = None  # a resume's changes of the run's values, for sessions.json
    if "resume_from" in args:  # also for callers of train() that did not go through parse_args
        if args.get("save_folder") is None:  # a resumed run continues in its own folder
            args["save_folder"] = os.path.abspath(args["resume_from"])
        run = load_config(args["resume_from"])
        # as --resume: the keys the caller leaves out are the run's own, not the defaults
        args = validate_config({**run_args(run), **args}, allow_derived=True)
        check_resume_overrides(run, args)
        # the run warned about its own unread keys when it started; a resume warns only about what it changes
        given = [k for k in args if k not in run or args[k] != run[k]]
        earlier = {**run, **run_args(run)}  # what the run had, with the defaults an older config.json left out
        changed = {k: {"from": earlier.get(k), "to": args[k]} for k in given
                   if k not in ("resume_from", "save_folder") and (k not in earlier or earlier[k] != args[k])}
    check_names(args)
    check_training_args(args)  # every key, relation and value before the env is built
    env = create_env(**args)
    args = init_args(env, make_folder=False, **args)
    first_obs = try_first_step(env, args["seed"], args["env_id"], args.get("env_kwargs"), args["eval_failure_keys"])
    env.close()
    alg = create_alg(**args)
    try_first_action(alg, first_obs, args)
    warn_unrecorded_network_args(args)
    # config.json also records the keys the algorithm and its networks left to defaults, so the run rebuilds (and
    # resumes) as it was built even if a default changes
    args = {**args, **{k: v for k, v in config_defaults(alg).items() if k not in args}}
    if "gamma" not in args and isinstance(getattr(alg, "gamma", None), float):  # the evaluator's value bias and
        args["gamma"] = alg.gamma  # the analysis tools discount with it: a plugin's own default, not 0.99
    if args.get("trainer") in RAY_TRAINERS:  # recorded as the network defaults are: a later default must not
        args = {**RAY_DEFAULTS, **args}  # change how a resumed or --config-rebuilt run is distributed
    warn_unread_keys(given, alg, args)
    if "resume_from" not in args:  # a resumed run loads its checkpoint's networks: the warm start file may be gone
        check_initial_networks(alg, args.get("ini_network_dir"), args)
    new_run = "resume_from" not in args
    folder = args["save_folder"]
    existed = os.path.isdir(folder)
    if new_run:  # a folder of an earlier run is refused before anything is written into it (the lock file too)
        RunFolderLock.refuse_if_held(folder)  # a running run's folder: say so, not "remove it and start again"
        refuse_a_folder_with_a_run(folder)
    # locked before the checkpoint is read or a new run writes: a second process (a resume started twice, two new
    # runs into one folder) stops there and leaves the first one's files alone
    lock = _lock_results_folder(folder, new_run)
    sampler = evaluator = None
    made = False  # whether this call writes a new run's files into a folder that was absent or empty
    try:
        if new_run:
            refuse_a_folder_with_a_run(folder)  # again, under the lock: a second new run may have written since
            made = True
        make_results_folder(args)
        sampler = create_sampler(**args)
        buffer = create_buffer(**args)
        evaluator = create_evaluator(**args)
        trainer = create_trainer(alg, sampler, buffer, evaluator, **args)
        if not new_run:
            save_config(args)
        record_session(folder, getattr(trainer, "iteration", 0), getattr(trainer, "device", "cpu"), changed)
    except BaseException:  # e.g. Ray actors that cannot start, Ctrl-C while they start
        try:
            _close_quietly(sampler, evaluator)  # their envs (an async vector env's workers) must not outlive it
            if made:  # what this new run wrote must not block a rerun (the lock file stays until released)
                _remove_contents(folder)
        finally:
            lock.release()
        if made and not existed:  # the folder this run made, if nothing else was written into it meanwhile
            for remove, path in ((os.remove, os.path.join(folder, LOCK_FILE)), (os.rmdir, folder)):
                try:
                    remove(path)
                except OSError:
                    pass
        raise
    trainer.run_folder_lock = lock  # held while the trainer lives (released at the end of train(), or at exit)
    return trainer


def _lock_results_folder(folder: str, new_run: bool) -> RunFolderLock:
    """RunFolderLock on the run's folder; a new run's folder is made for it first (ConfigError where it cannot be)."""
    if new_run:
        try:
            os.makedirs(folder, exist_ok=True)
        except OSError as exc:  # as make_results_folder says it: a path that cannot be made
            raise ConfigError(f"save_folder {folder!r} cannot be written: {exc.strerror or exc} "
                              f"({exc.filename or folder}); choose a folder you can write") from None
    return RunFolderLock(folder)


def _remove_contents(folder: str) -> None:
    """Delete what a new run wrote into `folder`, but the lock file (held until the caller releases it)."""
    import shutil

    for name in os.listdir(folder):
        path = os.path.join(folder, name)
        if name == LOCK_FILE:
            continue
        if os.path.isdir(path):
            shutil.rmtree(path, ignore_errors=True)
        else:
            os.remove(path)


def train(args: dict[str, Any]) -> dict[str, Any]:
    try:
        trainer = build(args)
    except RunFinished as done:  # a finished run resumed with its own max_iteration: left as it is
        print(done, file=sys.stderr)
        return done.result
    return trainer.train()


def _one_line_unread_key_warnings() -> None:
    """On the command line a OneLineWarning (UnreadKeyWarning, UnrecordedPluginWarning) is one line, without
    Python's file:line and source line (they point into this package, not at the script's key)."""
    show = warnings.showwarning
    if getattr(show, "one_line_unread_keys", False):
        return

    def showwarning(message, category, filename, lineno, file=None, line=None):  # noqa: ANN001 - warnings' API
        if issubclass(category, OneLineWarning):
            print(f"warning: {message}", file=sys.stderr if file is None else file)
        else:
            show(message, category, filename, lineno, file, line)

    showwarning.one_line_unread_keys = True  # type: ignore[attr-defined]
    warnings.showwarning = showwarning


def main(defaults: dict[str, Any], argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Entry point of an example_train script: command-line overrides of `defaults`, then train. A bad key or value,
    or a combination the algorithm refuses, exits with one line naming it (no traceback) before anything is
    written; Ctrl-C stops at the end of the current iteration, after saving a checkpoint. A stop in training (a
    NaN, a lost Ray actor, a full disk) exits with one line that names the checkpoint kept."""
    _one_line_unread_key_warnings()
    try:
        args = parse_args(defaults, argv)
        trainer = build(args)
    except RunFinished as done:
        print(done, file=sys.stderr)
        return done.result
    except (ConfigError, UnknownNameError) as exc:
        raise SystemExit(f"config error: {exc}") from None
    except MissingDependencyError as exc:  # Ray for a Ray trainer: what to install, in one line
        raise SystemExit(f"error: {exc}") from None
    except ActorLostError as exc:  # an actor lost while a resume loads its checkpoint: without Ray's traceback
        raise SystemExit(f"error: {exc}") from None
    except ValueError as exc:  # the factories' and algorithms' own checks of the kwargs (or a plugin's error: where)
        raise SystemExit(f"error: {exc}{_env_kwargs_notes(exc)}{user_code_location(exc)}") from None
    except TypeError as exc:  # an env's error on a bad env_kwargs value: one line; any other keeps its traceback
        if not _env_kwargs_notes(exc):
            raise
        raise SystemExit(f"error: {type(exc).__name__}: {exc}{_env_kwargs_notes(exc)}"
                         f"{user_code_location(exc)}") from None
    if defaults and "resume_from" not in args and getattr(trainer, "save_folder", None):
        record_script_kwargs(trainer.save_folder, dict(defaults))  # a --resume names the values edited since
    try:
        return trainer.train()
    except KeyboardInterrupt as exc:  # the trainer has said where the checkpoint is
        raise SystemExit(128 + getattr(exc, "signum", signal.SIGINT)) from None  # 130 for Ctrl-C, 143 for SIGTERM
    except (NonFiniteError, ActorLostError) as exc:  # the message names the cause, the iteration and what is kept
        raise SystemExit(f"training stopped: {exc}") from None  # (a lost actor's: without Ray's chained traceback)
    except OSError as exc:  # a full disk or a folder gone: which file, and what is safe on disk
        at = getattr(trainer, "_checkpoint_iteration", -1)
        kept = f"the checkpoint on disk is from iteration {at}" if at >= 0 else "no checkpoint was written"
        raise SystemExit(f"training stopped: cannot write {exc.filename or 'a results file'} "
                         f"({exc.strerror or exc}); {kept}") from None
