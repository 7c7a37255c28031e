"""init_args: fill defaults, derive what the env dictates, make the results folder, seed, write config.json."""
from __future__ import annotations

import datetime
import json
import os
import re
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from gops_dsacd.env.wrappers import ActionScaleWrapper
from gops_dsacd.utils.common import set_seed, write_text_atomic
from gops_dsacd.utils.config import ConfigError, check_mirror_signs, import_plugins, validate_config
from gops_dsacd.utils.run_lock import LOCK_FILE

# Keys every run has; an example script overrides them. Algorithm-specific keys default inside each algorithm.
TRAINING_DEFAULTS: dict[str, Any] = {
    "enable_cuda": False, "seed": 0, "reward_scale": 1.0, "max_episode_steps": None, "env_kwargs": {},
    "vector_env_num": 1, "vector_env_type": "sync",
    "trainer": "off_serial_trainer", "max_iteration": 10_000, "ini_network_dir": None,
    "buffer_name": "replay_buffer", "buffer_warm_size": 10_000, "buffer_max_size": 1_000_000,
    "buffer_mirror_obs_signs": None, "buffer_mirror_act_signs": None,
    "replay_batch_size": 256, "sample_interval": 1,
    "sampler_name": "off_sampler", "sample_batch_size": 20,
    "evaluator_name": "evaluator", "num_eval_episode": 10, "eval_interval": 5_000, "eval_deterministic": True,
    "eval_failure_keys": [], "best_network_criterion": "return",
    "record_value_bias": True, "bias_exclude_steps": None, "bias_time_limit": "auto",
    "save_folder": None, "apprfunc_save_interval": 10_000, "log_save_interval": 1_000,
    "checkpoint_interval": None, "save_buffer_in_checkpoint": True, "progress_bar": True,
}
DERIVED_KEYS = ("obsv_dim", "action_dim", "action_high_limit", "action_low_limit", "action_type")


def _find_wrapper(env: gym.Env, cls: type) -> gym.Env | None:
    while True:
        if isinstance(env, cls):
            return env
        if not hasattr(env, "env"):
            return None
        env = env.env


def check_training_args(kwargs: dict[str, Any]) -> dict[str, Any]:
    """The kwargs with the training defaults filled, checked as a whole before anything is built: types, ranges,
    relations between keys (buffer_warm_size against replay_batch_size's default too), enable_cuda against this
    machine, a save_folder that names a folder, and every value one that config.json can hold."""
    args = {**TRAINING_DEFAULTS, **{k: v for k, v in kwargs.items() if k not in DERIVED_KEYS}}
    args = validate_config(args, allow_derived=True)
    if args["enable_cuda"] and not torch.cuda.is_available():
        raise ConfigError("enable_cuda=True but no CUDA device is available (torch.cuda.is_available() is False); "
                          "allowed here: false")
    for key in ("save_folder", "ini_network_dir"):
        if args.get(key) is not None:
            if not str(args[key]).strip():
                raise ConfigError(f"{key}={args[key]!r}; allowed: a folder path (or leave it out)")
            args[key] = os.path.expanduser(args[key])  # "--save_folder=~/runs/x": the shell leaves ~ after "="
    for key, value in args.items():
        try:
            json.dumps(value)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"config key {key!r} has a value config.json cannot hold ({exc}); allowed: numbers, "
                              f"strings, booleans, None, lists and dicts of them") from None
    return args


def init_args(env: gym.Env, make_folder: bool = True, **kwargs: Any) -> dict[str, Any]:
    """Defaults filled, the env's dimensions and bounds derived, the seed set; with make_folder the results folder
    made and config.json written (`make_results_folder`; `create_trainer` adds the algorithm's network arguments
    to it). Derived keys given (a config.json of an earlier run) must match what this env dictates."""
    from gops_dsacd.create_pkg.check_names import check_names  # lazy: the factories import this module
    from gops_dsacd.create_pkg.create_env import env_defaults, env_resolved_kwargs
    given = {k: kwargs[k] for k in DERIVED_KEYS if k in kwargs}
    args = check_training_args(kwargs)  # imports the plugins, whose names check_names needs
    check_names(kwargs)  # a misspelt name stops here, before the results folder and config.json are written
    obs_space, act_space = env.observation_space, env.action_space
    if len(obs_space.shape) != 1:
        raise ValueError(f"env {args['env_id']} has observation shape {obs_space.shape}; the MLP networks need 1-D")
    # the env's own defaults too, so that config.json rebuilds this env after a default changes, and what it made
    # of the None ones (a partial reward_weights given is recorded merged with the env's table)
    args["env_kwargs"] = {**env_defaults(env), **(args["env_kwargs"] or {}), **env_resolved_kwargs(env)}
    args["obsv_dim"] = int(obs_space.shape[0])
    args["action_dim"] = int(np.prod(act_space.shape))
    args["action_type"] = "continu"
    check_mirror_signs(args["buffer_mirror_obs_signs"], args["buffer_mirror_act_signs"], args["obsv_dim"],
                       args["action_dim"])
    scaler = _find_wrapper(env, ActionScaleWrapper)
    low, high = (scaler._low, scaler._high) if scaler is not None else (act_space.low, act_space.high)
    args["action_high_limit"] = [float(x) for x in high]
    args["action_low_limit"] = [float(x) for x in low]
    for key, value in given.items():
        if value != args[key]:
            raise ConfigError(f"config key {key!r}={value!r} is derived from the env, which gives {args[key]!r}; "
                              "leave it out")
    if args["save_folder"] is None:  # the stamp to the microsecond and the seed: runs started together differ
        stamp = datetime.datetime.now().strftime("%y%m%d-%H%M%S-%f")
        args["save_folder"] = os.path.join("results", args["env_id"], f"{args['algorithm']}_{stamp}_s{args['seed']}")
    args["save_folder"] = os.path.abspath(args["save_folder"])
    if args.get("ini_network_dir"):  # config.json must rebuild the run from any working directory
        args["ini_network_dir"] = os.path.abspath(os.path.expanduser(args["ini_network_dir"]))
    set_seed(args["seed"])
    if make_folder:
        make_results_folder(args)
    return args


