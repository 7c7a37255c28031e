"""DSAC-T: distributional soft actor-critic with three refinements (Duan et al. 2023), spec section 3.

Each critic k gives a Gaussian return (mu_k, sigma_k). With a' ~ pi'(s') (the target policy by default):
  y   = r + gamma (1 - d) (min(mu'_1, mu'_2) - alpha log pi'(a'|s'))
  y_s = r + gamma (1 - d) (z' - alpha log pi'(a'|s')),  z' = mu'_j + sigma'_j clip(N(0,1), -3, 3), j = argmin_k mu'_k
  y_b = mu_k + clip(y_s - mu_k, -3 b_k, 3 b_k),  b_k = EMA (rate tau_b) of the batch mean of sigma_k
  L_k = utils.distributional.dsact_critic_loss(mu_k, sigma_k, y, y_b, b_k)   (the original, non-Huber revision)
Actor:  L_pi = mean(alpha log pi(a|s) - min(mu_1, mu_2)(s, a)), critics frozen;  alpha as in SAC.
A policy without a log-density (DiffusionNet, by kwargs) drops every log pi term and takes DACER's entropy regulator
(algorithm/entropy_regulator.py): that combination is DACER (algorithm/dacer.py).
Critics step every update; policy, alpha and the Polyak targets (q1, q2, policy) every `delay_update` updates (2).
b_1, b_2 are buffers `mean_std1`, `mean_std2` (-1 = not set yet); they are returned as stats, so that an update
computed in another process stores the value its loss used (serial and sync trainers), or its step added to the
driver's current value where other learners moved it on in between (the async trainer: merge_stale_stats).
"""
from __future__ import annotations

from typing import Any

import torch

from gops_dsacd.algorithm.common_parts import (DelayedActorCriticAlgorithm, StochasticActorTwinCritic,
                                               at_bound_fraction, entropy_alpha_loss, require_networks,
                                               target_entropy, to_floats)
from gops_dsacd.utils.config import RecordingKwargs
from gops_dsacd.utils.distributional import bounded_target, dsact_critic_loss, ema_of_mean, sample_clipped_normal
from gops_dsacd.utils.kde_entropy import kde_entropy


