"""A differentiable entropy estimate from samples: leave-one-out Gaussian kernel density, per state.

H_s ~ -1/M sum_i log( 1/(M-1) sum_{j != i} N(a_i; a_j, h^2 I) ). Its gradient pushes samples of the same state
apart; added to a diffusion actor's loss it gives the policy a reason to keep several modes (the paper's
-alpha log pi term, which a diffusion policy cannot evaluate). Cost: O(M^2 d) per state.

Not an accurate entropy at the actor's sizes: with few samples for the bandwidth (the default M = 16, h = 0.1) the
nearest neighbour dominates and H ~ mean(d_nn^2) / (2 h^2) + const, a repulsion whose push grows with distance.
Measured (ad-hoc scripts, 2026-12-23, 2-core AVX2 VM; means over 4000 states of 16 samples): 4.53 for N(0, 1) in
1-D (true 1.42), 59.6 for the uniform cube [-1, 1]^6 (true 4.16); with M = 2000 at std 0.3 it converges (0.2148
against 0.2150). It is a spreading term, not an estimate to report.
"""
from __future__ import annotations

import math

import torch


def kde_entropy(samples: torch.Tensor, bandwidth: float = 0.1, check_finite: bool = True) -> torch.Tensor:
    """samples [B, M, d] (M >= 2) -> entropy estimate [B], differentiable in the samples (half precision is
    computed in float32: cdist has no half kernel). check_finite=False skips the NaN/inf check (a device sync):
    an actor loss leaves a NaN to the trainer's guard, which stops the run with its last good state saved."""
    if samples.dim() != 3 or samples.shape[-1] < 1:
        raise ValueError(f"kde_entropy takes samples [batch, n_samples, dim >= 1], got shape {tuple(samples.shape)}")
    B, M, d = samples.shape
    if M < 2:
        raise ValueError(f"kde_entropy needs at least 2 samples per state, got {M}")
    if not 0 < bandwidth < math.inf:
        raise ValueError(f"bandwidth={bandwidth}; allowed: a finite number > 0")
    if check_finite and not bool(torch.isfinite(samples).all()):
        # a NaN would come back as a NaN entropy and, in an actor loss, as NaN parameters one step later
        bad = (~torch.isfinite(samples)).flatten(1).any(1).nonzero().flatten()
        raise ValueError(f"kde_entropy: samples of {bad.numel()} state(s) hold NaN or inf (first: state "
                         f"{int(bad[0])}); allowed: finite samples")
    if samples.dtype in (torch.float16, torch.bfloat16):
        samples = samples.float()
    # exact distances: past 25 samples cdist's default takes a matrix-product form whose float32 cancellation is
    # of the order of h^2 for near-duplicate samples at small bandwidths
    d2 = torch.cdist(samples, samples, compute_mode="donot_use_mm_for_euclid_dist").pow(2)  # [B, M, M]
    log_kernel = -0.5 * d2 / bandwidth**2 - d * math.log(bandwidth * math.sqrt(2.0 * math.pi))
    eye = torch.eye(M, dtype=torch.bool, device=samples.device)
    log_kernel = log_kernel.masked_fill(eye, float("-inf"))  # leave one out
    log_density = torch.logsumexp(log_kernel, dim=-1) - math.log(M - 1)
    return -log_density.mean(dim=-1)
