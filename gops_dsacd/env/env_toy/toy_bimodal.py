"""Fast toy tasks with a multimodal best policy or a multimodal return, to see what diffusion networks represent.

`BimodalBanditEnv` (env_id toy_bimodal_bandit): one step per episode from a constant observation; the reward is a
sum of two equal Gaussian bumps over the first action coordinate, centred at -mode_distance and +mode_distance.
Both bumps are optimal, so the best stochastic policy puts mass on both; a unimodal (tanh-Gaussian) policy must pick
one. Any further action coordinates are penalised quadratically (so the task scales to more dimensions).
"""
from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np


def _check_common(action_dim: int, render_mode: str | None) -> None:
    """What both toys refuse: no action coordinates (the reward reads the first) and any render mode (they draw
    nothing)."""
    if isinstance(action_dim, bool) or int(action_dim) != action_dim or action_dim < 1:
        raise ValueError(f"action_dim={action_dim!r}: allowed: an integer >= 1")
    if render_mode is not None:
        raise ValueError(f"render_mode={render_mode!r}: allowed: None (this toy env draws nothing)")


def _wrap(env: gym.Env, max_episode_steps: int) -> gym.Env:
    """TimeLimit, and OrderEnforcing (which gym.make would add): a step before reset raises a clear error."""
    return gym.wrappers.TimeLimit(gym.wrappers.OrderEnforcing(env), max_episode_steps)


class BimodalBanditEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, action_dim: int = 1, mode_distance: float = 0.6, mode_width: float = 0.15,
                 render_mode: str | None = None):
        if not 0 < mode_distance < 1:
            raise ValueError(f"mode_distance={mode_distance}: allowed: a number in (0, 1), inside the action box")
        if not mode_width > 0:  # the reward divides by it: 0 gives NaN at a mode
            raise ValueError(f"mode_width={mode_width}: allowed: a number > 0")
        _check_common(action_dim, render_mode)
        self.modes = np.array([-mode_distance, mode_distance])
        self.width = mode_width
        self.action_space = gym.spaces.Box(-1.0, 1.0, (int(action_dim),), np.float32)
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.render_mode = render_mode

    def _obs(self) -> np.ndarray:
        return np.array([1.0, 0.0], dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        return self._obs(), {}

    def reward(self, action: np.ndarray) -> float:
        a = np.asarray(action, dtype=np.float64)
        bumps = np.exp(-0.5 * ((a[0] - self.modes) / self.width) ** 2).sum()
        return float(bumps - 0.5 * np.sum(a[1:] ** 2))

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        r = self.reward(action)
        return self._obs(), r, True, False, {"mode": int(np.asarray(action)[0] > 0)}


def make_bimodal_bandit(max_episode_steps: int | None = None, render_mode: str | None = None,
                        **env_kwargs: Any) -> gym.Env:
    env = BimodalBanditEnv(render_mode=render_mode, **env_kwargs)
    return _wrap(env, max_episode_steps or 10)  # terminates after one step; never cut


class MixtureReturnEnv(gym.Env):
    """env_id toy_mixture_return: `horizon` steps (default 1); whatever the actions, the reward is 0 until the last
    step, whose reward is drawn from a two-component mixture (weights `weights`, means `means`, std `std`). So the
    return law at the start state is known exactly: gamma^(horizon - 1) times the mixture. With horizon > 1 a
    critic has to carry the law back through bootstrapped targets, as in any real task. The observation is
    (1, steps taken / horizon): a critic can tell the steps apart."""

    metadata = {"render_modes": []}

    def __init__(self, weights: tuple[float, float] = (0.7, 0.3), means: tuple[float, float] = (-1.0, 2.0),
                 std: float = 0.1, action_dim: int = 1, horizon: int = 1, render_mode: str | None = None):
        if abs(sum(weights) - 1.0) > 1e-9 or min(weights) < 0:
            raise ValueError(f"weights={weights}: allowed: non-negative numbers summing to 1")
        if int(horizon) != horizon or horizon < 1:
            raise ValueError(f"horizon={horizon}: allowed: an integer >= 1")
        if len(means) != len(weights) or not std >= 0:  # else an IndexError only at the last step
            raise ValueError(f"weights={weights}, means={means}, std={std}: allowed: one mean per weight and std >= 0")
        _check_common(action_dim, render_mode)
        self.weights, self.means, self.std = np.asarray(weights, float), np.asarray(means, float), float(std)
        self.horizon, self.t = int(horizon), 0
        self.action_space = gym.spaces.Box(-1.0, 1.0, (int(action_dim),), np.float32)
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.render_mode = render_mode

    def _obs(self) -> np.ndarray:
        return np.array([1.0, self.t / self.horizon], dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.t = 0
        return self._obs(), {}

    def sample_returns(self, n: int, rng: np.random.Generator, gamma: float = 1.0) -> np.ndarray:
        """n draws of the true law of the discounted return from the start state (for comparisons)."""
        k = rng.choice(len(self.weights), size=n, p=self.weights)
        return gamma ** (self.horizon - 1) * (self.means[k] + self.std * rng.standard_normal(n))

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        self.t += 1
        if self.t < self.horizon:
            return self._obs(), 0.0, False, False, {}
        k = int(self.np_random.choice(len(self.weights), p=self.weights))
        r = float(self.means[k] + self.std * self.np_random.standard_normal())
        return self._obs(), r, True, False, {"component": k}


def make_mixture_return(max_episode_steps: int | None = None, render_mode: str | None = None,
                        **env_kwargs: Any) -> gym.Env:
    env = MixtureReturnEnv(render_mode=render_mode, **env_kwargs)
    return _wrap(env, max_episode_steps or env.horizon + 10)  # terminates at the horizon; never cut
