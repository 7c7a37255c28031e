"""Save and restore the exact state of a (wrapped) env: for exact resume and for rollouts from a chosen state.

Pickling a MuJoCo env does not keep its physics state, so the state is read explicitly: the whole MjData
for MujocoEnv, the time-limit counter, the env's random generator, and for any other env the picklable
attributes of the unwrapped env (classic control keeps all of its state there; the ones that cannot be pickled are
named in a warning, once per env class). An env of ours may define
`get_state()` / `set_state(state)` on its unwrapped class to take over, or `after_state_restore()` to mend
attributes restored from a state saved by an older version of it (called after the attributes are set).
"""
from __future__ import annotations

import copy
import pickle
import warnings
from typing import Any

import gymnasium as gym
import numpy as np

_SKIP = {"action_space", "observation_space", "spec", "metadata", "render_mode", "screen", "clock",
         "mujoco_renderer", "_np_random"}
_MUJOCO_SKIP = {"model", "data"}  # saved as MjData (or not state): only for an env that has taken the MuJoCo branch


def _wrapper_chain(env: gym.Env) -> list[gym.Env]:
    chain = [env]
    while hasattr(chain[-1], "env"):
        chain.append(chain[-1].env)
    return chain


# what a wrapper may hold that is not episode state (or is restored here): anything else is a wrapper's own state
# (NormalizeObservation's running statistics, a frame stack, episode statistics), which a restore would miss
_WRAPPER_CONFIG = {"env", "_action_space", "_observation_space", "_metadata", "_cached_spec", "_reward_range",
                   "_saved_kwargs", "_max_episode_steps", "_elapsed_steps", "_has_reset",
                   "_disable_render_order_enforcing", "_previous_data", "checked_data_reuse", "checked_render",
                   "checked_reset", "checked_step", "close_called", "reward_scale", "_low", "_high"}
_WARNED: set[str] = set()


def _warn_about_wrapper_state(chain: list[gym.Env]) -> None:
    for wrapper in chain[:-1]:
        extra = sorted(set(vars(wrapper)) - _WRAPPER_CONFIG)
        name = type(wrapper).__name__
        if extra and name not in _WARNED:
            _WARNED.add(name)
            warnings.warn(f"env state: wrapper {name} holds {', '.join(extra)}, which get_env_state does not save: "
                          "a restore of this env is not exact (give the unwrapped env get_state / set_state, or "
                          "apply the wrapper outside the saved env)", stacklevel=3)


def _picklable(value: Any) -> bool:
    try:
        pickle.dumps(value)
        return True
    except Exception:  # noqa: BLE001 - anything that cannot be pickled is simply not state we can keep
        return False


def _identity(chain: list[gym.Env]) -> dict[str, Any]:
    """What an env is, beyond its episode state: its class, task id, wrappers and MuJoCo sizes, and the values of
    its constructor arguments that it keeps as attributes (`name` or `_name`). A state restores only into an env
    that matches (a Hopper state in a Walker2d failed half way and left it unable to reset; one with other kwargs
    silently took on the saved ones)."""
    import inspect

    base = chain[-1]
    cls = type(base)
    spec = getattr(base, "spec", None)
    identity: dict[str, Any] = {"class": f"{cls.__module__}.{cls.__qualname__}",
                                "spec": getattr(spec, "id", None), "wrappers": [type(w).__name__ for w in chain[:-1]]}
    if hasattr(base, "model") and hasattr(base, "data"):
        identity["mujoco"] = [int(base.model.nq), int(base.model.nv), int(base.model.na)]
    config = {}
    for name in inspect.signature(cls.__init__).parameters:
        for attr in (name, "_" + name):
            if name not in ("self", "render_mode") and attr in vars(base) and _plain(vars(base)[attr]):
                config[attr] = copy.deepcopy(vars(base)[attr])
                break
    identity["config"] = config
    return identity


def _plain(value: Any) -> bool:
    """Data that compares by value (numbers, text, arrays and containers of them): an object that compares by
    identity would differ from its own saved copy."""
    if value is None or isinstance(value, (bool, int, float, str, np.number, np.bool_)):
        return True
    if isinstance(value, np.ndarray):
        return value.dtype != object
    if isinstance(value, (list, tuple)):
        return all(_plain(v) for v in value)
    if isinstance(value, dict):
        return all(isinstance(k, str) and _plain(v) for k, v in value.items())
    return False


def _same(a: Any, b: Any) -> bool:
    if pickle.dumps(a) == pickle.dumps(b):  # the same bits (a NaN too)
        return True
    try:
        return bool(np.array_equal(np.asarray(a, dtype=object), np.asarray(b, dtype=object)))
    except Exception:  # noqa: BLE001 - values numpy cannot line up compare as objects
        return a == b


