"""Soft Actor-Critic (Haarnoja et al. 2018, the version with twin Q and automatic entropy tuning).

Critics:  y = r + gamma (1 - d) (min_k Q'_k(s', a') - alpha log pi(a'|s')), a' ~ pi(s') (the online policy: SAC keeps
no policy target);  L_Q = sum_k mean (Q_k(s, a) - y)^2.
Actor:    L_pi = mean(alpha log pi(a|s) - min_k Q_k(s, a)), a ~ pi(s) reparameterised, critics frozen.
Alpha:    L_alpha = -mean(log_alpha (log pi + H_target)), H_target = -dim(A) by default.
Critics step every update; policy, alpha and the Polyak targets every `delay_update` updates (default 1).
"""
from __future__ import annotations

from typing import Any

import torch

from gops_dsacd.algorithm.common_parts import (DelayedActorCriticAlgorithm, StochasticActorTwinCritic,
                                               entropy_alpha_loss, policy_has_log_prob, require_networks,
                                               target_entropy, to_floats)
from gops_dsacd.utils.config import RecordingKwargs


class ApproxContainer(StochasticActorTwinCritic):
    """policy, q1, q2, q1_target, q2_target, log_alpha; optimizers "q1", "q2", "policy", "alpha" (auto_alpha)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(kwargs, policy_target=False, default_lr=3e-4)


class SAC(DelayedActorCriticAlgorithm):
    def __init__(self, **kwargs: Any) -> None:
        kwargs = RecordingKwargs({"value_func_type": "MLP", "value_func_name": "ActionValue",
                                   "policy_func_type": "MLP", "policy_func_name": "StochaPolicy", **kwargs})
        # the most basic refusal first: a script swapped to SAC with a diffusion policy met the next-action and the
        # critic refusals before the one that says SAC cannot take that policy at all
        if not policy_has_log_prob(kwargs):
            raise ValueError(f"SAC needs log pi(a|s) in its target and actor loss, and policy "
                             f"{kwargs['policy_func_type']}/{kwargs['policy_func_name']} has no log-density; "
                             f"use DACER or DSACT (entropy from a Gaussian mixture; both take a Gaussian return "
                             f"critic, value_func_name='ActionValueDistri': example_train/dacer/) or TD3 with this "
                             f"policy")
        # a diffusion policy was refused just above (no log pi): the message must not offer it
        require_networks("SAC", kwargs, value=("scalar_q",), policy=("stochastic_policy",))
        if kwargs.get("next_action_policy", "online") != "online":
            raise ValueError(f"SAC has no target policy: next_action_policy must be 'online', "
                             f"got {kwargs['next_action_policy']!r}")
        self.refuse_actor_loss(kwargs)  # before the networks are built: a refused key costs nothing
        self.setup(ApproxContainer, kwargs, delay_update=1)
        self.auto_alpha = kwargs.get("auto_alpha", True)
        self.target_entropy = target_entropy(kwargs)
        self.keys_read |= {"target_entropy"} if self.auto_alpha else set()

    def compute_gradients(self, data: dict[str, torch.Tensor],
                          iteration: int) -> tuple[dict[str, float], dict[str, torch.Tensor]]:
        obs, act, rew, obs2, done = self.batch(data)
        self.zero_grad()
        alpha = self.networks.log_alpha.detach().exp()
        loss_q, q, y = self.critic_loss(obs, act, rew, obs2, done, alpha)
        loss_q.backward()
        logs = {"loss_critic": loss_q, "alpha": alpha, "q_mean": q.mean(), "target_q_mean": y.mean()}
        if self.is_policy_step(iteration):  # policy and alpha step only now: skip their gradients otherwise
            with self.networks.critics_frozen():
                loss_pi, log_prob = self.actor_loss(obs, alpha)
                loss_pi.backward()
            if self.auto_alpha:
                entropy_alpha_loss(self.networks.log_alpha, log_prob, self.target_entropy).backward()
            logs.update(loss_actor=loss_pi, policy_entropy=-log_prob.mean())
        return to_floats(logs), {}

    def critic_loss(self, obs: torch.Tensor, act: torch.Tensor, rew: torch.Tensor, obs2: torch.Tensor,
                    done: torch.Tensor, alpha: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        n = self.networks
        with torch.no_grad():
            act2, log_prob2 = n.create_action_distributions(n.policy(obs2)).sample()
            q_next = torch.min(n.q1_target(obs2, act2), n.q2_target(obs2, act2))
            y = rew + self.gamma * (1.0 - done) * (q_next - alpha * log_prob2)
        q1, q2 = n.q1(obs, act), n.q2(obs, act)
        return ((q1 - y) ** 2).mean() + ((q2 - y) ** 2).mean(), q1.detach(), y

    def actor_loss(self, obs: torch.Tensor, alpha: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        n = self.networks
        new_act, log_prob = n.create_action_distributions(n.policy(obs)).rsample()
        q = torch.min(n.q1(obs, new_act), n.q2(obs, new_act))
        return (alpha * log_prob - q).mean(), log_prob.detach()
