"""Environments by `env_id`: one env (create_env) or a vector of them (create_vector_env), always wrapped alike."""
from __future__ import annotations

import inspect
import json
import os
import signal
from typing import Any

import gymnasium as gym

from gops_dsacd.create_pkg.registry import Registry
from gops_dsacd.env.env_gym.gym_mujoco import GYM_TASKS
from gops_dsacd.env.wrappers import ActionScaleWrapper, Float32ObservationWrapper, RewardScaleWrapper

ENV_REGISTRY = Registry("env", "env_id")


# create_env passes these to every factory itself (from the run's keys of the same names)
_CALL_KEYS = ("max_episode_steps", "render_mode")


def register(env_id: str, entry: Any, overwrite: bool = False, **default_kwargs: Any) -> None:
    """Add an env: `entry(max_episode_steps=..., render_mode=..., **env_kwargs)` returns a gymnasium.Env with a
    bounded Box action space (or a 'module:function' string naming such a factory). default_kwargs: defaults of
    env_kwargs for this name (a run's env_kwargs override them); max_episode_steps and render_mode are the run's
    own keys and are refused here."""
    taken = sorted(set(default_kwargs) & set(_CALL_KEYS))
    if taken:
        raise ValueError(f"env {env_id!r}: default kwargs {taken} are set per run (the run's keys of the same "
                         f"names); register the env without them")
    ENV_REGISTRY.register(env_id, entry, overwrite=overwrite, **default_kwargs)


for _env_id, _gym_id in GYM_TASKS.items():
    register(_env_id, "gops_dsacd.env.env_gym.gym_mujoco:make_gym_env", gym_id=_gym_id)
register("toy_bimodal_bandit", "gops_dsacd.env.env_toy.toy_bimodal:make_bimodal_bandit")
register("toy_mixture_return", "gops_dsacd.env.env_toy.toy_bimodal:make_mixture_return")
register("veh_meeting_static_obstacle",
         "gops_dsacd.env.env_vehicle.veh_meeting_static_obstacle:make_veh_meeting_static_obstacle")
register("veh_meeting_crossroad", "gops_dsacd.env.env_vehicle.veh_meeting_crossroad:make_veh_meeting_crossroad")


_RENDER_ARGS = ("render_mode", "render_size")  # drawing only: not recorded


def episode_limit(env: gym.Env) -> int | None:
    """The time limit the env applies (its TimeLimit under the package's wrappers), None where it has none."""
    wrapper: Any = env
    while wrapper is not None:
        steps = getattr(wrapper, "_max_episode_steps", None)
        if steps is not None:
            return int(steps)
        wrapper = getattr(wrapper, "env", None)
    return None


def effective_episode_limit(cfg: dict[str, Any]) -> int | None:
    """The episode limit a run's config applies: its max_episode_steps, or where that is None the task's own (read
    off the env the config builds)."""
    if cfg.get("max_episode_steps") is not None:
        return int(cfg["max_episode_steps"])
    env = create_env(**{**cfg, "render_mode": None})
    try:
        return episode_limit(env)
    finally:
        env.close()


def env_defaults(env: gym.Env) -> dict[str, Any]:
    """The constructor defaults of the env class under the wrappers, where it is one of this package's (the
    vehicle and toy envs; Gymnasium's tasks are pinned by their -v5 ids): config.json records them in env_kwargs,
    so that a later change of a default cannot alter a rebuild or a resume unseen. Tuples as lists; a None default
    stays None here (`env_resolved_kwargs` has what the env made of it); values JSON cannot hold are left out."""
    cls = type(env.unwrapped)
    if not cls.__module__.startswith("gops_dsacd."):
        return {}
    return _json_holdable({name: list(p.default) if isinstance(p.default, tuple) else p.default
                           for name, p in inspect.signature(cls.__init__).parameters.items()
                           if name not in _RENDER_ARGS and p.default is not inspect.Parameter.empty})


def _json_holdable(values: dict[str, Any]) -> dict[str, Any]:
    """The entries config.json can hold (an object default, say a renderer, is left out)."""
    out: dict[str, Any] = {}
    for name, value in values.items():
        try:
            json.dumps(value)
        except (TypeError, ValueError):
            continue
        out[name] = value
    return out


