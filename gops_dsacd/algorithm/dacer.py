"""DACER: diffusion actor-critic with entropy regulator (Wang et al., NeurIPS 2024), spec sections 1 to 3.

DSAC-T's twin distributional critic with a DiffusionNet policy, so every log pi term drops out:
  a' = clip(a_theta(s') + lambda alpha N(0, I), -1, 1)    the online policy with exploration noise (DACER's choice;
                                                          next_action_policy="target" uses the target policy,
                                                          "target_noisy" the target policy with that noise)
  y  = r + gamma (1 - d) min(mu'_1, mu'_2)(s', a'),   y_s = r + gamma (1 - d) z'   (z' from the lower-mean critic)
  L_k = DSAC-T critic loss with the bounded target (utils/distributional.py)
  L_pi = -mean min(mu_1, mu_2)(s, a_theta(s)), back-propagated through all T denoising steps, critics frozen
         (the spec's and the paper's a_theta(s); the official JAX code evaluates the critics at the noisy, clipped
         action of acting instead, a Q smoothed over the exploration noise: not done here)
Entropy regulator (algorithm/entropy_regulator.py): every `delay_alpha_update` updates (10 000, and at 0) the mixture
entropy H_hat of 200 noisy actions per state, Adam (3e-2) on log alpha with loss log_alpha (H_hat - H_target),
H_target = -0.9 dim(A); log alpha starts at log 3; exploration noise lambda alpha (lambda = explore_noise_scale).
Critics every update; policy and Polyak targets every `delay_update` (2).

The update itself is DSACT.compute_gradients: with a policy that has no log-density it is exactly the above, which is
also what `algorithm="DSACT"` with `policy_func_type="DIFFUSION"` and `next_action_policy="online"` gives (DSACT's
own default is "target"). This class fixes DACER's defaults.
"""
from __future__ import annotations

from typing import Any

from gops_dsacd.algorithm.common_parts import network_role, policy_has_log_prob
from gops_dsacd.algorithm.dsact import DSACT

DACER_DEFAULTS: dict[str, Any] = {
    "value_func_type": "MLP", "value_func_name": "ActionValueDistri",
    "policy_func_type": "DIFFUSION", "policy_func_name": "DiffusionNet", "policy_hidden_activation": "mish",
}


class DACER(DSACT):
    NEXT_ACTION_DEFAULT = "online"  # the official DACER's a': the online policy with exploration noise

    def __init__(self, **kwargs: Any) -> None:
        kwargs = {**DACER_DEFAULTS, **kwargs}
        if policy_has_log_prob(kwargs):
            deterministic = network_role(kwargs, "policy") == "deterministic_policy"
            raise ValueError(f"DACER needs a policy without a log-density (policy_func_type='DIFFUSION', "
                             f"policy_func_name='DiffusionNet'), got {kwargs['policy_func_type']}/"
                             f"{kwargs['policy_func_name']}; for "
                             + ("a deterministic policy use TD3" if deterministic else "a Gaussian policy use DSACT"))
        super().__init__(**kwargs)