class ApproxContainer(StochasticActorTwinCritic):
    """policy, policy_target, q1, q2 (ActionValueDistri), their targets, log_alpha, buffers mean_std1/mean_std2;
    optimizers "q1", "q2", "policy", "alpha" (auto_alpha)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(kwargs, policy_target=True, default_lr=1e-4)
        self.register_buffer("mean_std1", torch.tensor(-1.0))
        self.register_buffer("mean_std2", torch.tensor(-1.0))


class DSACT(DelayedActorCriticAlgorithm):
    STAT_UNSET = {"mean_std1": -1.0, "mean_std2": -1.0}  # b's EMA; set by the first batch
    NEXT_ACTION_DEFAULT = "target"  # next_action_policy when not given (DACER: "online")

    def __init__(self, **kwargs: Any) -> None:
        kwargs = RecordingKwargs({"value_func_type": "MLP", "value_func_name": "ActionValueDistri",
                                   "policy_func_type": "MLP", "policy_func_name": "StochaPolicy", **kwargs})
        require_networks(type(self).__name__, kwargs, value=("gaussian_q",),
                         policy=("stochastic_policy", "diffusion_policy"))
        self.setup(ApproxContainer, kwargs, delay_update=2)
        tau_b = kwargs.get("tau_b")
        self.tau_b = self.tau if tau_b is None else tau_b
        self.auto_alpha = kwargs.get("auto_alpha", True)
        self.target_entropy = target_entropy(kwargs)
        self.setup_next_action(kwargs, default=self.NEXT_ACTION_DEFAULT)
        self.actor_entropy_weight = kwargs.get("actor_entropy_weight", 0.0)
        self.actor_entropy_samples = kwargs.get("actor_entropy_samples", 16)
        self.actor_entropy_bandwidth = kwargs.get("actor_entropy_bandwidth", 0.1)
        if self.actor_entropy_weight > 0 and self.networks.policy_has_log_prob:
            raise ValueError("actor_entropy_weight is for policies without log pi (DiffusionNet); a Gaussian "
                             "policy has its own entropy term")
        self.setup_actor_loss(kwargs)
        self.keys_read |= {"tau_b"} | ({"target_entropy"} if self.auto_alpha else set())
        if not self.networks.policy_has_log_prob and self.actor_loss_kind == "reparameterised":
            self.keys_read |= {"actor_entropy_weight"} | ({"actor_entropy_samples", "actor_entropy_bandwidth"}
                                                          if self.actor_entropy_weight > 0 else set())
        if self.actor_loss_kind == "weighted_denoising" and self.actor_entropy_weight > 0:
            raise ValueError("actor_loss='weighted_denoising' takes no actor_entropy_weight > 0 (the kernel entropy "
                             "bonus is for the reparameterised actor loss)")

    def compute_gradients(self, data: dict[str, torch.Tensor],
                          iteration: int) -> tuple[dict[str, float], dict[str, torch.Tensor]]:
        obs, act, rew, obs2, done = self.batch(data)
        n = self.networks
        self.zero_grad()
        alpha = n.log_alpha.detach().exp()
        mu1, sigma1 = n.q1(obs, act).unbind(-1)
        mu2, sigma2 = n.q2(obs, act).unbind(-1)
        b1 = ema_of_mean(n.mean_std1, sigma1.mean(), self.tau_b)
        b2 = ema_of_mean(n.mean_std2, sigma2.mean(), self.tau_b)
        y, y_s = self.compute_targets(rew, done, obs2, alpha)
        loss_q = (dsact_critic_loss(mu1, sigma1, y, bounded_target(mu1, y_s, b1), b1)
                  + dsact_critic_loss(mu2, sigma2, y, bounded_target(mu2, y_s, b2), b2))
        loss_q.backward()
        logs = {"loss_critic": loss_q, "alpha": alpha, "q_mean": 0.5 * (mu1 + mu2).mean(),
                "q_std": 0.5 * (sigma1 + sigma2).mean(), "target_q_mean": y.mean()}
        if self.is_policy_step(iteration):  # policy and alpha step only now: skip their gradients otherwise
            with n.critics_frozen():
                if self.actor_loss_kind == "weighted_denoising":  # not DACER's: common_parts.weighted_denoising_loss
                    loss_pi, logs["actor_weight_ess"] = self.weighted_denoising_loss(obs, n.estimate_q)
                    log_prob = None
                elif self.actor_entropy_weight > 0:  # diffusion policy with a kernel entropy bonus (not DACER's)
                    loss_pi, spread = self.actor_loss_with_kde_entropy(obs)
                    logs["actor_kde_entropy"] = spread
                    log_prob = None
                else:
                    new_act, log_prob = n.sample_action(obs)
                    q = torch.min(n.q1(obs, new_act)[..., 0], n.q2(obs, new_act)[..., 0])
                    loss_pi = -q.mean() if log_prob is None else (alpha * log_prob - q).mean()
                    if log_prob is None:  # a diffusion policy: its clipped chain can stick at the bound
                        logs["actor_actions_at_bound"] = at_bound_fraction(new_act.detach())
                loss_pi.backward()
            logs["loss_actor"] = loss_pi
            if log_prob is not None:
                if self.auto_alpha:
                    entropy_alpha_loss(n.log_alpha, log_prob, self.target_entropy).backward()
                logs["policy_entropy"] = -log_prob.detach().mean()
        if n.regulator is not None and self.auto_alpha and self.is_alpha_step(iteration):
            entropy = n.regulator.estimate_entropy(n.policy, obs, alpha)
            n.regulator.alpha_loss(n.log_alpha, entropy).backward()
            logs["policy_entropy"] = entropy
        return to_floats(logs), {"mean_std1": b1, "mean_std2": b2}

    def actor_loss_with_kde_entropy(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """-mean Q - w H_kde: `actor_entropy_samples` chains per state (folded into the batch), a leave-one-out
        kernel entropy of each state's samples (utils/kde_entropy.py) weighted by `actor_entropy_weight`."""
        n, m = self.networks, self.actor_entropy_samples
        acts = n.policy.sample(obs, n=m)  # [B, M, d]
        flat_obs = obs.repeat_interleave(m, dim=0)
        flat_act = acts.reshape(-1, acts.shape[-1])
        q = torch.min(n.q1(flat_obs, flat_act)[..., 0], n.q2(flat_obs, flat_act)[..., 0])
        entropy = kde_entropy(acts, self.actor_entropy_bandwidth, check_finite=False)  # the NaN guard's to stop
        return -q.mean() - self.actor_entropy_weight * entropy.mean(), entropy.detach().mean()

    @torch.no_grad()
    def compute_targets(self, rew: torch.Tensor, done: torch.Tensor, obs2: torch.Tensor,
                        alpha: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(y, y_s): the TD target of the mean and the sampled TD target, both shape [B]."""
        n = self.networks
        act2, log_prob2 = self.td_next_action(obs2)
        mu1, sigma1 = n.q1_target(obs2, act2).unbind(-1)
        mu2, sigma2 = n.q2_target(obs2, act2).unbind(-1)
        lower1 = mu1 < mu2  # sample the return of the pessimistic target critic
        z = sample_clipped_normal(torch.where(lower1, mu1, mu2), torch.where(lower1, sigma1, sigma2))
        discount = self.gamma * (1.0 - done)
        entropy_term = 0.0 if log_prob2 is None else alpha * log_prob2  # a diffusion policy has no log pi
        y = rew + discount * (torch.min(mu1, mu2) - entropy_term)
        y_s = rew + discount * (z - entropy_term)
        return y, y_s