def env_resolved_kwargs(env: gym.Env) -> dict[str, Any]:
    """What the env under the wrappers made of its arguments whose default is None (reward_weights merged with the
    env's table, say), where it says so with a `resolved_kwargs()` method (this package's vehicle envs); {} else.
    They include what was given, so config.json records them over the given env_kwargs."""
    method = getattr(env.unwrapped, "resolved_kwargs", None)
    return _json_holdable(method()) if callable(method) else {}


def create_env(env_id: str, reward_scale: float = 1.0, max_episode_steps: int | None = None,
               env_kwargs: dict[str, Any] | None = None, render_mode: str | None = None,
               **_other_keys: Any) -> gym.Env:
    """One wrapped env. Takes the whole flat kwargs dict (keys it does not use are ignored)."""
    factory, defaults = ENV_REGISTRY.get(env_id)
    return _build_env(factory, defaults, env_id, reward_scale, max_episode_steps, env_kwargs, render_mode)


def create_raw_env(env_id: str, max_episode_steps: int | None = None, env_kwargs: dict[str, Any] | None = None,
                   render_mode: str | None = None, **_other_keys: Any) -> gym.Env:
    """The registered factory's env without this package's wrappers: actions in the env's own units, its own
    observations and unscaled rewards, what a controller outside the framework (TrainedPolicy) drives. The same
    checks of env_kwargs as create_env; takes the whole flat kwargs dict too (a run's config.json)."""
    factory, defaults = ENV_REGISTRY.get(env_id)
    return _unwrapped_env(factory, defaults, env_id, max_episode_steps, env_kwargs, render_mode)


def _build_env(factory: Any, defaults: dict[str, Any], env_id: str, reward_scale: float,
               max_episode_steps: int | None, env_kwargs: dict[str, Any] | None, render_mode: str | None) -> gym.Env:
    env = _unwrapped_env(factory, defaults, env_id, max_episode_steps, env_kwargs, render_mode)
    env = Float32ObservationWrapper(ActionScaleWrapper(env))
    return RewardScaleWrapper(env, reward_scale)


def _unwrapped_env(factory: Any, defaults: dict[str, Any], env_id: str, max_episode_steps: int | None,
                   env_kwargs: dict[str, Any] | None, render_mode: str | None) -> gym.Env:
    if env_kwargs and "gym_id" in env_kwargs and "gym_id" in defaults:  # env_id would then name another task
        raise ValueError(f"env_kwargs sets gym_id={env_kwargs['gym_id']!r}, but env_id={env_id!r} is the Gymnasium "
                         f"task {defaults['gym_id']!r}: choose the task by env_id, or register an env_id of your own "
                         f"for another Gymnasium task (create_env.register)")
    own = sorted(k for k in (env_kwargs or {}) if k in ("max_episode_steps", "render_mode"))
    if own:  # failed with 'got multiple values for keyword argument' inside a dump of the whole env_kwargs
        where = {"max_episode_steps": "the run's own max_episode_steps (--max_episode_steps on the command line)",
                 "render_mode": "create_env's own render_mode argument (a training run does not render: "
                                "example_run/run_policy.py --video draws a trained policy's episode)"}
        raise ValueError(f"env_kwargs sets {', '.join(own)}: {'keys' if len(own) > 1 else 'a key'} of create_env, "
                         f"not of the env; allowed: {'; '.join(where[k] for k in own)}")
    try:
        env = factory(**{**defaults, **(env_kwargs or {})}, max_episode_steps=max_episode_steps,
                      render_mode=render_mode)
    except TypeError as exc:  # a misspelt or foreign env_kwargs key, or registered default: say where it is
        # only where the message names one of those keys: a TypeError from inside the env keeps its traceback
        given = [k for k in (env_kwargs or {}) if f"'{k}'" in str(exc)]
        registered = [k for k in defaults if f"'{k}'" in str(exc) and k not in (env_kwargs or {})]
        if "keyword argument" not in str(exc) or not (given or registered):
            raise
        if given:
            raise ValueError(f"env_kwargs={env_kwargs!r} do not fit env_id={env_id!r}: {exc}"
                             + _allowed_env_kwargs(factory, str(exc))) from None
        raise ValueError(f"env_id={env_id!r} is {ENV_REGISTRY.registered_by(env_id)} (create_env.register) "
                         f"with default kwargs {defaults!r}, which do not fit its "
                         f"factory: {exc}" + _allowed_env_kwargs(factory, str(exc))) from None
    except ValueError as exc:  # the env's own check of a value ("could not convert string to float: 'a'")
        if env_kwargs and hasattr(exc, "add_note"):
            exc.add_note(f"(raised while building env_id={env_id!r} with env_kwargs={env_kwargs!r}: check those "
                         "values)")
        raise
    return env


