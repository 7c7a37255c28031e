"""The distributional critic math of DSAC-T, written once for DSAC-T, DACER and DSAC-D.

A critic outputs the mean mu and std sigma of a Gaussian return. With y the TD target of the mean and y_s the TD
target built from one clipped sample of the next return, the critic loss (spec section 3, the original DSAC-T
revision, not the later Huber variant) is

    (b^2 + eps) * mean[ -((y - mu)_d / (sigma_d^2 + eps)) * mu - (((mu_d - y_b)^2 - sigma_d^2) / (sigma_d^3 + eps)) * sigma ]

with y_b = mu_d + clip(y_s - mu_d, -3b, 3b), b an EMA of the batch mean of sigma, sigma_d = clamp(sigma, 0) detached.
Its gradient in mu is the Gaussian log-likelihood gradient (mu moves toward y), in sigma it grows sigma when the
squared bounded TD error exceeds sigma^2; the (b^2 + eps) factor keeps the step size independent of the return scale.
"""
from __future__ import annotations

import torch


def sample_clipped_normal(mean: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    """mean + std * clip(N(0, 1), -3, 3): one bounded sample of the return distribution."""
    return mean + std * torch.randn_like(mean).clamp(-3.0, 3.0)


def bounded_target(mu: torch.Tensor, y_sample: torch.Tensor, b: torch.Tensor | float) -> torch.Tensor:
    """y_b = mu + clip(y_s - mu, -3b, 3b), detached: the sampled target kept within 3 b of the current mean."""
    mu = mu.detach()
    bound = 3.0 * (b.detach() if isinstance(b, torch.Tensor) else b)
    return (mu + torch.clamp(y_sample.detach() - mu, -bound, bound)).detach()


def ema_of_mean(old: torch.Tensor, batch_value: torch.Tensor, rate: float) -> torch.Tensor:
    """(1 - rate) old + rate batch_value; a negative `old` means "not set yet": the first batch sets it.

    torch.where (not an `if` on `.item()`) avoids a device synchronisation on every update.
    """
    batch_value = batch_value.detach()
    return torch.where(old < 0, batch_value, (1.0 - rate) * old + rate * batch_value)


def dsact_critic_loss(mu: torch.Tensor, sigma: torch.Tensor, y: torch.Tensor, y_b: torch.Tensor,
                      b: torch.Tensor | float, eps: float = 0.1) -> torch.Tensor:
    """The DSAC-T critic loss above for one critic; mu, sigma, y, y_b of shape [B], b a scalar (EMA of sigma)."""
    if not mu.shape == sigma.shape == y.shape == y_b.shape:  # a [B, 1] target would broadcast into [B, B] terms
        raise ValueError(f"dsact_critic_loss: mu {tuple(mu.shape)}, sigma {tuple(sigma.shape)}, y {tuple(y.shape)}, "
                         f"y_b {tuple(y_b.shape)}; allowed: one shape [B] for all four")
    sigma_d = torch.clamp(sigma, min=0.0).detach()
    mu_d = mu.detach()
    b = b.detach() if isinstance(b, torch.Tensor) else b
    mean_term = -((y.detach() - mu_d) / (sigma_d.pow(2) + eps)) * mu
    std_term = -(((mu_d - y_b.detach()).pow(2) - sigma_d.pow(2)) / (sigma_d.pow(3) + eps)) * sigma
    return (b ** 2 + eps) * torch.mean(mean_term + std_term)
