"""Fast toy tasks whose best policy is multimodal, to see what a diffusion policy can represent.

`BimodalBanditEnv` (env_id toy_bimodal_bandit): one step per episode from a constant observation; the reward is a
sum of two equal Gaussian bumps over the first action coordinate, centred at -mode_distance and +mode_distance.
Both bumps are optimal, so the best stochastic policy puts mass on both; a unimodal (tanh-Gaussian) policy must pick
one. Any further action coordinates are penalised quadratically (so the task scales to more dimensions).
"""
from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np


class BimodalBanditEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, action_dim: int = 1, mode_distance: float = 0.6, mode_width: float = 0.15,
                 render_mode: str | None = None):
        if not 0 < mode_distance < 1:
            raise ValueError(f"mode_distance={mode_distance}: allowed: a number in (0, 1), inside the action box")
        self.modes = np.array([-mode_distance, mode_distance])
        self.width = mode_width
        self.action_space = gym.spaces.Box(-1.0, 1.0, (action_dim,), np.float32)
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
    return gym.wrappers.TimeLimit(env, max_episode_steps or 1)
