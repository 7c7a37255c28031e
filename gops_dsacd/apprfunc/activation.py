"""Activations with faster CPU paths than PyTorch's own (mish), as functions and as modules for `mlp`."""
from __future__ import annotations

import torch
from torch import nn
from torch.autograd.function import once_differentiable
from torch.nn import functional as F

# Below these sizes PyTorch's own mish is faster (one kernel, no Python autograd.Function overhead); measured
# crossovers on the 2-core Xeon: ~4k elements without autograd, ~12k with forward + backward.
FAST_MISH_MIN_NUMEL, FAST_MISH_MIN_NUMEL_GRAD = 4096, 16384


class _Mish(torch.autograd.Function):
    """mish(x) = x tanh(softplus(x)) = x - 2x / ((1 + e^x)^2 + 1), from vectorised exp and arithmetic.

    Why: PyTorch's CPU mish kernel is scalar; on a 256 x 256 tensor it costs more than the 256-wide matmul before
    it (measured in benchmarks/bench_diffusion_sampling.py). Same values to ~1e-6 (tests/test_diffusion.py).
    """

    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:  # type: ignore[override]
        p = torch.exp(x).add_(1.0)  # 1 + e^x; for x > 44, p*p = inf, r = 0 and mish(x) = x, as it should
        r = torch.reciprocal(p.mul(p).add_(1.0))
        ctx.save_for_backward(x, r, p)
        return torch.addcmul(x, x, r, value=-2.0)

    @staticmethod
    @once_differentiable
    def backward(ctx, g: torch.Tensor) -> torch.Tensor:  # type: ignore[override]
        x, r, p = ctx.saved_tensors
        # tanh(sp) = 1 - 2r, 1 - tanh^2 = 4 r (1 - r), sigmoid(x) = 1 - 1/p: d/dx = tanh(sp) + x (1 - tanh^2) sigmoid
        sig = torch.reciprocal(p).neg_().add_(1.0)
        q = torch.addcmul(r, r, r, value=-1.0).mul_(x)
        return torch.rsub(r, 1.0, alpha=2.0).addcmul_(q, sig, value=4.0).mul_(g)


def _mish_values(x: torch.Tensor) -> torch.Tensor:
    """The forward of _Mish without autograd bookkeeping (acting, target chains)."""
    p = torch.exp(x).add_(1.0)
    return torch.addcmul(x, x, torch.reciprocal(p.mul_(p).add_(1.0)), value=-2.0)


def mish_formula(x: torch.Tensor) -> torch.Tensor:
    """mish as one expression of exp and arithmetic: what torch.compile fuses into a single vectorised loop and
    differentiates (PyTorch's own mish decomposes into softplus / log1p / tanh, 4x slower here). exp's argument is
    capped at 20, where mish(x) = x to float precision."""
    w = torch.exp(torch.clamp(x, max=20.0)) + 1.0
    return x - 2.0 * x / (w * w + 1.0)


def fast_mish(x: torch.Tensor) -> torch.Tensor:
    """mish, vectorised for large CPU tensors, PyTorch's kernel otherwise; the traceable formula under compile.
    bfloat16 / float16 inputs are computed in float32 eagerly: x - 2x r cancels for negative x in 8 bits of
    mantissa (mish(-8) came out 0); inductor upcasts the compiled formula by itself."""
    if torch.compiler.is_compiling():
        return mish_formula(x)
    if x.device.type != "cpu":
        return F.mish(x)
    if x.dtype in (torch.bfloat16, torch.float16):
        return fast_mish(x.float()).to(x.dtype)
    if x.requires_grad and torch.is_grad_enabled():
        return _Mish.apply(x) if x.numel() >= FAST_MISH_MIN_NUMEL_GRAD else F.mish(x)
    return _mish_values(x) if x.numel() >= FAST_MISH_MIN_NUMEL else F.mish(x)


class Mish(nn.Module):
    """nn.Mish with fast_mish as its forward: the "mish" of every MLP in this package (no parameters, so the
    state_dict is nn.Mish's)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return fast_mish(x)
