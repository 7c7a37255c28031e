"""Diffusion math shared by the diffusion policy (apprfunc/diffusion_net.py) and the diffusion value network
(apprfunc/diffusion_value_net.py).

Conventions (generic over the sample shape and the conditioning):
- A step index `t` is 0-based: t = 0..T-1 stands for the paper's t = 1..T. It is either a LongTensor of shape [B]
  (one step per sample, as in training) or, for one step of the whole batch, a Python int (what the sampling loops
  pass: indexing with it needs no host sync and torch.compile traces it as a constant) or a 0-d LongTensor.
- `eps_fn(x_t, t) -> eps` predicts the noise of x_t; it closes over whatever it is conditioned on (s, or (s, a)).
- Every buffer is derived from the constructor arguments and is non-persistent: it stays out of state_dict, so a
  checkpoint can never silently replace the schedule that the Python-float copies below were built from.
"""
from __future__ import annotations

import math
import numbers
import warnings
from typing import Callable

import torch
from torch import nn
from torch.nn import functional as F

EpsFn = Callable[[torch.Tensor, "int | torch.Tensor"], torch.Tensor]
SCHEDULE_ARGS = {"vp": ("beta_min", "beta_max"), "linear": ("beta_start", "beta_end"), "cosine": ("cosine_s",)}
SCHEDULES = tuple(SCHEDULE_ARGS)
CLIP_GRADIENTS = ("hard", "inward")
# The noise variance of each reverse step: DDPM's posterior variance beta_t (1 - ab_{t-1}) / (1 - ab_t) (DACER, the
# spec's policy), beta_t itself (DDPM's other choice; the paper's DVN sampling equation), or "tweedie" (not the
# paper's; scalar samples only): the posterior variance plus c1_t^2 Var[x0 | x_t], the x0 uncertainty read off the
# noise predictor's slope (second-order Tweedie), also added at the last step. With the exact predictor of Gaussian
# data that reverse step is exact for any T. docs/diffusion.md has what each does to the DVN's return spread.
SAMPLING_VARIANCES = ("posterior", "beta", "tweedie")
# "tweedie": the slope d eps / d x_t by a forward difference of this step (chain units, float32: rounding error
# ~1e-7 / 1e-4 of eps), and the factor 1 - sqrt(1 - ab_t) slope of Var[x0 | x_t] = (1 - ab_t) / ab_t * factor kept
# in [0, TWEEDIE_MAX_FACTOR]. The factor is 1 with a flat prior and exceeds it only between separated modes; the
# cap keeps an untrained predictor's slope from blowing the chain's noise up.
TWEEDIE_STEP = 1e-4
TWEEDIE_MAX_FACTOR = 2.0
Box = tuple[float | torch.Tensor, float | torch.Tensor]  # clip bounds: numbers or 0-d tensors (the DVN's window)


def unused_schedule_args(schedule: str) -> set[str]:
    """The schedule arguments that `schedule` does not use (the other schedules' own)."""
    return {a for name, args in SCHEDULE_ARGS.items() if name != schedule for a in args}


