"""A trained policy as a controller, for a control loop outside the framework (a vehicle's control task, a simulator
of one's own): an observation as the run's env gives it in, the action in the env's own units out.

    from gops_dsacd.utils.controller import TrainedPolicy
    policy = TrainedPolicy("results/veh_meeting_crossroad/DSACT_<time>_s0")      # the best evaluated networks
    steer, accel = policy(obs)                                                   # obs: [obs_dim] -> [act_dim]

The networks act in [-1, 1]; the action is clipped there and mapped to the env's box as ActionScaleWrapper maps it
before the env's step (`env_action`), so it is what the run's env receives, up to the cast to the env's dtype
(example_run/run_policy.py's env_act columns).
"""
from __future__ import annotations

import numbers
import warnings
from typing import Any

import numpy as np
import torch

from gops_dsacd.utils.common import env_action
from gops_dsacd.utils.policy_runner import evaluation_mode, load_policy, network_notes


class ObservationRangeWarning(UserWarning):
    """An observation outside the bounded part of the run's observation space (once per TrainedPolicy)."""


def _observation_bounds(config: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """The run's env's observation box (float64; +/-inf where unbounded), read off a throwaway copy of the env."""
    from gops_dsacd.create_pkg.create_env import create_env

    env = create_env(**{**config, "render_mode": None})
    try:
        space = env.observation_space
        low = np.broadcast_to(np.asarray(getattr(space, "low", -np.inf), dtype=np.float64), space.shape)
        high = np.broadcast_to(np.asarray(getattr(space, "high", np.inf), dtype=np.float64), space.shape)
        return low.reshape(-1), high.reshape(-1)
    finally:
        env.close()


class TrainedPolicy:
    """obs [obs_dim] or [B, obs_dim] (numpy or a list, the run's env's observation) -> action [act_dim] or
    [B, act_dim] (float64, in the env's units; the env's wrapper casts it to the env's dtype, float32 mostly).

    deterministic: None takes the mode the run evaluated in (its eval_deterministic). A diffusion policy draws chain
    noise in either mode: from a generator state of its own, seeded by `seed`, so that the actions repeat for a
    seed and torch's global random state is left as it was (a caller's own sampling is not moved by it). One
    caller at a time: the state is swapped in around each call, which two threads at once would interleave.
    noiseless_chain: a diffusion policy's chain run without its noise (DiffusionNet.act(deterministic=True)), so
    that an observation always gives the same action. That is another policy than the one trained and evaluated
    (whose chain samples), so check its returns before relying on it; refused for a policy without a chain.
    The networks run on the CPU (load_policy). `notes`: what the example_run scripts print about the networks
    loaded (no best-network file, the best being the untrained iteration 0).
    """

    def __init__(self, folder: str, iteration: str | int = "best", deterministic: bool | None = None,
                 seed: int = 0, noiseless_chain: bool = False) -> None:
        if not isinstance(noiseless_chain, bool):
            raise ValueError(f"noiseless_chain={noiseless_chain!r}; allowed: True or False")
        if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or not 0 <= seed < 2 ** 64:
            raise ValueError(f"seed={seed!r}; allowed: an integer from 0 to 2**64 - 1 (torch's seeds)")
        if deterministic is not None and not isinstance(deterministic, bool):
            raise ValueError(f"deterministic={deterministic!r}; allowed: True, False or None (the run's own mode)")
        with torch.random.fork_rng(devices=[]):  # building the networks draws their (then replaced) initial weights
            self.config, alg, self.path = load_policy(folder, iteration)
        self.networks = alg.networks
        self.notes = network_notes(folder, iteration, self.path)
        self.deterministic = evaluation_mode(self.config, deterministic)
        self.noiseless_chain = noiseless_chain
        if noiseless_chain and getattr(self.networks.policy, "has_log_prob", True):
            raise ValueError(f"noiseless_chain=True: the policy of {folder!r} "
                             f"({self.config.get('policy_func_type')}/{self.config.get('policy_func_name')}) has "
                             "no diffusion chain; allowed there: False (deterministic=True gives its mode)")
        if noiseless_chain and not self.deterministic:
            raise ValueError("noiseless_chain=True with deterministic=False: the exploration noise would be added "
                             "again; allowed: deterministic True (or None where the run evaluated so)")
        self.obs_dim, self.act_dim = int(self.config["obsv_dim"]), int(self.config["action_dim"])
        # a plant that reports metres where the env scales (the vehicle envs' +/-5 box): warned, once. Where the
        # env cannot be built here (a deployment machine without MuJoCo, a plugin env of the training script's
        # own), the policy still loads, unchecked
        try:
            self.obs_low, self.obs_high = _observation_bounds(self.config)
        except Exception as exc:  # noqa: BLE001 - whatever building that env raises here
            self.obs_low, self.obs_high = np.full(self.obs_dim, -np.inf), np.full(self.obs_dim, np.inf)
            self.notes.append(f"the run's env {self.config['env_id']!r} cannot be built here "
                              f"({type(exc).__name__}: {(str(exc).strip().splitlines() or [''])[0][:120]}): "
                              "observations are not checked against its observation box")
        self._range_warned = False
        self.low = np.asarray(self.config["action_low_limit"], dtype=np.float64)
        self.high = np.asarray(self.config["action_high_limit"], dtype=np.float64)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(seed))
            self._rng_state = torch.get_rng_state()

    def __call__(self, obs: Any) -> np.ndarray:
        source = np.asarray(obs, dtype=np.float64)
        if source.ndim not in (1, 2) or source.shape[-1] != self.obs_dim or source.size == 0:
            raise ValueError(f"observation of shape {source.shape}; allowed: [{self.obs_dim}] or [batch >= 1, "
                             f"{self.obs_dim}] (the observation of {self.config['env_id']})")
        with np.errstate(over="ignore"):  # as the env's Float32ObservationWrapper: what the networks see
            x = source.astype(np.float32)
        bad = np.argwhere(~np.isfinite(x))
        if bad.size:
            raise ValueError(f"observation entries {bad[:5].tolist()} are NaN, inf or beyond float32; allowed: "
                             "finite values below 3.4e38 in magnitude")
        if not self._range_warned:
            self._warn_outside_box(x.reshape(-1, self.obs_dim))
        with torch.random.fork_rng(devices=[]), torch.inference_mode():
            torch.set_rng_state(self._rng_state)
            obs = torch.from_numpy(x.reshape(-1, self.obs_dim))
            unit = self.networks.policy.act(obs, deterministic=True) if self.noiseless_chain else \
                self.networks.act(obs, deterministic=self.deterministic)
            self._rng_state = torch.get_rng_state()
        action = env_action(unit.numpy(), self.low, self.high)
        return action[0] if source.ndim == 1 else action

    def _warn_outside_box(self, x: np.ndarray) -> None:
        slack = 1e-6 * np.maximum(1.0, np.abs(np.where(np.isfinite(self.obs_high), self.obs_high, 0.0)))
        outside = np.argwhere((x < self.obs_low - slack) | (x > self.obs_high + slack))
        if outside.size:
            self._range_warned = True
            entries = sorted({int(j) for j in outside[:, 1]})
            bounds = ", ".join(f"{j}: [{self.obs_low[j]:g}, {self.obs_high[j]:g}]" for j in entries[:5])
            warnings.warn(f"observation entries {entries[:10]} lie outside the observation box of "
                          f"{self.config['env_id']} ({bounds}), which its env never gives: the networks never saw "
                          "such values (is the observation in the env's own units and scaling?); warned once",
                          ObservationRangeWarning, stacklevel=3)
