"""Action distributions built from a policy's logits (GOPS `utils/act_distribution.py` names).

Every `sample` / `rsample` returns `(action, log_prob)` with log_prob summed over the action dims (shape [B]).
"""
from __future__ import annotations

import math

import torch
from torch.distributions import Normal
from torch.nn import functional as F


_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


def _reparameterised(mean: torch.Tensor, std: torch.Tensor,
                     eps: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """(u = mean + std eps, log N(u | mean, std) per dim) with the log-density from eps itself: recovering
    (u - mean) / std from the rounded u loses eps at small std (nats off near the log-std floor); the gradients
    are the same (d/dmean 0, d/dstd -1/std). eps (None: drawn as torch.distributions.Normal draws it)."""
    eps = torch.empty_like(mean).normal_() if eps is None else eps
    return mean + std * eps, -0.5 * eps.square() - std.log() - _HALF_LOG_2PI


def _tanh_log_det(u: torch.Tensor) -> torch.Tensor:
    """log |d tanh(u) / du| = log(1 - tanh(u)^2), written stably: 2 (log 2 - u - softplus(-2u))."""
    return 2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))


class GaussDistribution:
    """Diagonal Gaussian; logits = cat(mean, std). Actions are not squashed (the caller clips to [-1, 1])."""

    def __init__(self, logits: torch.Tensor) -> None:
        self.mean, self.std = torch.chunk(logits, 2, dim=-1)
        self.gauss = Normal(self.mean, self.std, validate_args=False)  # argument checks cost more than sampling

    def sample(self) -> tuple[torch.Tensor, torch.Tensor]:
        with torch.no_grad():
            return self.rsample()

    def rsample(self) -> tuple[torch.Tensor, torch.Tensor]:
        action, log_n = _reparameterised(self.mean, self.std)
        return action, log_n.sum(-1)

    def log_prob(self, action: torch.Tensor) -> torch.Tensor:
        return self.gauss.log_prob(action).sum(-1)

    def mode(self) -> torch.Tensor:
        return self.mean

    def sample_action(self) -> torch.Tensor:
        return self.mean + self.std * torch.randn_like(self.mean)


class TanhGaussDistribution:
    """a = tanh(u), u ~ N(mean, std); logits = cat(mean, std). Actions in (-1, 1)."""

    def __init__(self, logits: torch.Tensor) -> None:
        self.mean, self.std = torch.chunk(logits, 2, dim=-1)
        self.gauss = Normal(self.mean, self.std, validate_args=False)  # argument checks cost more than sampling

    def sample(self) -> tuple[torch.Tensor, torch.Tensor]:
        with torch.no_grad():
            return self.rsample()

    def rsample(self) -> tuple[torch.Tensor, torch.Tensor]:
        return self.from_noise(None)

    def from_noise(self, eps: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        """(action, log pi) for the standard normal draw eps (None: a fresh one), reparameterised."""
        # change of variables from u: log pi(a) = log N(u) - log |da/du|, computed from u (no atanh needed)
        u, log_n = _reparameterised(self.mean, self.std, eps)
        return torch.tanh(u), (log_n - _tanh_log_det(u)).sum(-1)

    def log_prob(self, action: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
        """log pi(a) of given actions; a is clamped just inside (-1, 1) so that atanh stays finite. Approximate near
        the bounds: a float32 action that rounded to +/-1 (u beyond about 9) comes back at the clamp, far from its
        own u, so do not score saturated replayed actions with it. Training takes log pi from `from_noise`, which
        computes it from u."""
        u = torch.atanh(action.clamp(-1.0 + eps, 1.0 - eps))
        return (self.gauss.log_prob(u) - _tanh_log_det(u)).sum(-1)

    def mode(self) -> torch.Tensor:
        return torch.tanh(self.mean)

    def sample_action(self) -> torch.Tensor:
        """An action without its log-probability: the acting path needs no more."""
        return torch.tanh(self.mean + self.std * torch.randn_like(self.mean))


class DiracDistribution:
    """A deterministic policy seen as a distribution: the logits are the action."""

    def __init__(self, logits: torch.Tensor) -> None:
        self.logits = logits

    def sample(self) -> tuple[torch.Tensor, torch.Tensor]:
        return self.logits, torch.zeros(self.logits.shape[:-1], device=self.logits.device)

    rsample = sample

    def sample_action(self) -> torch.Tensor:
        return self.logits

    def mode(self) -> torch.Tensor:
        return self.logits


DISTRIBUTIONS = {"TanhGaussDistribution": TanhGaussDistribution, "GaussDistribution": GaussDistribution,
                 "DiracDistribution": DiracDistribution}


def get_distribution_cls(name: str, default: str) -> type:
    """The class for the `policy_act_distribution` key; "default" means the algorithm's own choice."""
    name = default if name == "default" else name
    if name not in DISTRIBUTIONS:
        raise ValueError(f"unknown policy_act_distribution {name!r}; allowed: default, {', '.join(DISTRIBUTIONS)}")
    return DISTRIBUTIONS[name]
