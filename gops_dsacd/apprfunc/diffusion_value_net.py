"""DiffusionValueNet: the diffusion value network (DVN) of DSAC-D (algorithm_spec.md section 4).

A conditional diffusion model of the return Z(s, a) on the policy's noise-prediction body (`ConditionalEpsMLP` with
c = (s, a) and x = z), the same schedule and reverse chain (`gops_dsacd.utils.diffusion`, `sample_chain`).
"""
from __future__ import annotations

from typing import Sequence

import torch
from torch import nn
from torch.nn import functional as F

from gops_dsacd.apprfunc import diffusion_net  # its COMPILE_MIN_ROWS read at call time: one knob for both nets
from gops_dsacd.apprfunc.diffusion_net import (CompiledFunction, ConditionalEpsMLP, _check_bool, _check_num_samples,
                                               _check_pairs, _check_tweedie_dtype, sample_chain)
from gops_dsacd.apprfunc.mlp import mlp
from gops_dsacd.utils.diffusion import DiffusionSchedule, unused_schedule_args

def _dvn_loss_terms(net: "DiffusionValueNet", x0: torch.Tensor, cond: torch.Tensor, t: torch.Tensor,
                    noise: torch.Tensor, head_target: torch.Tensor | None) -> torch.Tensor:
    """The DVN's loss from drawn steps and noise: L_simple, + weight * MSE(mean head, head_target) with the head."""
    loss = net.schedule.diffusion_loss(lambda x_t, tt: net.eps_net(x_t, cond, tt), x0, t=t, noise=noise)
    if net.mean_head is not None:
        loss = loss + net.mean_head_weight * F.mse_loss(net._head(cond), head_target)
    return loss


COMPILED_DVN_LOSS = CompiledFunction(_dvn_loss_terms, "compile_loss")


SPREAD_GAIN_MAX = 4.0  # bound of DiffusionValueNet.spread_gain: an untrained chain's spread is no guide


