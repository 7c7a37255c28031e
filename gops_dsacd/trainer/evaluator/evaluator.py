"""Evaluation on a separate env without reward scaling: `num_eval_episode` episodes from fixed seeds, so every
evaluation of a run (and of a resumed run) starts from the same states."""
from __future__ import annotations

from typing import Any

import numpy as np
import torch

from gops_dsacd.create_pkg.create_env import create_env

EVAL_SEED_OFFSET = 10_000  # evaluation episodes never share seeds with the sampler's envs


def run_episode(env: Any, networks: Any, deterministic: bool, seed: int | None = None,
                device: torch.device | str = "cpu", record_frames: bool = False) -> dict[str, np.ndarray]:
    """One episode; returns the arrays of observations, actions, unscaled rewards and the end flags."""
    obs, _ = env.reset(seed=seed)
    observations, actions, rewards, frames = [], [], [], []
    terminated = truncated = False
    while not (terminated or truncated):
        with torch.no_grad():
            obs_t = torch.as_tensor(obs, dtype=torch.float32, device=device).unsqueeze(0)
            act = networks.act(obs_t, deterministic=deterministic)[0].cpu().numpy()
        if record_frames:
            frames.append(env.render())
        observations.append(obs)
        actions.append(act)
        obs, _, terminated, truncated, info = env.step(act)
        rewards.append(info["raw_reward"])
    return {"obs": np.asarray(observations), "act": np.asarray(actions), "rew": np.asarray(rewards),
            "final_obs": np.asarray(obs), "terminated": bool(terminated), "truncated": bool(truncated),
            "frames": frames}


class Evaluator:
    def __init__(self, num_eval_episode: int = 10, eval_deterministic: bool = True, seed: int = 0, **kwargs: Any):
        self.env = create_env(**{**kwargs, "reward_scale": 1.0})
        self.num_eval_episode = num_eval_episode
        self.deterministic = eval_deterministic
        self.seed = seed

    def run_evaluation(self, networks: Any, iteration: int, device: torch.device | str = "cpu") -> dict[str, float]:
        was_training = networks.training
        networks.eval()
        episodes = [run_episode(self.env, networks, self.deterministic, self.seed + EVAL_SEED_OFFSET + k, device)
                    for k in range(self.num_eval_episode)]
        networks.train(was_training)
        returns = np.array([ep["rew"].sum() for ep in episodes])
        lengths = np.array([len(ep["rew"]) for ep in episodes])
        return {"iteration": iteration, "TAR": float(returns.mean()), "TAR_std": float(returns.std()),
                "TAR_min": float(returns.min()), "TAR_max": float(returns.max()),
                "episode_length": float(lengths.mean())}
