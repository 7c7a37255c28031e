"""The wrappers every env gets from create_env: actions in [-1, 1], float32 observations, reward scale.

The time limit is the task's own gymnasium TimeLimit (or `max_episode_steps`); `terminated` and `truncated` pass
through untouched, so a time-limit cut never reaches the TD target as an end of the return.
"""
from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

from gops_dsacd.env.env_state import get_env_state, set_env_state
from gops_dsacd.utils.common import env_action


def env_name(env: gym.Env) -> str:
    """The env's id for messages, or its class where it has no spec (the package's registry builds it without
    gym.make)."""
    return env.spec.id if env.spec else type(env.unwrapped).__name__


class ActionScaleWrapper(gym.ActionWrapper, gym.utils.RecordConstructorArgs):
    """The agent acts in [-1, 1]^d; the env receives [low, high]. Actions of the wrong shape and NaN or inf actions
    raise, others are clipped (and counted in info["action_clipped"])."""

    def __init__(self, env: gym.Env):
        gym.utils.RecordConstructorArgs.__init__(self)  # gymnasium's check_env and spec rebuild read these
        gym.ActionWrapper.__init__(self, env)
        space = env.action_space
        if not isinstance(space, gym.spaces.Box) or len(space.shape) != 1:
            raise ValueError(f"the env's action space is {space}; allowed: a bounded 1-D Box (a flat vector of "
                             "continuous actions)")
        if not (np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))):
            raise ValueError(f"action space must be bounded to be scaled to [-1, 1], got {space}")
        self._low, self._high = space.low.astype(np.float64), space.high.astype(np.float64)
        self.action_space = gym.spaces.Box(-1.0, 1.0, space.shape, np.float32)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict]:
        """As ActionWrapper.step; info["action_clipped"] counts the entries outside [-1, 1] (plus any the env itself
        reports under that key), so clipped actions stay visible in logs."""
        unit = np.asarray(action, dtype=np.float64)
        outside = int(np.sum(np.abs(unit[np.isfinite(unit)]) > 1.0))
        result = super().step(action)
        if not isinstance(result, tuple) or len(result) != 5:  # gym's old (obs, reward, done, info) among them
            name = env_name(self.env)
            got = f"{len(result)} values" if isinstance(result, tuple) else type(result).__name__
            raise ValueError(f"{name}'s step returned {got}; allowed: the 5 of Gymnasium's API (observation, "
                             "reward, terminated, truncated, info; an old gym env's done splits into terminated "
                             "and truncated)")
        obs, reward, terminated, truncated, info = result
        info = dict(info)
        info["action_clipped"] = outside + int(info.get("action_clipped", 0))
        return obs, reward, terminated, truncated, info

    def action(self, action: np.ndarray) -> np.ndarray:
        action = np.asarray(action, dtype=np.float64)
        name = env_name(self.env)
        if action.shape != self.action_space.shape:  # numpy would broadcast a wrong shape into the env silently
            raise ValueError(f"action of shape {action.shape} given to {name}; allowed: shape "
                             f"{self.action_space.shape}")
        if not np.all(np.isfinite(action)):
            raise ValueError(f"non-finite action {action.tolist()} given to {name}")
        return env_action(action, self._low, self._high).astype(self.env.action_space.dtype)


class Float32ObservationWrapper(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    def __init__(self, env: gym.Env):
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.ObservationWrapper.__init__(self, env)
        space = env.observation_space
        if not isinstance(space, gym.spaces.Box):  # it failed with "'Dict' object has no attribute 'low'"
            name = env_name(env)
            raise ValueError(f"{name}'s observation space is {space}; allowed: a Box (a vector of numbers; flatten "
                             "a Dict or Tuple space with gymnasium.wrappers.FlattenObservation in the env's factory)")
        self.observation_space = gym.spaces.Box(space.low.astype(np.float32), space.high.astype(np.float32),
                                                space.shape, np.float32)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        with np.errstate(over="ignore"):  # the overflow is raised below, with the env's name
            obs = np.asarray(observation, dtype=np.float32)
        if obs.shape != self.observation_space.shape:  # it failed inside the vector env ("Output array is the
            name = env_name(self.env)  # wrong shape")
            raise ValueError(f"{name} returned an observation of shape {obs.shape}; its observation_space has shape "
                             f"{self.observation_space.shape}: make the two agree")
        if not np.isfinite(obs).all():
            source = np.asarray(observation, dtype=np.float64)
            cut = np.flatnonzero(np.isfinite(source.ravel()) & ~np.isfinite(obs.ravel()))
            if cut.size:  # the env's own NaN or inf passes on (the trainer's guard); the cast's must not appear
                name = env_name(self.env)
                raise ValueError(f"{name} returned observation entries {cut[:5].tolist()} of magnitude up to "
                                 f"{float(np.abs(source.ravel()[cut]).max()):.3g}, beyond float32's "
                                 f"{float(np.finfo(np.float32).max):.3g}: they would become inf; allowed: "
                                 "observations within the float32 range (rescale them in the env)")
        return obs


class RewardScaleWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """reward * scale; the unscaled reward stays in info["raw_reward"] for evaluation and value-bias checks."""

    def __init__(self, env: gym.Env, reward_scale: float):
        gym.utils.RecordConstructorArgs.__init__(self, reward_scale=reward_scale)
        gym.Wrapper.__init__(self, env)
        self.reward_scale = float(reward_scale)

    @property
    def env_state(self) -> dict[str, Any]:
        """The exact state of this env (env_state.get_env_state); settable. An attribute, so that an
        AsyncVectorEnv can read and restore the states of the envs in its worker processes (get_attr / set_attr)
        for an exact resume. create_env makes this wrapper the outermost one."""
        return get_env_state(self)

    @env_state.setter
    def env_state(self, state: dict[str, Any]) -> None:
        set_env_state(self, state)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = dict(info)
        info["raw_reward"] = float(reward)
        return obs, float(reward) * self.reward_scale, terminated, truncated, info