def _check_identity(saved: dict[str, Any], target: dict[str, Any]) -> None:
    """ValueError, before the target changes, where the env the state came from is not this one."""
    bad = [f"{k} {saved[k]!r} (this env: {target.get(k)!r})" for k in ("class", "spec", "wrappers", "mujoco")
           if k in saved and saved[k] != target.get(k)]
    if not bad:
        shared = sorted(set(saved["config"]) & set(target["config"]))
        bad = [f"{k}={saved['config'][k]!r} (this env: {target['config'][k]!r})" for k in shared
               if not _same(saved["config"][k], target["config"][k])]
    if bad:
        raise ValueError("set_env_state: the state comes from another env than this one: " + "; ".join(bad)
                         + "; allowed: a state saved from an env built with the same env_id and env_kwargs")


def get_env_state(env: gym.Env) -> dict[str, Any]:
    chain = _wrapper_chain(env)
    _warn_about_wrapper_state(chain)
    base = env.unwrapped
    state: dict[str, Any] = {"elapsed_steps": [getattr(w, "_elapsed_steps", None) for w in chain],
                             "identity": _identity(chain)}
    rng = getattr(base, "_np_random", None)
    state["np_random"] = None if rng is None else copy.deepcopy(rng.bit_generator.state)
    if hasattr(base, "get_state") and callable(base.get_state):
        state["custom"] = base.get_state()
    elif hasattr(base, "model") and hasattr(base, "data"):  # gymnasium MujocoEnv
        # the whole MjData, derived quantities included: the v5 rewards read positions computed in the last step
        state["mujoco_data"] = pickle.dumps(base.data)
    skip = _SKIP | (_MUJOCO_SKIP if "mujoco_data" in state else set())
    state["attrs"], dropped = {}, []
    for k, v in vars(base).items():
        if k in skip:
            continue
        if _picklable(v):
            state["attrs"][k] = copy.deepcopy(v)
        else:
            dropped.append(k)
    name = type(base).__name__
    if dropped and "custom" not in state and name not in _WARNED:
        _WARNED.add(name)
        warnings.warn(f"env state: {name} holds {', '.join(dropped)}, which cannot be pickled and are not saved: a "
                      "restore of this env is not exact if they change in an episode (give the env get_state / "
                      "set_state)", stacklevel=2)
    return state


def set_env_state(env: gym.Env, state: dict[str, Any]) -> None:
    chain = _wrapper_chain(env)
    base = env.unwrapped
    if "identity" in state:  # absent in states saved before 2026-12-24 (evening)
        _check_identity(state["identity"], _identity(chain))
    for wrapper, steps in zip(chain, state["elapsed_steps"]):
        if steps is not None:
            wrapper._elapsed_steps = steps
    for k, v in state["attrs"].items():
        setattr(base, k, copy.deepcopy(v))
    if callable(getattr(base, "after_state_restore", None)):
        base.after_state_restore()
    if state["np_random"] is not None:
        rng = np.random.Generator(np.random.PCG64())
        rng.bit_generator.state = copy.deepcopy(state["np_random"])
        base._np_random = rng
    if "custom" in state:
        base.set_state(state["custom"])
    elif "mujoco_data" in state:
        import mujoco

        # copied into the env's own MjData: a renderer's viewers (and data.model) keep pointing at it
        mujoco.mj_copyData(base.data, base.model, pickle.loads(state["mujoco_data"]))
    # OrderEnforcing refuses step() before reset(), and PassiveEnvChecker checks the first step against data of a
    # reset: a restored env has been reset in its previous life
    for wrapper in chain:
        if hasattr(wrapper, "_has_reset"):
            wrapper._has_reset = True
        if hasattr(wrapper, "checked_step") and getattr(wrapper, "_previous_data", None) is None:
            wrapper.checked_step = wrapper.checked_data_reuse = True  # no reset data to compare the step with


def get_vector_env_state(venv: gym.vector.VectorEnv) -> list[dict[str, Any]] | None:
    """States of a vector env's envs: read directly for a SyncVectorEnv, through the `env_state` attribute of the
    envs of create_env (RewardScaleWrapper) for an AsyncVectorEnv, whose envs live in worker processes; None for
    an AsyncVectorEnv of other envs."""
    envs = getattr(venv, "envs", None)
    if envs is not None:
        return [get_env_state(e) for e in envs]
    try:
        return list(venv.get_attr("env_state"))
    except AttributeError:
        return None


def set_vector_env_state(venv: gym.vector.VectorEnv, states: list[dict[str, Any]]) -> None:
    if len(states) != venv.num_envs:  # zip would restore some of the envs and leave the others without a word
        raise ValueError(f"{len(states)} saved env states for a vector env of {venv.num_envs} envs: vector_env_num "
                         "must be the one the states were saved with")
    envs = getattr(venv, "envs", None)
    if envs is None:
        venv.set_attr("env_state", list(states))
        return
    for e, s in zip(envs, states):
        set_env_state(e, s)
