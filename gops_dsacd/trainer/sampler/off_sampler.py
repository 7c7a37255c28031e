"""Off-policy sampler: `sample_batch_size` env steps per call from `vector_env_num` envs stepped together."""
from __future__ import annotations

import warnings

import time
from typing import Any

import numpy as np
import torch

from gops_dsacd.create_pkg.create_env import create_vector_env
from gops_dsacd.env.env_state import get_vector_env_state, set_vector_env_state


class OffSampler:
    def __init__(self, sample_batch_size: int = 20, vector_env_num: int = 1, seed: int = 0,
                 reward_scale: float = 1.0, **kwargs: Any):
        if sample_batch_size % vector_env_num:
            raise ValueError(f"sample_batch_size={sample_batch_size} must be a multiple of "
                             f"vector_env_num={vector_env_num}")
        self.env = create_vector_env(vector_env_num=vector_env_num, seed=seed, reward_scale=reward_scale, **kwargs)
        self.num_envs = vector_env_num
        self.steps_per_env = sample_batch_size // vector_env_num
        self.reward_scale = reward_scale
        self.obs, _ = self.env.reset(seed=seed)
        self.rng = np.random.default_rng(seed + 7919)  # warm-up actions
        self.action_dim = int(np.prod(self.env.single_action_space.shape))
        self.total_steps = 0
        self.episode_return = np.zeros(self.num_envs)  # unscaled, for the training-return log
        self.episode_length = np.zeros(self.num_envs, dtype=np.int64)
        # an episode with any random (warm-up) action in it is not the policy's: left out of the training return
        self.episode_random = np.zeros(self.num_envs, dtype=bool)
        self.finished_returns: list[float] = []

    def sample(self, networks: Any = None, random_action: bool = False,
               device: torch.device | str = "cpu") -> tuple[dict[str, np.ndarray], dict[str, float]]:
        """Step every env `steps_per_env` times; `random_action` draws uniform actions in [-1, 1] (warm-up). Only
        episodes played by the policy's actions from their first step are kept for the training-return log."""
        t0 = time.perf_counter()
        policy_acts = not (random_action or networks is None)
        out: dict[str, list[np.ndarray]] = {k: [] for k in ("obs", "act", "rew", "obs2", "done", "trunc")}
        for _ in range(self.steps_per_env):
            if not policy_acts:
                act = self.rng.uniform(-1.0, 1.0, (self.num_envs, self.action_dim)).astype(np.float32)
            else:
                with torch.no_grad():
                    obs_t = torch.as_tensor(self.obs, dtype=torch.float32, device=device)
                    act = networks.act(obs_t, deterministic=False).cpu().numpy().astype(np.float32)
            obs2, rew, terminated, truncated, info = self.env.step(act)
            real_obs2 = np.array(obs2, dtype=np.float32, copy=True)
            ended = np.logical_or(terminated, truncated)
            if ended.any():  # SAME_STEP autoreset: obs2 is already the next episode's first observation
                for i in np.flatnonzero(ended):
                    real_obs2[i] = info["final_obs"][i]
            if not policy_acts:
                self.episode_random[:] = True
            out["obs"].append(np.asarray(self.obs, dtype=np.float32))
            out["act"].append(act)
            out["rew"].append(np.asarray(rew, dtype=np.float32))
            out["obs2"].append(real_obs2)
            out["done"].append(np.asarray(terminated, dtype=np.float32))
            out["trunc"].append(np.asarray(truncated, dtype=np.float32))
            self.episode_return += np.asarray(rew, dtype=np.float64) / self.reward_scale
            self.episode_length += 1
            for i in np.flatnonzero(ended):
                if not self.episode_random[i]:  # a (partly) random-action episode is not the policy's return
                    self.finished_returns.append(float(self.episode_return[i]))
                self.episode_return[i] = 0.0
                self.episode_random[i] = False
                self.episode_length[i] = 0
            self.obs = obs2
        self.total_steps += self.steps_per_env * self.num_envs
        batch = {k: np.concatenate(v) for k, v in out.items()}
        return batch, {"sampler_time_ms": 1000 * (time.perf_counter() - t0)}

    def pop_finished_returns(self) -> list[float]:
        returns, self.finished_returns = self.finished_returns, []
        return returns

    def state_dict(self) -> dict[str, Any]:
        return {"obs": np.array(self.obs, copy=True), "rng": self.rng.bit_generator.state,
                "envs": get_vector_env_state(self.env), "total_steps": self.total_steps,
                "episode_return": self.episode_return.copy(), "episode_length": self.episode_length.copy(),
                "episode_random": self.episode_random.copy(),
                "finished_returns": list(self.finished_returns)}  # ended since the last log row: the next one's

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.obs = state["obs"]
        self.rng.bit_generator.state = state["rng"]
        self.total_steps = state["total_steps"]
        self.episode_return = state["episode_return"].copy()
        self.episode_length = state["episode_length"].copy()
        # absent from checkpoints written before 2026-12-23: their open episodes count as the policy's, as then
        self.episode_random = np.array(state.get("episode_random", np.zeros(self.num_envs, dtype=bool)), dtype=bool)
        self.finished_returns = list(state.get("finished_returns", []))  # absent from checkpoints before 2026-12-20
        if state["envs"] is not None:
            set_vector_env_state(self.env, state["envs"])
            return
        # no env states saved: start fresh episodes rather than splice the saved obs onto new ones
        warnings.warn("this checkpoint holds no env states (an AsyncVectorEnv of envs without the env_state "
                      "attribute): the resumed run starts fresh episodes, so it is not identical to an "
                      "uninterrupted one", RuntimeWarning, stacklevel=2)
        self.obs, _ = self.env.reset(seed=int(self.rng.integers(2 ** 31)))
        self.episode_return = np.zeros_like(self.episode_return)
        self.episode_length = np.zeros_like(self.episode_length)
        self.episode_random = np.zeros_like(self.episode_random)

    def close(self) -> None:
        self.env.close()