class _InwardClamp(torch.autograd.Function):
    """clamp(x, lo, hi) forward; backward passes the gradient where x is inside the box and, where x is outside,
    only the part whose descent step points back inside (x > hi and dL/dx > 0, or x < lo and dL/dx < 0).

    Why: with a hard clamp a chain whose x0 predictions all sit outside the action box gets exactly zero gradient
    and can never come back (measured on Pendulum: a diffusion actor driven to the bound early stays there). A
    straight-through clamp would instead let x0 drift further out without limit."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, lo: float, hi: float) -> torch.Tensor:  # type: ignore[override]
        ctx.save_for_backward(x)
        ctx.lo, ctx.hi = lo, hi
        return x.clamp(lo, hi)

    @staticmethod
    def backward(ctx, grad: torch.Tensor):  # type: ignore[override]
        (x,) = ctx.saved_tensors
        blocked = ((x > ctx.hi) & (grad < 0)) | ((x < ctx.lo) & (grad > 0))
        return grad.masked_fill(blocked, 0.0), None, None


def clamp_box(x: torch.Tensor, lo: float | torch.Tensor, hi: float | torch.Tensor,
              gradient: str = "hard") -> torch.Tensor:
    """x clamped to [lo, hi]; gradient "hard" (torch.clamp: none outside) or "inward" (see _InwardClamp)."""
    if gradient not in CLIP_GRADIENTS:
        raise ValueError(f"clip gradient {gradient!r}; allowed: {', '.join(map(repr, CLIP_GRADIENTS))}")
    if gradient == "hard" or not torch.is_grad_enabled() or not x.requires_grad:
        return x.clamp(lo, hi)
    return _InwardClamp.apply(x, lo, hi)


def make_betas(num_steps: int, schedule: str = "vp", beta_min: float = 0.1, beta_max: float = 10.0,
               beta_start: float = 1e-4, beta_end: float = 2e-2, cosine_s: float = 0.008) -> torch.Tensor:
    """betas [T] in float64 for "vp" (DACER), "linear" (DDPM) or "cosine" (Nichol & Dhariwal)."""
    T = num_steps
    if isinstance(T, bool) or not isinstance(T, numbers.Integral) or T < 1:  # 2.5 failed inside randn, True was 1
        raise ValueError(f"num_steps={T!r}; allowed: an integer >= 1")
    T = int(T)
    if schedule == "vp" and not beta_min <= beta_max:  # a reversed schedule adds the most noise first
        raise ValueError(f"beta_min={beta_min} > beta_max={beta_max}; allowed: beta_min <= beta_max")
    if schedule == "linear" and not beta_start <= beta_end:
        raise ValueError(f"beta_start={beta_start} > beta_end={beta_end}; allowed: beta_start <= beta_end")
    if schedule == "vp":
        # alpha_t = exp(-b_min/T - 0.5 (b_max - b_min)(2t - 1)/T^2): alpha_bar_T = exp(-b_min - (b_max - b_min)/2)
        t = torch.arange(1, T + 1, dtype=torch.float64)
        betas = 1.0 - torch.exp(-beta_min / T - 0.5 * (beta_max - beta_min) * (2 * t - 1) / T ** 2)
    elif schedule == "linear":
        # DDPM's 1e-4..2e-2 are for T = 1000; scale by 1000/T (improved DDPM) so that a short chain still ends near
        # N(0, I), and cap at 0.999 as the cosine schedule does.
        scale = 1000.0 / T
        # T = 1: the one step is the last (linspace's single point is its start: alpha_bar_T 0.9, far from noise)
        betas = torch.linspace(beta_start * scale, beta_end * scale, T, dtype=torch.float64) if T > 1 else \
            torch.tensor([beta_end * scale], dtype=torch.float64)
        capped = int((betas > 0.999).sum())
        if capped > 1:  # T < 20 at the defaults (T = 20 caps its last step only): those steps are pure noise
            warnings.warn(f"schedule 'linear' at num_steps={T}: {capped} of {T} betas exceed 0.999 and are capped "
                          f"(beta_end * 1000 / T = {beta_end * scale:.3g}); lower beta_end, use more steps, or the "
                          f"'vp' or 'cosine' schedule", RuntimeWarning, stacklevel=3)
        betas = betas.clamp(max=0.999)
    elif schedule == "cosine":
        steps = torch.arange(T + 1, dtype=torch.float64) / T
        f = torch.cos((steps + cosine_s) / (1 + cosine_s) * math.pi / 2) ** 2
        betas = (1.0 - f[1:] / f[:-1]).clamp(max=0.999)
    else:
        raise ValueError(f"schedule={schedule!r}; allowed: {', '.join(map(repr, SCHEDULES))}")
    if not bool(((betas > 0) & (betas < 1)).all()):  # a zero beta divides by zero in the posterior
        need = {"vp": "beta_min >= 0 (or a negative one small enough that every step's beta stays positive), "
                      "and beta_max small enough that no step's beta rounds to 1",
                "linear": "beta_start > 0", "cosine": "cosine_s > 0"}[schedule]
        raise ValueError(f"schedule {schedule!r} with these parameters gives betas outside (0, 1): "
                         f"{betas.min().item():.3g} to {betas.max().item():.3g}; allowed: {need}")
    return betas


class DiffusionSchedule(nn.Module):
    """Precomputed DDPM quantities for a T-step chain, plus forward noising, the loss and ancestral sampling."""

    def __init__(self, num_steps: int = 20, schedule: str = "vp", beta_min: float = 0.1, beta_max: float = 10.0,
                 beta_start: float = 1e-4, beta_end: float = 2e-2, cosine_s: float = 0.008,
                 sampling_variance: str = "posterior") -> None:
        super().__init__()
        if sampling_variance not in SAMPLING_VARIANCES:
            raise ValueError(f"sampling_variance={sampling_variance!r}; allowed: "
                             f"{', '.join(map(repr, SAMPLING_VARIANCES))}")
        b = make_betas(num_steps, schedule, beta_min, beta_max, beta_start, beta_end, cosine_s)  # checks num_steps
        num_steps = int(num_steps)
        self.num_steps, self.schedule, self.sampling_variance = num_steps, schedule, sampling_variance
        a = 1.0 - b
        ab = torch.cumprod(a, 0)
        ab_prev = torch.cat((torch.ones(1, dtype=b.dtype), ab[:-1]))
        post_var = b * (1.0 - ab_prev) / (1.0 - ab)
        # DDPM: the variance at t = 0 is 0; its log is clipped to the value at t = 1 (never used for noise anyway).
        post_log_var = torch.log(torch.cat((post_var[1:2], post_var[1:]))) if num_steps > 1 else torch.zeros(1)
        table = dict(
            betas=b, alphas=a, alpha_bars=ab, alpha_bars_prev=ab_prev,
            sqrt_alpha_bars=ab.sqrt(), sqrt_one_minus_alpha_bars=(1.0 - ab).sqrt(),
            sqrt_recip_alpha_bars=ab.rsqrt(), sqrt_recipm1_alpha_bars=(1.0 / ab - 1.0).sqrt(),
            posterior_variance=post_var, posterior_log_variance=post_log_var,
            posterior_mean_coef1=b * ab_prev.sqrt() / (1.0 - ab),
            posterior_mean_coef2=(1.0 - ab_prev) * a.sqrt() / (1.0 - ab),
        )
        for name, value in table.items():
            self.register_buffer(name, value.float(), persistent=False)
        # the same quantities in float64: a float64 module (.double()) and float64 chains take them from here, so
        # that they are exact there, not float32 values widened (2e-6 off); other dtypes keep the float32 path
        self._exact = {name: value.double() for name, value in table.items()}
        # The sampling loop runs t = T-1 .. 0. Its per-step scalars: Python floats where an op takes a Scalar argument
        # (alpha=), 0-d tensors where a tensor is scaled (tensor * Python float costs a wrapped-number copy, ~2x).
        def rev(v: torch.Tensor) -> list[float]:
            return [float(u) for u in v.flip(0)]
        self._loop = list(zip(rev(table["sqrt_recipm1_alpha_bars"]), rev(table["posterior_mean_coef1"]),
                              rev(table["posterior_mean_coef2"]), rev((1.0 - ab_prev).sqrt())))
        step_std = torch.exp(0.5 * post_log_var) if sampling_variance == "posterior" else b.sqrt()
        self._loop_std = step_std.flip(0).float()  # per-step noise scale, loop order (the last step adds none)
        self._loop_std64 = step_std.flip(0).double()
        # "tweedie", loop order: ((1 - ab) / ab, sqrt(1 - ab), posterior variance, c1^2) of each step
        self._tweedie = list(zip(rev((1.0 - ab) / ab), rev((1.0 - ab).sqrt()), rev(post_var),
                                 rev(table["posterior_mean_coef1"] ** 2)))
        # noise draws of one chain: x_T and one per step but the last; "tweedie" adds noise at the last step too
        self.noise_steps = num_steps + (sampling_variance == "tweedie")
        self._cache: dict[tuple[torch.device, torch.dtype], tuple] = {}

    def _apply(self, fn, recurse: bool = True):  # noqa: ANN001 - nn.Module's signature
        """After a cast or a move (.double(), .to(device)): float64 buffers get the exact values, not widened float32
        ones, and the per-device loop tensors are made again."""
        super()._apply(fn, recurse)
        for name, exact in self._exact.items():
            buf = getattr(self, name)
            if buf.dtype == torch.float64:
                setattr(self, name, exact.to(buf.device))
        self._cache.clear()
        return self

    def extra_repr(self) -> str:
        return f"num_steps={self.num_steps}, schedule={self.schedule!r}, sampling_variance={self.sampling_variance!r}"

    def _check_step(self, t: torch.Tensor | int) -> None:
        """Refuse a negative t (indexing would read it from the end of the chain), once per call: as an int always,
        as a CPU tensor outside compiled code (a check of a CUDA tensor would wait for the device on every call)."""
        if isinstance(t, int):
            if not 0 <= t < self.num_steps:
                raise IndexError(f"diffusion step t={t}; allowed: 0 to {self.num_steps - 1}")
        elif t.device.type == "cpu" and not torch.compiler.is_compiling() and t.numel() and bool((t < 0).any()):
            raise IndexError(f"diffusion step t has negative entries (min {int(t.min())}); allowed: 0 to "
                             f"{self.num_steps - 1}")

    @staticmethod
    def _at(buf: torch.Tensor, t: torch.Tensor | int, x: torch.Tensor) -> torch.Tensor:
        """buf[t] shaped to broadcast against x ([B] -> [B, 1, ...]; a scalar step stays a scalar)."""
        v = buf[t]
        return v.reshape(v.shape + (1,) * (x.dim() - v.dim())) if v.dim() else v

    def q_sample(self, x0: torch.Tensor, t: torch.Tensor | int, noise: torch.Tensor) -> torch.Tensor:
        """x_t = sqrt(alpha_bar_t) x0 + sqrt(1 - alpha_bar_t) noise."""
        self._check_step(t)
        return self._at(self.sqrt_alpha_bars, t, x0) * x0 + self._at(self.sqrt_one_minus_alpha_bars, t, x0) * noise

    def predict_x0(self, x_t: torch.Tensor, t: torch.Tensor | int, eps: torch.Tensor) -> torch.Tensor:
        """The inverse of q_sample given the noise: x0 = x_t / sqrt(alpha_bar_t) - sqrt(1/alpha_bar_t - 1) eps."""
        self._check_step(t)
        return self._at(self.sqrt_recip_alpha_bars, t, x_t) * x_t - self._at(self.sqrt_recipm1_alpha_bars, t, x_t) * eps

    def posterior(self, x0: torch.Tensor, x_t: torch.Tensor, t: torch.Tensor | int
                  ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Mean, variance and clipped log-variance of q(x_{t-1} | x_t, x0)."""
        self._check_step(t)
        mean = self._at(self.posterior_mean_coef1, t, x0) * x0 + self._at(self.posterior_mean_coef2, t, x_t) * x_t
        var = self._at(self.posterior_variance, t, x_t).expand_as(x_t)
        return mean, var, self._at(self.posterior_log_variance, t, x_t).expand_as(x_t)

    def _loop_tensors(self, device: torch.device, dtype: torch.dtype) -> tuple:
        """(sqrt(1/ab), posterior coef2, sqrt(ab_prev), std) in loop order, made once per device and dtype. Built
        outside inference mode so that a chain with autograd can use what an acting call cached."""
        key = (device, dtype)
        if key not in self._cache:
            with torch.inference_mode(False), torch.no_grad():
                def rev(v: torch.Tensor) -> tuple[torch.Tensor, ...]:
                    return v.flip(0).to(device, dtype).unbind(0)
                if dtype == torch.float64:  # exact, whatever the module's own dtype
                    ex = self._exact
                    self._cache[key] = (rev(ex["sqrt_recip_alpha_bars"]), rev(ex["posterior_mean_coef2"]),
                                        rev(ex["alpha_bars_prev"].sqrt()), self._loop_std64.to(device))
                else:  # from the float32 buffers, as always (the same chains bit for bit)
                    self._cache[key] = (rev(self.sqrt_recip_alpha_bars.float()), rev(self.posterior_mean_coef2.float()),
                                        rev(self.alpha_bars_prev.float().sqrt()), self._loop_std.to(device, dtype))
        return self._cache[key]

    def draw_noise(self, shape: tuple[int, ...], generator: torch.Generator | None = None,
                   device: torch.device | str | None = None, dtype: torch.dtype | None = None) -> torch.Tensor:
        """All the noise of one chain in one call: [noise_steps, *shape] (noise_steps = T, or T + 1 for "tweedie");
        [0] is x_T, [k] the noise added by the k-th step."""
        dev = device if device is not None else self.betas.device
        return torch.randn((self.noise_steps, *shape), generator=generator, device=dev,
                           dtype=dtype or self.betas.dtype)

    def p_sample_loop(self, eps_fn: EpsFn, shape: tuple[int, ...], clip: Box | None = (-1.0, 1.0),
                      deterministic: bool = False, generator: torch.Generator | None = None,
                      noise: torch.Tensor | None = None, clip_gradient: str = "hard") -> torch.Tensor:
        """DDPM ancestral sampling from x_T ~ N(0, I), differentiable through every step (reparameterised).

        clip: box for the x0 prediction (the action box for a policy; None for an unbounded target such as a
        normalised return). The last step returns the (clipped) x0 prediction itself: its posterior mean is exactly
        x0 and no noise is added, so a clipped chain never leaves the box. clip_gradient: "hard" or "inward"
        (clamp_box). "inward" applies to the last clip only, the one that makes the action; the intermediate x0
        predictions keep the hard clip. At the early, noisy steps x0 = (x_t - sqrt(1 - ab) eps) / sqrt(ab) is far
        outside the box and scaled by 1 / sqrt(ab): passing their gradient made it noise, and a diffusion actor on
        the bimodal bandit stopped learning (its samples stayed spread over the box; docs/results.md).
        deterministic: no random draw at all. The chain starts at x_T = noise[0] if `noise` is given, else at the
        prior mean 0, and follows the posterior means without per-step noise. This is a deterministic map of the
        conditioning (an evaluation mode), NOT the mode of the model's distribution: for a multimodal model started
        at 0 it can land between modes. Use ddim_sample_loop for a deterministic map that keeps the marginal.
        noise: optional pre-drawn [noise_steps, *shape] noise (see draw_noise), e.g. shared between twin networks.
        sampling_variance "tweedie" (scalar samples, shape[-1] == 1): two eps calls per step (the second at
        x_t + TWEEDIE_STEP (1 + |x_t|) for the slope), and the last step adds sqrt(Var[x0 | x_1]) noise to its x0
        before the clip.
        """
        device, dtype, T = self.betas.device, self.betas.dtype, self.num_steps
        ra, c2_t, _, std = self._loop_tensors(device, dtype)
        if noise is not None and tuple(noise.shape) != (self.noise_steps, *shape):
            raise ValueError(f"noise has shape {tuple(noise.shape)}; expected (noise_steps, *shape) = "
                             f"{(self.noise_steps, *shape)}")
        tweedie = self.sampling_variance == "tweedie" and not deterministic
        if tweedie and shape[-1] != 1:
            raise ValueError(f"sampling_variance='tweedie' needs scalar samples (shape[-1] == 1); got shape {shape}")
        if deterministic:
            x = noise[0] if noise is not None else torch.zeros(shape, device=device, dtype=dtype)
        else:
            noise = self.draw_noise(shape, generator) if noise is None else noise
            x = noise[0]
            # std_k * noise_k for every step in one op; the last step adds none.
            scaled = () if tweedie else (noise[1:T] * std[:T - 1].view(T - 1, *(1,) * len(shape))).unbind(0)
        for k, (rm1, c1, c2, _) in enumerate(self._loop):
            eps = eps_fn(x, T - 1 - k)
            x0 = torch.add(x * ra[k], eps, alpha=-rm1)  # predict_x0
            if tweedie:  # Var[x0 | x_t] = (1 - ab) / ab (1 - sqrt(1 - ab) d eps / d x_t)
                r, s1, post_var, c1_sq = self._tweedie[k]
                x_h = x + TWEEDIE_STEP * (1.0 + x.abs())  # relative past 1: a float32 ulp stays far below it
                slope = (eps_fn(x_h, T - 1 - k) - eps) / (x_h - x)  # the step actually taken after rounding
                var_x0 = torch.rsub(slope, 1.0 / s1).mul(s1).clamp(0.0, TWEEDIE_MAX_FACTOR).mul(r)
                if k == T - 1:
                    x0 = torch.addcmul(x0, var_x0.clamp_min(1e-12).sqrt(), noise[T])  # a draw of x0, not its mean
            if clip is not None:
                x0 = clamp_box(x0, *clip, gradient=clip_gradient if k == T - 1 else "hard")
            if k == T - 1:
                return x0
            if tweedie:
                x = torch.addcmul(torch.add(x * c2, x0, alpha=c1), var_x0.mul(c1_sq).add(post_var).sqrt(), noise[k + 1])
                continue
            # posterior mean c1 x0 + c2 x_t (+ std noise)
            x = torch.add(x * c2_t[k] if deterministic else torch.add(scaled[k], x, alpha=c2), x0, alpha=c1)
        raise AssertionError("unreachable")

    def ddim_sample_loop(self, eps_fn: EpsFn, shape: tuple[int, ...], clip: Box | None = None,
                         generator: torch.Generator | None = None, noise: torch.Tensor | None = None) -> torch.Tensor:
        """DDIM (eta = 0) over all T steps: x_{t-1} = sqrt(ab_{t-1}) x0 + sqrt(1 - ab_{t-1}) eps.

        Deterministic given x_T (noise[0], or a fresh N(0, I) draw) and, unlike the noiseless DDPM path, it maps
        x_T ~ N(0, I) to (approximately) the model's distribution: the "shared initial noise, deterministic chain"
        option for twin value networks. Differentiable like p_sample_loop.
        """
        device, dtype = self.betas.device, self.betas.dtype
        ra, _, sab_prev, _ = self._loop_tensors(device, dtype)
        if noise is not None and tuple(noise.shape[1:]) != tuple(shape):  # x_T alone passed as noise: row 0 used
            raise ValueError(f"ddim_sample_loop: noise of shape {tuple(noise.shape)}; allowed: [k, *{tuple(shape)}] "
                             f"(noise[0] is x_T)")
        x = noise[0] if noise is not None else torch.randn(shape, generator=generator, device=device, dtype=dtype)
        for k, (rm1, _, _, s1ab_prev) in enumerate(self._loop):
            eps = eps_fn(x, self.num_steps - 1 - k)
            x0 = torch.add(x * ra[k], eps, alpha=-rm1)
            if clip is not None:
                x0 = x0.clamp(*clip)
                eps = (x * ra[k] - x0) / rm1  # the noise consistent with the clipped x0
            x = x0 if k == self.num_steps - 1 else torch.add(x0 * sab_prev[k], eps, alpha=s1ab_prev)
        return x

    def draw_loss_inputs(self, x0: torch.Tensor, generator: torch.Generator | None = None
                         ) -> tuple[torch.Tensor, torch.Tensor]:
        """(t ~ U{0..T-1} per row of x0, eps ~ N(0, I) of x0's shape): what diffusion_loss draws, in its order."""
        t = torch.randint(0, self.num_steps, (x0.shape[0],), generator=generator, device=x0.device)
        return t, torch.randn(x0.shape, generator=generator, device=x0.device, dtype=x0.dtype)

    def diffusion_loss(self, eps_fn: EpsFn, x0: torch.Tensor, generator: torch.Generator | None = None,
                       reduction: str = "mean", t: torch.Tensor | None = None,
                       noise: torch.Tensor | None = None) -> torch.Tensor:
        """L_simple = || eps - eps_fn(q_sample(x0, t, eps), t) ||^2, one t ~ U{0..T-1} per sample (row of x0).

        reduction "none" gives the per-sample loss [B] (mean over the sample's other dimensions). t and noise:
        pre-drawn (draw_loss_inputs), e.g. outside a compiled region; both or neither.
        """
        B = x0.shape[0]
        if (t is None) != (noise is None):
            raise ValueError("diffusion_loss: give both t and noise, or neither")
        if reduction not in ("mean", "none"):  # "sum" returned the per-sample vector silently
            raise ValueError(f"diffusion_loss: reduction={reduction!r}; allowed: 'mean', 'none'")
        t, eps = self.draw_loss_inputs(x0, generator) if t is None else (t, noise)
        pred = eps_fn(self.q_sample(x0, t, eps), t)
        if pred.shape != eps.shape:  # a [B, 1] prediction against [B] data broadcast into a [B, B] error
            raise ValueError(f"diffusion_loss: eps_fn returned shape {tuple(pred.shape)} for data of shape "
                             f"{tuple(eps.shape)}; allowed: the data's shape")
        err = F.mse_loss(pred, eps, reduction="none")
        per_sample = err.reshape(B, -1).mean(1)
        return per_sample.mean() if reduction == "mean" else per_sample


