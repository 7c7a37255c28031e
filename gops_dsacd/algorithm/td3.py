"""Twin Delayed DDPG (Fujimoto et al. 2018).

Critics:  a' = clip(mu'(s') + clip(N(0, target_noise_std), -target_noise_clip, target_noise_clip), -1, 1),
          y = r + gamma (1 - d) min_k Q'_k(s', a');  L_Q = sum_k mean (Q_k(s, a) - y)^2.
Actor:    L_mu = -mean Q_1(s, mu(s)), critics frozen.
Critics step every update; the policy and the Polyak targets (q1, q2, policy) every `delay_update` updates (2).
Exploration: clip(mu(s) + N(0, explore_noise_std), -1, 1).
"""
from __future__ import annotations

from typing import Any

import torch

from gops_dsacd.algorithm.common_parts import (ActorTwinCritic, DelayedActorCriticAlgorithm, require_networks,
                                               to_floats)
from gops_dsacd.utils.config import RecordingKwargs


class ApproxContainer(ActorTwinCritic):
    """policy, policy_target, q1, q2, q1_target, q2_target; optimizers "q1", "q2", "policy"."""

    def __init__(self, **kwargs: Any) -> None:
        kwargs = RecordingKwargs(kwargs)  # explore_noise_std's default goes to config.json too
        super().__init__(kwargs, policy_target=True, default_lr=3e-4, default_distribution="DiracDistribution")
        self.explore_noise_std = kwargs.get("explore_noise_std", 0.1)
        self.keys_read.add("explore_noise_std")

    @torch.no_grad()
    def act(self, obs: torch.Tensor, deterministic: bool) -> torch.Tensor:
        action = self.policy(obs)
        if not deterministic:
            action = (action + self.explore_noise_std * torch.randn_like(action)).clamp(-1.0, 1.0)
        return action


class TD3(DelayedActorCriticAlgorithm):
    # a' comes from the target policy (its smoothing noise aside): what the return tools roll out for this critic
    next_action_policy = "target"

    def __init__(self, **kwargs: Any) -> None:
        kwargs = RecordingKwargs({"value_func_type": "MLP", "value_func_name": "ActionValue",
                                   "policy_func_type": "MLP", "policy_func_name": "DetermPolicy", **kwargs})
        require_networks("TD3", kwargs, value=("scalar_q",), policy=("deterministic_policy", "diffusion_policy"))
        self.refuse_actor_loss(kwargs)  # before the networks are built: a refused key costs nothing
        self.setup(ApproxContainer, kwargs, delay_update=2)
        self.target_noise_std = kwargs.get("target_noise_std", 0.2)
        self.target_noise_clip = kwargs.get("target_noise_clip", 0.5)
        self.keys_read |= {"target_noise_std", "target_noise_clip"}

    def compute_gradients(self, data: dict[str, torch.Tensor],
                          iteration: int) -> tuple[dict[str, float], dict[str, torch.Tensor]]:
        obs, act, rew, obs2, done = self.batch(data)
        self.zero_grad()
        loss_q, q, y = self.critic_loss(obs, act, rew, obs2, done)
        loss_q.backward()
        logs = {"loss_critic": loss_q, "q_mean": q.mean(), "target_q_mean": y.mean()}
        if self.is_policy_step(iteration):  # the policy steps only now: skip its gradient otherwise
            with self.networks.critics_frozen():
                loss_pi = -self.networks.q1(obs, self.networks.policy(obs)).mean()
                loss_pi.backward()
            logs["loss_actor"] = loss_pi
        return to_floats(logs), {}

    def critic_loss(self, obs: torch.Tensor, act: torch.Tensor, rew: torch.Tensor, obs2: torch.Tensor,
                    done: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        n = self.networks
        with torch.no_grad():
            act2 = n.policy_target(obs2)
            noise = (self.target_noise_std * torch.randn_like(act2)).clamp(-self.target_noise_clip,
                                                                           self.target_noise_clip)
            act2 = (act2 + noise).clamp(-1.0, 1.0)  # target policy smoothing
            y = rew + self.gamma * (1.0 - done) * torch.min(n.q1_target(obs2, act2), n.q2_target(obs2, act2))
        q1, q2 = n.q1(obs, act), n.q2(obs, act)
        return ((q1 - y) ** 2).mean() + ((q2 - y) ** 2).mean(), q1.detach(), y