class DiffusionValueNet(nn.Module):
    """The diffusion value network (DVN) of DSAC-D: a conditional diffusion model of the return Z(s, a)
    (algorithm_spec.md section 4; registry: DIFFUSION/DiffusionValueNet).

    eps(z_t, (s, a), t) is the ConditionalEpsMLP body with cond = concat(obs, act) and x = z (size 1); the chain has
    x0 predictions clipped in the normalised space only, to +/- sample_clip (5) widened to the range of the training
    targets (track_target_range); the schedule is the policy's (DiffusionSchedule, VP by default).

    Normalised return space. The model lives in x = (z - z_mean) / z_std, z in reward units. The statistics are
    buffers (in state_dict; DSAC-D averages them into a target net at tau like the parameters, utils/common.
    polyak_update, so the target stays the running average of the online function):
    - norm_mode "running": z_mean, z_var (z_std = sqrt(z_var) floored at norm_min_std) track the training targets by
      an EMA of rate norm_rate, the first batch initialising them (z_count = number of target batches seen). One
      update treats the old statistics and the batch as a mixture of weights 1 - r and r:
      mean' = mean + r d, var' = (1 - r) var + r var_b + r (1 - r) d^2, d = mean_b - mean (no E[z^2] - mean^2
      cancellation at returns in the thousands). For stationary targets this converges to their mean and variance.
    - norm_mode "fixed": z_mean = norm_shift, z_std = norm_scale for good (e.g. from reward bounds); never updated.
    Raw returns are never clipped. Consequence of moving statistics: the model is trained on
    (z0 - z_mean) / z_std with the statistics of the moment and every sample / mean estimate is mapped back with the
    CURRENT statistics, so when they move, outputs in reward units move with them (by about the change of z_mean
    plus x times the change of z_std) until the network has followed. Bootstrapping compounds such lags: target
    nets that copied the statistics onto lagging parameters overestimated by 1.5 to 2 times (docs/results.md), so
    DSAC-D averages them. The mean head has an optional Pop-Art correction (mean_head_popart); the denoiser has
    none: a diffusion model's output law does not transform with an affine change of its data space.

    chain_target "residual" (not the paper's; needs the mean head): the chain models the return's deviation from
    the mean head, x = (z - head(s, a)) / z_std, the head taken as a constant in the loss, and samples come back as
    head(s, a) + z_std x. The location then comes from the head's regression, not from the chain. At a coarse
    scale the chain shrinks its sample means toward its data-space centre (benchmarks/dvn_location_slope.py), and
    bootstrapping z0 = r + gamma z' multiplies that shrinkage (docs/diffusion.md). A residual centred at 0 has
    nothing to shrink toward except its own mean. Default "return": the paper's model of z itself.

    spread_calibration (not the paper's; needs the mean head; off by default): sample() scales the chain's
    deviations from the mean head by spread_gain(), the square root of two EMAs (rate norm_rate), measured in
    loss() on its first spread_calibration_rows rows: the targets' mean squared deviation from the head over that
    of one uncalibrated chain sample at the same (s, a). Pooled over states: a state whose chain is narrower than
    the average stays narrower; a sample's offset from the head is scaled too, its location error included. What
    it did through bootstrapped targets: docs/results.md, "Calibrating the chain's spread". Cost: one more chain
    of spread_calibration_rows rows per loss.

    API: loss(obs, act, z_target) (noise-prediction loss on normalised targets; updates the statistics first);
    sample(obs, act, n) (reward units, [B] or [B, n]); mean_q(obs, act, estimator) ([B], differentiable w.r.t. act
    and the parameters); forward(obs, act) = mean_q with the default estimator; statistics() for logging.

    Mean-Q estimators (mean_estimator is the default of mean_q; "mean_head" by default, chosen by measurement:
    benchmarks/bench_dvn_mean_estimators.py, where it had the smallest error in Q and in dQ/da at ~1 % of the cost
    of sample_mean with M = 8):
    - "sample_mean": the average of n (default mean_samples) full reverse-chain samples, folded into the batch.
      Unbiased for the model's mean; Monte-Carlo noise ~ std(Z | s, a) / sqrt(n); cost n chains of T steps.
    - "x0_one_step": the x0 prediction of one eps call at t = T from z_T. For eps-prediction it is E[z0 | z_T, s, a],
      and z_T carries almost no information at t = T (alpha_bar_T = 0.0064 for the default VP schedule), so it is
      ~ E[z0 | s, a]: from z_T = 0 the bias is about -alpha_bar_T Cov(z0, z0^2) / 2 (normalised units), negligible.
      Cost: one body call. Its weakness: the eps error at t = T, a step with 1/T of the training signal, is
      amplified by sqrt(1 / alpha_bar_T - 1) (12.4 for the default schedule); trained nets give poor means.
    - "ddim_few_step": a deterministic DDIM chain (eta = 0) on ddim_steps steps evenly spaced from T to 1.
      CAUTION: DDIM follows the probability-flow ODE, which for a scalar z maps prior quantiles to data quantiles, so
      from z_T = 0 alone many steps tend to the conditional MEDIAN, not the mean (one step is x0_one_step): by
      default it averages mean_samples starts (below).
    - "mean_head": only when mean_estimator="mean_head" (the head then exists): a regression of E[z0 | s, a] trained
      inside loss() by MSE (weight mean_head_weight, 1) on the normalised targets or on the mean_target given (DSAC-D
      gives the TD target of means). mean_head_body "separate" (default): its own MLP on (s, a), hidden sizes and
      activation of the denoiser; "shared": a linear head on the denoiser's last hidden layer at the query input
      (z_t = 0, t = T). Measured on Pendulum (docs/diffusion.md): with the shared body the actor's signal is drowned
      by the denoising gradients and DSAC-D did not learn in 8 000 iterations; with its own body it reaches -98.
      Cost: one MLP call. Not a sample of the diffusion model.
    For the deterministic estimators (x0_one_step, ddim_few_step) n > 1 averages n starts at the prior's quantile
    midpoints z_T = Phi^-1((i + 1/2) / n), i < n (n = 1: z_T = 0): deterministic quadrature over z_T ~ N(0, 1),
    folded into the batch. Untrained, their first x0 prediction is about z_T / sqrt(alpha_bar_T) (12.5 z_T), clipped
    to the target window: a start with |z_T| beyond about 0.4 is clipped and carries no action gradient until the
    net has learned to cancel it (with n = 8 only the +/-0.16 pair passes at initialisation; a review probe).
    """

    role = "diffusion_q"  # what algorithms check it against (common_parts.require_networks)

    NORM_MODES = ("running", "fixed")
    MEAN_ESTIMATORS = ("sample_mean", "x0_one_step", "ddim_few_step", "mean_head")
    CHAIN_TARGETS = ("return", "residual")

    def __init__(self, obs_dim: int, act_dim: int, hidden_sizes: Sequence[int] = (256, 256, 256),
                 hidden_activation: str = "mish", num_steps: int = 20, schedule: str = "vp", beta_min: float = 0.1,
                 beta_max: float = 10.0, time_dim: int = 16, time_hidden: int = 32, beta_start: float = 1e-4,
                 beta_end: float = 2e-2, cosine_s: float = 0.008, norm_mode: str = "running",
                 norm_rate: float = 0.005, norm_scale: float = 1.0, norm_shift: float = 0.0,
                 norm_min_std: float = 1e-2, mean_estimator: str = "mean_head", mean_samples: int = 8,
                 ddim_steps: int | None = None, sample_clip: float | None = 5.0, mean_head_body: str = "separate",
                 mean_head_weight: float = 1.0, compile_chain: bool = False, matmul_dtype: str = "float32",
                 compile_loss: bool = False, mean_head_popart: bool = False, chain_target: str = "return",
                 sampling_variance: str = "posterior", spread_calibration: bool = False,
                 spread_calibration_rows: int = 64) -> None:
        super().__init__()
        _check_bool("compile_chain", compile_chain)
        _check_bool("spread_calibration", spread_calibration)
        _check_bool("mean_head_popart", mean_head_popart)
        _check_bool("compile_loss", compile_loss)
        self.compile_chain, self.compile_loss = compile_chain, compile_loss
        if norm_mode not in self.NORM_MODES:
            raise ValueError(f"norm_mode={norm_mode!r}; allowed: {', '.join(map(repr, self.NORM_MODES))}")
        if not 0.0 < norm_rate <= 1.0:
            raise ValueError(f"norm_rate={norm_rate}; allowed: a number in (0, 1]")
        if not norm_scale > 0.0 or not norm_min_std > 0.0:
            raise ValueError(f"norm_scale={norm_scale}, norm_min_std={norm_min_std}; allowed: numbers > 0")
        if mean_estimator not in self.MEAN_ESTIMATORS:
            raise ValueError(f"mean_estimator={mean_estimator!r}; allowed: "
                             f"{', '.join(map(repr, self.MEAN_ESTIMATORS))}")
        if mean_samples < 1:
            raise ValueError(f"mean_samples={mean_samples}; allowed: an integer >= 1")
        ddim_steps = min(4, num_steps) if ddim_steps is None else ddim_steps  # None: 4 steps, or T if shorter
        if mean_head_body not in ("shared", "separate"):
            raise ValueError(f"mean_head_body={mean_head_body!r}; allowed: 'shared', 'separate'")
        if not mean_head_weight > 0:
            raise ValueError(f"mean_head_weight={mean_head_weight}; allowed: a number > 0")
        if sample_clip is not None and not sample_clip > 0:
            raise ValueError(f"sample_clip={sample_clip}; allowed: a number > 0 or None")
        # x0 predictions clipped to +/- sample_clip standard deviations of the NORMALISED return: an untrained chain
        # amplifies its noise prediction by sqrt(1 / alpha_bar_T - 1) (12 for VP), and bootstrapped targets fed back
        # into the running statistics would otherwise blow the scale up before the network has learned anything.
        # The window widens to the training targets' range (target_lo / target_hi, see track_target_range): with
        # reward-fed statistics a terminal step of an alive-bonus task sits near -10 (docs/diffusion.md)
        self._clip = None if sample_clip is None else float(sample_clip)
        _check_tweedie_dtype(sampling_variance, matmul_dtype)
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.norm_mode, self.norm_rate, self.norm_min_std = norm_mode, norm_rate, norm_min_std
        self.mean_estimator, self.mean_samples, self.ddim_steps = mean_estimator, mean_samples, ddim_steps
        self.schedule = DiffusionSchedule(num_steps, schedule, beta_min, beta_max, beta_start, beta_end, cosine_s,
                                          sampling_variance)  # checks num_steps first
        self._check_ddim_steps(ddim_steps, num_steps)
        self.eps_net = ConditionalEpsMLP(obs_dim + act_dim, 1, hidden_sizes, hidden_activation, num_steps, time_dim,
                                         time_hidden, matmul_dtype)  # the mean head stays float32
        self.mean_head_body, self.mean_head_weight = mean_head_body, float(mean_head_weight)
        if mean_head_popart and mean_estimator != "mean_head":
            raise ValueError(f"mean_head_popart=True rescales the mean head, which needs mean_estimator='mean_head'; "
                             f"got mean_estimator={mean_estimator!r}")
        self.mean_head_popart = mean_head_popart
        if chain_target not in self.CHAIN_TARGETS:
            raise ValueError(f"chain_target={chain_target!r}; allowed: {', '.join(map(repr, self.CHAIN_TARGETS))}")
        if chain_target == "residual" and mean_estimator != "mean_head":
            raise ValueError(f"chain_target='residual' centres the chain on the mean head, which needs "
                             f"mean_estimator='mean_head'; got mean_estimator={mean_estimator!r}")
        self.chain_target = chain_target
        if spread_calibration and mean_estimator != "mean_head":
            raise ValueError(f"spread_calibration=True scales the chain's samples about the mean head, which needs "
                             f"mean_estimator='mean_head'; got mean_estimator={mean_estimator!r}")
        if isinstance(spread_calibration_rows, bool) or not isinstance(spread_calibration_rows, int) or \
                spread_calibration_rows < 1:
            raise ValueError(f"spread_calibration_rows={spread_calibration_rows!r}; allowed: an integer >= 1")
        self.spread_calibration, self.spread_calibration_rows = spread_calibration, spread_calibration_rows
        self.mean_head: nn.Module | None = None
        if mean_estimator == "mean_head":
            # "separate": its own MLP on (s, a) of the same sizes (no feature sharing with the denoiser)
            self.mean_head = nn.Linear(hidden_sizes[-1], 1) if mean_head_body == "shared" else \
                mlp([obs_dim + act_dim, *hidden_sizes, 1], hidden_activation)
        fixed = norm_mode == "fixed"
        self.register_buffer("z_mean", torch.tensor(float(norm_shift) if fixed else 0.0))
        self.register_buffer("z_var", torch.tensor(float(norm_scale) ** 2 if fixed else 1.0))
        self.register_buffer("z_std", torch.tensor(float(norm_scale) if fixed else 1.0))
        self.register_buffer("z_count", torch.tensor(0, dtype=torch.long))
        self.register_buffer("target_lo", torch.tensor(0.0))  # envelope of the normalised training targets
        self.register_buffer("target_hi", torch.tensor(0.0))
        # spread_calibration: EMAs of the squared deviation from the mean head of the training targets and of the
        # chain's own samples at the same (s, a), in chain space; their ratio is the samples' gain (1 while equal)
        self.register_buffer("spread_target_var", torch.tensor(1.0))
        self.register_buffer("spread_chain_var", torch.tensor(1.0))
        self._last_samples: tuple[torch.Tensor, int] | None = None  # (detached [B*n] reward-unit samples, n)
        self._ddim_plans: dict[int, list[tuple[int, float, float, float, float]]] = {}
        self._starts: dict[tuple[int, torch.device, torch.dtype], torch.Tensor] = {}
        # taken, but without effect with these choices (train warns when a user sets one: config.unread keys)
        self.unused_args = unused_schedule_args(schedule)
        self.unused_args |= {"norm_min_std", "mean_head_popart"} if fixed else {"norm_scale", "norm_shift"}
        if mean_estimator != "ddim_few_step":
            self.unused_args.add("ddim_steps")
        if mean_estimator not in ("sample_mean", "ddim_few_step"):
            self.unused_args.add("mean_samples")
        if mean_estimator != "mean_head":
            self.unused_args |= {"mean_head_body", "mean_head_weight"}
        if not spread_calibration:
            self.unused_args.add("spread_calibration_rows")

    @property
    def num_steps(self) -> int:
        return self.schedule.num_steps

    @staticmethod
    def _check_ddim_steps(k: int, num_steps: int) -> None:
        if not 1 <= k <= num_steps:
            raise ValueError(f"ddim_steps={k}; allowed: an integer from 1 to num_steps={num_steps}")

    # ---------------------------------------------------------------- normalisation
    def normalise(self, z: torch.Tensor) -> torch.Tensor:
        """Reward units -> model space, with the current statistics."""
        return (z - self.z_mean) / self.z_std

    def denormalise(self, x: torch.Tensor) -> torch.Tensor:
        """Model space -> reward units, with the current statistics."""
        return x * self.z_std + self.z_mean

    def chain_space(self, z: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """Returns z [B] (reward units) -> the chain's data space: (z - z_mean) / z_std, or with chain_target
        "residual" (z - head(s, a)) / z_std, the head's estimate taken as a constant."""
        if self.chain_target == "return":
            return self.normalise(z)
        with torch.no_grad():
            centre = self.denormalise(self._head(cond))
        return (z - centre) / self.z_std

    def chain_to_reward(self, x: torch.Tensor, cond: torch.Tensor, n: int = 1) -> torch.Tensor:
        """The inverse of chain_space for chain outputs x [B*n] (row b*n + j belongs to row b of cond)."""
        if self.chain_target == "return":
            return self.denormalise(x)
        centre = self.denormalise(self._head(cond))
        return (centre.repeat_interleave(n) if n > 1 else centre) + x * self.z_std

    @torch.no_grad()
    def update_statistics(self, z_target: torch.Tensor) -> None:
        """One EMA step of the running statistics from a batch of targets (any shape, reward units); the first batch
        initialises them. A no-op for norm_mode "fixed". No host sync (safe inside a CUDA update)."""
        if self.norm_mode == "fixed":
            return
        z = z_target.detach().reshape(-1).to(torch.float64)
        if z.numel() == 0:
            return
        m_b, v_b = z.mean(), z.var(unbiased=False)
        mean, var, r = self.z_mean.to(torch.float64), self.z_var.to(torch.float64), self.norm_rate
        d = m_b - mean
        first = self.z_count == 0
        new_mean = torch.where(first, m_b, mean + r * d)
        new_var = torch.where(first, v_b, (1.0 - r) * var + r * v_b + r * (1.0 - r) * d * d)
        new_std = new_var.sqrt().clamp(min=self.norm_min_std).to(self.z_std.dtype)
        self.preserve_head_outputs(new_mean.to(self.z_mean.dtype), new_std)
        self.z_mean.copy_(new_mean)
        self.z_var.copy_(new_var)
        self.z_std.copy_(new_std)
        self.z_count.add_(1)

    @torch.no_grad()
    def track_target_range(self, x0: torch.Tensor) -> None:
        """Widen the chain's clip window to the training targets x0 (chain space). target_lo / target_hi follow an
        envelope of the batch extremes: they jump out to a new extreme at once and relax toward the batch's at
        norm_rate, so the window follows the targets as the statistics move. The clip is then
        [min(-sample_clip, target_lo), max(sample_clip, target_hi)].

        Why: reward-fed statistics put z_std at H sqrt(Var r + 0.01 E[r]^2), so with an alive bonus a terminal step
        (Q = r) normalises to about -E[r] / (0.1 E[r]) = -10, where a fixed +/- 5 clip cut every sample of it off.
        No margin beyond the targets: a bootstrapped target r + gamma z' of a chain pinned at the edge lies inside
        the window unless the rewards themselves push it out, so the window cannot feed itself."""
        lo, hi = x0.detach().min().to(self.target_lo.dtype), x0.detach().max().to(self.target_hi.dtype)
        r = self.norm_rate
        self.target_lo.copy_(torch.minimum(lo, self.target_lo + r * (lo - self.target_lo)))
        self.target_hi.copy_(torch.maximum(hi, self.target_hi + r * (hi - self.target_hi)))

    def clip_window(self) -> tuple[torch.Tensor, torch.Tensor] | None:
        """(lo, hi) of the chain's x0 clip in chain space (0-d tensors), or None without a clip."""
        if self._clip is None:
            return None
        return self.target_lo.clamp(max=-self._clip), self.target_hi.clamp(min=self._clip)

    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                              error_msgs):  # type: ignore[no-untyped-def]
        # networks saved before the clip window existed load with an empty envelope (the plain +/- sample_clip)
        for name in ("target_lo", "target_hi"):
            state_dict.setdefault(prefix + name, torch.zeros_like(getattr(self, name)))
        for name in ("spread_target_var", "spread_chain_var"):  # and before spread_calibration: gain 1
            state_dict.setdefault(prefix + name, torch.ones_like(getattr(self, name)))
        super()._load_from_state_dict(state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                                      error_msgs)

    @torch.no_grad()
    def preserve_head_outputs(self, new_mean: torch.Tensor, new_std: torch.Tensor) -> None:
        """With mean_head_popart (Pop-Art, van Hasselt et al. 2016): before the statistics become (new_mean,
        new_std), rescale the head's output layer so that its estimate in reward units, z_mean + z_std * (w phi + b),
        stays what it was: w <- w std / std', b <- (std b + mean - mean') / std'. Otherwise the head lags the moving
        statistics, and bootstrapping compounds the lag (docs/results.md). A no-op where the statistics do not change
        (so a remote update that stores the statistics its worker already applied changes nothing) and at the first
        statistics; no host sync.
        The denoiser has no such exact correction: its output law does not transform with its data space."""
        if not self.mean_head_popart:
            return
        layer = self.mean_head if isinstance(self.mean_head, nn.Linear) else \
            [m for m in self.mean_head.modules() if isinstance(m, nn.Linear)][-1]
        # the first statistics replace the initial 0 / 1, which describe no data: nothing to preserve
        keep = (self.z_count == 0) | ((new_mean == self.z_mean) & (new_std == self.z_std))
        ratio = self.z_std / new_std
        layer.weight.copy_(torch.where(keep, layer.weight, layer.weight * ratio))
        layer.bias.copy_(torch.where(keep, layer.bias, (self.z_std * layer.bias + self.z_mean - new_mean) / new_std))

    # ---------------------------------------------------------------- training
    def loss(self, obs: torch.Tensor, act: torch.Tensor, z_target: torch.Tensor, update_stats: bool = True,
             generator: torch.Generator | None = None, mean_target: torch.Tensor | None = None) -> torch.Tensor:
        """L_simple of the targets z_target ([B] or [B, 1], reward units, treated as constants) given (s, a): one
        t ~ U{1..T} per sample, on normalised targets (the statistics are updated from this batch first when
        update_stats). With the mean head, + MSE(head, normalised target)."""
        _check_pairs(obs, act, net=self)
        B = obs.shape[0]
        if B == 0:
            raise ValueError("DiffusionValueNet.loss: an empty batch (0 rows); allowed: at least one row")
        if z_target.numel() != B:
            raise ValueError(f"z_target has {z_target.numel()} elements for a batch of {B}; expected [B] or [B, 1]")
        z = z_target.detach().reshape(B).to(self.z_mean.dtype)  # a float64 target would make x0 float64
        if mean_target is not None:
            mean_target = mean_target.to(self.z_mean.dtype)
        if update_stats:
            self.update_statistics(z)
        cond = torch.cat((obs, act), dim=-1)
        x0 = self.chain_space(z, cond).unsqueeze(1)
        if self._clip is not None:
            self.track_target_range(x0)
        t, noise = self.schedule.draw_loss_inputs(x0, generator)  # eagerly: compiled and eager draw the same
        head_target = None
        if self.mean_head is not None:  # mean_target: a lower-variance target for the head (e.g. a TD target of means)
            head_target = self.normalise(z if mean_target is None else mean_target.detach().reshape(B))
        if self.spread_calibration:  # after the loss's own draws: they stay what they were without the option
            self.track_spread(cond, x0.squeeze(1), generator)
        if self.compile_loss and B >= diffusion_net.COMPILE_MIN_ROWS:
            loss = COMPILED_DVN_LOSS(self, x0, cond, t, noise, head_target)
            if loss is not None:
                return loss
        return _dvn_loss_terms(self, x0, cond, t, noise, head_target)

    # ---------------------------------------------------------------- sampling
    def compiled_parts(self, rows: int) -> list[str]:
        """What a training batch of `rows` compiles on first use (see DiffusionNet.compiled_parts)."""
        enough = rows >= diffusion_net.COMPILE_MIN_ROWS
        return (["the diffusion chains"] * (self.compile_chain and enough
                                            and diffusion_net.COMPILED_CHAIN.error is None)
                + ["the value network's loss"] * (self.compile_loss and enough and COMPILED_DVN_LOSS.error is None))

    def sample(self, obs: torch.Tensor, act: torch.Tensor, n: int = 1, deterministic: bool = False,
               generator: torch.Generator | None = None, noise: torch.Tensor | None = None) -> torch.Tensor:
        """Returns in reward units (current statistics): [B] for n = 1, [B, n] for n > 1, from ONE reverse chain
        at batch B*n (row b*n + j is sample j of pair b). Reparameterised: differentiable w.r.t. act and the
        parameters. deterministic / noise ([noise_steps, B*n, 1]) as in DiffusionSchedule.p_sample_loop.
        An unbatched pair (obs [obs_dim], act [act_dim]) gives a 0-d sample (or [n]), as a batch of one."""
        n = _check_num_samples(n)
        if isinstance(obs, torch.Tensor) and isinstance(act, torch.Tensor) and obs.dim() == 1 and act.dim() == 1:
            return self.sample(obs.unsqueeze(0), act.unsqueeze(0), n, deterministic, generator, noise)[0]
        _check_pairs(obs, act, unbatched=True, net=self)
        B = obs.shape[0]
        cond = torch.cat((obs, act), dim=-1)
        x = self._chain_x(cond, n, deterministic, generator, noise)
        if self.spread_calibration:  # x scaled about the head's place in chain space
            centre = self._head_in_chain_space(cond)
            if centre is None:
                x = self.spread_gain() * x
            else:
                centre = centre.repeat_interleave(n) if n > 1 else centre
                x = centre + self.spread_gain() * (x - centre)
        z = self.chain_to_reward(x, cond, n)
        self._last_samples = (z.detach(), n)
        return z.view(B, n) if n > 1 else z

    def _chain_x(self, cond: torch.Tensor, n: int = 1, deterministic: bool = False,
                 generator: torch.Generator | None = None, noise: torch.Tensor | None = None) -> torch.Tensor:
        """The chain's own outputs [B*n] in its data space (chain_space), without the spread calibration."""
        x = sample_chain(self.eps_net, self.schedule, cond, n, (cond.shape[0] * n, 1), self.clip_window(),
                         deterministic, generator, noise, compile_chain=self.compile_chain)
        return x.squeeze(1)

    def _head_in_chain_space(self, cond: torch.Tensor) -> torch.Tensor | None:
        """Where the mean head lies in chain space: the normalised head for the "return" chain; None (at 0) for the
        chains centred on it."""
        return self._head(cond) if self.chain_target == "return" else None

    # ---------------------------------------------------------------- spread calibration
    def spread_gain(self) -> torch.Tensor:
        """The factor (0-d) by which sample() scales the chain's deviations from the mean head (in chain space):
        sqrt of the training targets' mean squared deviation over the chain's own, clamped to
        [1 / SPREAD_GAIN_MAX, SPREAD_GAIN_MAX]."""
        # clamped: a stale remote update's merged step ("ema": current + its change) can cross 0, and a NaN gain
        # would reach every bootstrapped target
        ratio = self.spread_target_var.clamp(min=0.0) / self.spread_chain_var.clamp(min=1e-12)
        return ratio.sqrt().clamp(1.0 / SPREAD_GAIN_MAX, SPREAD_GAIN_MAX)

    @torch.no_grad()
    def track_spread(self, cond: torch.Tensor, x0: torch.Tensor, generator: torch.Generator | None = None) -> None:
        """One EMA step (rate norm_rate) of spread_target_var and spread_chain_var from the first
        spread_calibration_rows rows: the targets' (x0 [B], already in chain space) and one uncalibrated chain
        sample's squared deviation from the mean head at the same (s, a), in chain space (normalised units).

        Why: a trained chain returns a law narrower (or wider) than the targets it learned from, and the target
        z0 = r + gamma z' takes its samples back in, so the error compounds through every bootstrapped step
        (docs/results.md: a 20-step chain narrows by about a quarter per pass and the law collapses to a lump nine
        steps from the reward that draws it). Scaled by the gain, the samples' mean squared deviation matches the
        targets' (pooled over states), so the bootstrapped law keeps its spread. The chain's location offset from
        the head is scaled with it (so "sample_mean" estimates move; the head and the ddim estimators do not)."""
        rows = min(self.spread_calibration_rows, cond.shape[0])
        c = cond[:rows]
        centre = self._head_in_chain_space(c)
        centre = 0.0 if centre is None else centre
        target_var = (x0[:rows] - centre).square().mean()
        chain_var = (self._chain_x(c, generator=generator) - centre).square().mean()
        self.spread_target_var.lerp_(target_var.to(self.spread_target_var.dtype), self.norm_rate)
        self.spread_chain_var.lerp_(chain_var.to(self.spread_chain_var.dtype), self.norm_rate)

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """Mean Q [B] with the default estimator (mean_estimator)."""
        return self.mean_q(obs, act)

    # ---------------------------------------------------------------- mean Q
    def mean_q(self, obs: torch.Tensor, act: torch.Tensor, estimator: str | None = None, n: int | None = None,
               ddim_steps: int | None = None, generator: torch.Generator | None = None) -> torch.Tensor:
        """An estimate of E[Z | s, a] in reward units, [B], differentiable w.r.t. act and the parameters.

        estimator: None = mean_estimator; see the class docstring. n: samples for "sample_mean" and quantile starts
        for "ddim_few_step" (None = mean_samples for both), quantile starts for "x0_one_step" (None = 1: z_T = 0);
        must be None or 1 for "mean_head". ddim_steps: None = the constructor's. generator: only "sample_mean"
        draws.
        """
        if isinstance(obs, torch.Tensor) and isinstance(act, torch.Tensor) and obs.dim() == 1 and act.dim() == 1:
            return self.mean_q(obs.unsqueeze(0), act.unsqueeze(0), estimator, n, ddim_steps, generator)[0]
        _check_pairs(obs, act, unbatched=True, net=self)  # unbatched: a 0-d estimate, as a batch of one
        if n is not None:
            n = _check_num_samples(n)
        est = self.mean_estimator if estimator is None else estimator
        if est == "sample_mean":
            m = self.mean_samples if n is None else n
            z = self.sample(obs, act, n=m, generator=generator)
            return z.mean(1) if m > 1 else z
        cond = torch.cat((obs, act), dim=-1)
        if est == "mean_head":
            if self.mean_head is None:
                raise ValueError("estimator 'mean_head' needs a net built with mean_estimator='mean_head'")
            if n not in (None, 1):
                raise ValueError(f"n={n}; the mean head takes no samples (None or 1)")
            return self.denormalise(self._head(cond))
        if est not in ("x0_one_step", "ddim_few_step"):
            raise ValueError(f"estimator={est!r}; allowed: {', '.join(map(repr, self.MEAN_ESTIMATORS))}")
        m = (1 if est == "x0_one_step" else self.mean_samples) if n is None else n
        x_T = self._prior_quantiles(m, cond.shape[0], cond.device, cond.dtype)
        k = 1 if est == "x0_one_step" else (self.ddim_steps if ddim_steps is None else ddim_steps)
        x0 = self._ddim(cond, x_T, k, m).view(cond.shape[0], m).mean(1)
        return self.chain_to_reward(x0, cond)

    def _prior_quantiles(self, m: int, B: int, device: torch.device, dtype: torch.dtype) -> torch.Tensor:
        """[B*m, 1] starts, row b*m + i = Phi^-1((i + 1/2) / m) (0 for m = 1)."""
        key = (m, device, dtype)
        if key not in self._starts:
            with torch.inference_mode(False), torch.no_grad():
                u = (torch.arange(m, dtype=torch.float64) + 0.5) / m
                self._starts[key] = torch.special.ndtri(u).to(device, dtype)
        return self._starts[key].repeat(B).unsqueeze(1)

    def _ddim_plan(self, k: int) -> list[tuple[int, float, float, float, float]]:
        """Per step of a k-step DDIM chain: (t, sqrt(1/ab_t), sqrt(1/ab_t - 1), sqrt(ab_next), sqrt(1 - ab_next)),
        t on round(linspace(T - 1, 0, k)) (0-based); the last step returns its x0 prediction."""
        if k not in self._ddim_plans:
            self._check_ddim_steps(k, self.num_steps)
            T = self.num_steps
            ts = [T - 1] if k == 1 else sorted({round(T - 1 - i * (T - 1) / (k - 1)) for i in range(k)}, reverse=True)
            betas = self.schedule.betas.detach().cpu().double()
            ab = torch.cumprod(1.0 - betas, 0)
            plan = []
            for j, t in enumerate(ts):
                nxt = ab[ts[j + 1]] if j + 1 < len(ts) else torch.tensor(1.0, dtype=torch.float64)
                plan.append((t, float(ab[t].rsqrt()), float((1.0 / ab[t] - 1.0).sqrt()), float(nxt.sqrt()),
                             float((1.0 - nxt).sqrt())))
            self._ddim_plans[k] = plan
        return self._ddim_plans[k]

    def _ddim(self, cond: torch.Tensor, x_T: torch.Tensor, k: int, n: int = 1) -> torch.Tensor:
        """The x0 of a k-step DDIM chain (eta = 0) from x_T [B*n, 1] (n starts per row of cond), model space. Each
        x0 prediction is clipped to the chain's window as in sample() (with the noise consistent with the clipped
        x0, as ddim_sample_loop), so these estimates stay in the range the chain itself can produce."""
        plan, window = self._ddim_plan(k), self.clip_window()
        if k == 1:  # one body call, no T-row time table
            t, ra, rm1, _, _ = plan[0]
            c = cond.repeat_interleave(n, dim=0) if n > 1 else cond
            eps = self.eps_net(x_T, c, torch.tensor(t, device=cond.device))
            x0 = torch.add(x_T * ra, eps, alpha=-rm1)
            return (x0 if window is None else torch.clamp(x0, *window)).squeeze(1)
        eps_fn = self.eps_net.chain_eps_fn(cond, n)
        x = x_T
        for j, (t, ra, rm1, s_next, s1_next) in enumerate(plan):
            eps = eps_fn(x, torch.tensor(t))
            x0 = torch.add(x * ra, eps, alpha=-rm1)
            if window is not None:
                x0 = torch.clamp(x0, *window)
                eps = (x * ra - x0) / rm1
            if j == len(plan) - 1:
                return x0.squeeze(1)
            x = torch.add(x0 * s_next, eps, alpha=s1_next)
        raise AssertionError("unreachable")

    def _head(self, cond: torch.Tensor) -> torch.Tensor:
        """The mean head [B] (model space): its own MLP on cond ("separate"), or a linear head on the denoiser's last
        hidden layer at the query input z_t = 0, t = T ("shared")."""
        if self.mean_head_body == "separate":
            return self.mean_head(cond).squeeze(1)
        e = self.eps_net
        B = cond.shape[0]
        emb = e.time_emb(torch.tensor(self.num_steps - 1, device=cond.device)).expand(B, -1)
        h = e.first_act(e.first(torch.cat((cond, cond.new_zeros(B, 1), emb), dim=-1)))
        for m in list(e.rest)[:-2]:  # rest = [Linear, act] * layers; drop the output Linear and its activation
            h = m(h)
        return self.mean_head(h).squeeze(1)

    # ---------------------------------------------------------------- logging
    def statistics(self) -> dict[str, float]:
        """For logging: the normalisation statistics and, once sample() (or mean_q "sample_mean") has run, the mean
        and std of the last samples drawn (all of them) and, for n > 1, the mean over pairs of the within-pair std
        (the model's aleatoric spread). One host sync per value; call at logging intervals."""
        out = {"z_mean": float(self.z_mean), "z_std": float(self.z_std), "z_count": float(self.z_count)}
        if self.spread_calibration:
            out["spread_gain"] = float(self.spread_gain())
        if self._last_samples is not None:
            z, n = self._last_samples
            out["sample_mean"] = float(z.mean())
            out["sample_std"] = float(z.std(correction=0))
            if n > 1:
                out["sample_std_within"] = float(z.view(-1, n).std(dim=1, correction=0).mean())
        return out