class TimeEmbedding(nn.Module):
    """Sinusoidal embedding (dim 16) of the integer step index, then Linear(32) - mish - Linear(dim) (DACER).

    The sinusoidal part takes only T values: it is a [T, dim] buffer. `table()` runs the MLP on all T rows in one
    call, which a sampling chain does once instead of once per step.
    """

    def __init__(self, num_steps: int, dim: int = 16, hidden: int = 32, activation: str = "mish") -> None:
        super().__init__()
        from gops_dsacd.apprfunc.mlp import mlp  # lazy: apprfunc imports this module

        self.dim = dim
        self.register_buffer("sinusoid", sinusoidal_embedding(torch.arange(num_steps), dim), persistent=False)
        self.mlp = mlp([dim, hidden, dim], activation, hidden_key="time_hidden")

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        """[B] or 0-d step indices -> [B, dim] or [dim]."""
        return self.mlp(self.sinusoid[t])

    def table(self) -> torch.Tensor:
        """[T, dim]: the embedding of every step."""
        return self.mlp(self.sinusoid)


def sinusoidal_embedding(t: torch.Tensor, dim: int, max_period: float = 10_000.0) -> torch.Tensor:
    """[N] positions -> [N, dim] = (sin(t f_j), cos(t f_j)), f_j geometric from 1 to 1/max_period."""
    if isinstance(dim, bool) or not isinstance(dim, int) or dim < 2:  # dim 1 has no frequency: every step looks alike
        raise ValueError(f"time_dim={dim!r}; allowed: an integer >= 2")
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, dtype=torch.float64, device=t.device)
                      / max(half - 1, 1))
    args = t.double()[:, None] * freqs[None]
    emb = torch.cat((torch.sin(args), torch.cos(args)), dim=-1)
    if dim % 2:
        emb = F.pad(emb, (0, 1))
    return emb.float()


class SinusoidalTimeEmbedding(nn.Module):
    """The sinusoidal part alone (no parameters): [B] step indices -> [B, dim]."""

    def __init__(self, dim: int = 16, max_period: float = 10_000.0) -> None:
        super().__init__()
        self.dim, self.max_period = dim, max_period

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        return sinusoidal_embedding(t.reshape(-1), self.dim, self.max_period).to(t.device)