RUN_FILES = frozenset({"config.json", "apprfunc", "checkpoint", "train_log.csv", "evaluation.csv", "sessions.json"})
# what a run writes at its folder's top level (config.json and apprfunc/ as it starts)


def refuse_a_folder_with_a_run(folder: str) -> None:
    """ConfigError where a new run's save_folder holds files of an earlier run (the lock file aside): its
    CSV rows, networks and checkpoint would mix with the new ones. A non-empty folder without a run's files (the
    user's scripts, other runs) is refused too, without the advice to remove it. A folder holding only what
    init_args writes before anything runs (its config.json for this folder and an empty apprfunc/) is taken: no
    run trained there."""
    entries = set(os.listdir(folder)) - {LOCK_FILE} if os.path.isdir(folder) else set()
    if entries and _only_init_args_files(folder, entries):
        # init_args wrote it, then nothing ran (GOPS's calling sequence, create_alg refusing a combination): there
        # is nothing to lose, and the advice to remove the folder blamed a run that never started
        return
    if entries:
        from gops_dsacd.trainer.checkpoint import checkpoint_path  # lazy: the trainer package imports torch
        if not entries & RUN_FILES:  # a folder of scripts or other runs: "rm -r" advice would delete them
            shown = sorted(entries)
            raise ConfigError(f"save_folder {folder!r} is not empty and holds no run ({', '.join(shown[:4])}"
                              f"{', ...' if len(shown) > 4 else ''}); allowed: a new or empty folder, such as "
                              f"{os.path.join(folder, '<run name>')}")
        if os.path.isfile(checkpoint_path(folder)):
            raise ConfigError(f"save_folder {folder!r} already holds an earlier run; continue it with --resume "
                              f"{folder}, or choose another save_folder")
        raise ConfigError(f"save_folder {folder!r} already holds files of an earlier run that stopped before its "
                          "first checkpoint (nothing to resume); to start it again, remove the folder first (rm -r "
                          f"{folder}; its networks in apprfunc/ go with it), or choose another save_folder")


def _only_init_args_files(folder: str, entries: set[str]) -> bool:
    """Whether `entries` are what init_args writes for this folder before anything runs: a run's config.json whose
    save_folder is this folder, and an empty apprfunc/ (a config.json of the user's, or one copied in, is not)."""
    networks = os.path.join(folder, "apprfunc")
    if not entries <= {"config.json", "apprfunc"} or "config.json" not in entries:
        return False
    if "apprfunc" in entries and not (os.path.isdir(networks) and not os.listdir(networks)):
        return False
    try:
        with open(os.path.join(folder, "config.json")) as f:
            config = json.load(f)
    except (OSError, ValueError):
        return False
    return isinstance(config, dict) and isinstance(config.get("save_folder"), str) \
        and os.path.abspath(config["save_folder"]) == os.path.abspath(folder) \
        and all(k in config for k in ("algorithm", "env_id"))


def make_results_folder(args: dict[str, Any]) -> str:
    """Make save_folder (and apprfunc/) and write config.json. A fresh run refuses a folder that already holds a
    run (refuse_a_folder_with_a_run). A resumed run writes config.json later, once its checkpoint has loaded
    (train.py), so that a failed resume leaves the folder as it was."""
    folder = args["save_folder"]
    if "resume_from" not in args:
        refuse_a_folder_with_a_run(folder)
    try:
        os.makedirs(os.path.join(folder, "apprfunc"), exist_ok=True)
        if "resume_from" not in args:
            save_config(args)
    except OSError as exc:  # a path that cannot be made or written (read-only, a file in the way, /proc)
        raise ConfigError(f"save_folder {folder!r} cannot be written: {exc.strerror or exc} "
                          f"({exc.filename or folder}); choose a folder you can write") from None
    return folder


def save_config(args: dict[str, Any]) -> str:
    """Write config.json whole or not at all (a temporary file, then a rename): a resume rewrites it in place."""
    path = os.path.join(args["save_folder"], "config.json")
    return write_text_atomic(path, json.dumps({k: v for k, v in args.items() if k != "resume_from"}, indent=2,
                                              sort_keys=True))


def _run_above(path: str) -> str:
    """Where `path` lies inside a results folder (a networks file, its apprfunc/ folder), the way to name the run."""
    parent = os.path.dirname(os.path.abspath(path))
    for run in (parent, os.path.dirname(parent)):
        if os.path.isfile(os.path.join(run, "config.json")):
            break
    else:
        return ""
    match = re.fullmatch(r"apprfunc_(\d+)(_opt)?\.pkl", os.path.basename(path))
    if match:  # a networks file of that run (the _opt one: its best networks)
        return (f"; {os.path.basename(path)} is a networks file of the run {run}: pass {run} --iteration "
                f"{'best' if match[2] else match[1]}")
    return f"; it lies inside the run {run}: pass {run}"


def load_config(folder: str) -> dict[str, Any]:
    path = os.path.join(folder, "config.json")
    if not os.path.isfile(path):
        if not os.path.exists(folder):
            raise FileNotFoundError(f"{folder!r} does not exist; allowed: a results folder (it holds config.json)")
        raise FileNotFoundError(f"no config.json in {folder!r}: not a results folder{_run_above(folder)}")
    with open(path) as f:
        config = json.load(f)
    import_plugins(config.get("plugins"))  # the run's own registered names, before anything is rebuilt
    return config
