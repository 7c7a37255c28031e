"""DACER's entropy regulator, for policies without a log-density (DiffusionNet): used by DACER, DSAC-D and any
algorithm that takes a diffusion policy by kwargs.

- Exploration: a = clip(a_policy + lambda * alpha * N(0, I), -1, 1)  (lambda = `explore_noise_scale`).
- Entropy: every `delay_alpha_update` updates (and at update 0), `entropy_num_samples` noisy actions per state of the
  minibatch, a K = `entropy_num_components` Gaussian mixture fitted per state (batched EM, utils/gmm_entropy.py), the
  paper's formula per state, mean over states = H_hat.
- alpha: Adam on log alpha with loss log_alpha * (H_hat - H_target), H_target = -`target_entropy_scale` dim(A) (0.9 as
  in DACER's code; 1.0 is the paper's) unless `target_entropy` is given.
"""
from __future__ import annotations

from typing import Any

import torch

from gops_dsacd.utils.gmm_entropy import GMMWorkspace, gmm_entropy


NOISE_KEYS = {"explore_noise_scale"}  # what a fixed alpha still reads: the exploration noise's scale
ESTIMATE_KEYS = {"delay_alpha_update", "entropy_num_samples", "entropy_num_components"}  # the estimate and its schedule


class EntropyRegulator:
    def __init__(self, kwargs: dict[str, Any]) -> None:
        self.delay_alpha_update = kwargs.get("delay_alpha_update", 10_000)
        self.num_samples = kwargs.get("entropy_num_samples", 200)
        self.num_components = kwargs.get("entropy_num_components", 3)
        self.noise_scale = kwargs.get("explore_noise_scale", 0.1)
        given = kwargs.get("target_entropy")
        scale = kwargs.get("target_entropy_scale", 0.9)
        self.target_entropy = -scale * kwargs["action_dim"] if given is None else float(given)
        self.keys_read = {"delay_alpha_update", "entropy_num_samples", "entropy_num_components", "explore_noise_scale",
                          "target_entropy"} | ({"target_entropy_scale"} if given is None else set())
        # with auto_alpha (a target_entropy given leaves the scale unread); a fixed alpha: NOISE_KEYS only (and
        # ESTIMATE_KEYS where the entropy is still estimated: DSAC-D's "constant" target term)
        self.gmm_workspace = GMMWorkspace()  # the fit's scratch memory, reused from one estimate to the next
        # one sample per component fits a point, whose entropy is reg_covar's floor whatever the policy does (a
        # constant estimate, so alpha only ever rose): at least two per component
        estimated = kwargs.get("auto_alpha", True) or kwargs.get("target_entropy_term", "none") == "constant"
        if estimated and self.num_samples < 2 * self.num_components:
            raise ValueError(f"entropy_num_samples={self.num_samples} must be at least twice "
                             f"entropy_num_components={self.num_components} (two samples per mixture component; "
                             f"the paper: 200 samples, 3 components)")

    def is_alpha_step(self, iteration: int) -> bool:
        return iteration % self.delay_alpha_update == 0

    def add_noise(self, action: torch.Tensor, alpha: torch.Tensor) -> torch.Tensor:
        return (action + self.noise_scale * alpha * torch.randn_like(action)).clamp(-1.0, 1.0)

    @torch.no_grad()
    def estimate_entropy(self, policy: torch.nn.Module, obs: torch.Tensor, alpha: torch.Tensor) -> torch.Tensor:
        """H_hat: the mean over states of the mixture entropy of the policy's noisy actions."""
        if obs.shape[0] == 0:  # the mean over no states is NaN, and one Adam step makes log alpha NaN
            raise ValueError("estimate_entropy: obs holds no states; allowed: a batch of at least one")
        actions = policy.sample(obs, n=self.num_samples)  # [B, N, d], one chain at batch B * N
        if actions.dim() == 2:  # num_samples == 1 returns [B, d]
            actions = actions.unsqueeze(1)
        return gmm_entropy(self.add_noise(actions, alpha), n_components=self.num_components,
                           workspace=self.gmm_workspace).mean()

    def alpha_loss(self, log_alpha: torch.Tensor, entropy: torch.Tensor) -> torch.Tensor:
        """Gradient H_hat - H_target on log alpha: alpha (the noise) shrinks while the entropy is above target."""
        return log_alpha * (entropy.detach() - self.target_entropy)