def _allowed_env_kwargs(factory: Any, message: str) -> str:
    """"; allowed: ..." with the keyword arguments of the constructor the TypeError names (found in the factory's
    module: `VehMeetingStaticObstacleEnv.__init__() got an unexpected keyword argument`), and the closest one to
    the unknown key; "" where they cannot be known (a constructor that takes **kwargs, one of another module)."""
    import difflib
    import re
    import sys

    match = re.search(r"([\w.]+)\(\) got an unexpected keyword argument '(\w+)'", message)
    if match is None:
        return ""
    name = match.group(1).removesuffix(".__init__").split(".")[-1]
    module = sys.modules.get(getattr(factory, "__module__", "") or "")
    target = factory if getattr(factory, "__name__", None) == name else getattr(module, name, None)
    try:
        params = inspect.signature(target).parameters.values()
    except (TypeError, ValueError):  # no constructor found, or one without a signature
        return ""
    if any(p.kind is p.VAR_KEYWORD for p in params):
        return ""
    names = [p.name for p in params if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)
             and p.name not in ("self", *_CALL_KEYS)]
    close = difflib.get_close_matches(match.group(2), names, n=1)
    return ((f" (did you mean {close[0]!r}?)" if close else "")
            + f"; allowed keys: {', '.join(names)}" if names else "")


class _EnvMaker:
    """A picklable env constructor (AsyncVectorEnv sends it to worker processes, pickled by cloudpickle). It carries
    the factory resolved here, not the env's name: a spawned worker's registry holds only the built-in entries, so
    an env registered at run time (or a built-in replaced with overwrite=True) would be unknown or wrong there."""

    def __init__(self, factory: Any, defaults: dict[str, Any], kwargs: dict[str, Any], worker: bool = False):
        self.factory, self.defaults, self.kwargs = factory, defaults, kwargs
        self.creator_pid = os.getpid() if worker else None

    def __call__(self) -> gym.Env:
        if self.creator_pid is not None and os.getpid() != self.creator_pid:
            # an AsyncVectorEnv worker: a scheduler's SIGTERM reaches every process of the job, and a worker that
            # died of it took the trainer's envs before the trainer could finish its iteration and checkpoint.
            # The trainer stops the workers itself (a forced close kills them: _AsyncVectorEnv)
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
        k = self.kwargs
        return _build_env(self.factory, self.defaults, k["env_id"], k.get("reward_scale", 1.0),
                          k.get("max_episode_steps"), k.get("env_kwargs"), k.get("render_mode"))


class _AsyncVectorEnv(gym.vector.AsyncVectorEnv):
    """Its workers ignore SIGTERM (_EnvMaker), so a forced close (close(terminate=True), __del__, a close that timed
    out) kills them instead: gymnasium's SIGTERM would leave its join() waiting for ever."""

    def close_extras(self, timeout: float | None = None, terminate: bool = False) -> None:
        for process in self.processes:
            process.terminate = process.kill
        super().close_extras(timeout, terminate)


def create_vector_env(vector_env_num: int = 1, vector_env_type: str = "sync", **kwargs: Any) -> gym.vector.VectorEnv:
    """`vector_env_num` envs stepped together; finished envs reset in the same step (the final observation is in
    info["final_obs"]), so every transition the sampler stores is complete."""
    if vector_env_type not in ("sync", "async"):
        raise ValueError(f"vector_env_type={vector_env_type!r}; allowed: 'sync' or 'async'")
    factory, defaults = ENV_REGISTRY.get(kwargs["env_id"])
    makers = [_EnvMaker(factory, defaults, kwargs, worker=vector_env_type == "async") for _ in range(vector_env_num)]
    mode = gym.vector.AutoresetMode.SAME_STEP
    if vector_env_type == "async":
        return _AsyncVectorEnv(makers, autoreset_mode=mode, context="spawn")
    return gym.vector.SyncVectorEnv(makers, autoreset_mode=mode)
