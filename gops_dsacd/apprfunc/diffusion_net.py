"""DiffusionNet: the diffusion policy of DACER / DSAC-D (algorithm_spec.md section 1), and its noise-prediction body.

`ConditionalEpsMLP` is eps(x_t, c, t) on concat(c, x_t, time embedding): the policy uses it with c = s and x = a,
the diffusion value network with c = (s, a) and x = z (output size 1). An action is one reverse DDPM chain of T
steps from a_T ~ N(0, I), differentiable end to end (reparameterised), the x0 prediction clipped to [-1, 1].
"""
from __future__ import annotations

from typing import Callable, Sequence

import torch
from torch import nn
from torch.autograd.function import once_differentiable
from torch.nn import functional as F

from gops_dsacd.apprfunc.mlp import get_activation, mlp
from gops_dsacd.utils.diffusion import DiffusionSchedule, TimeEmbedding

ACTION_BOX = (-1.0, 1.0)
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


def fast_mish(x: torch.Tensor) -> torch.Tensor:
    """mish, vectorised for large CPU tensors, PyTorch's kernel otherwise."""
    if x.device.type != "cpu":
        return F.mish(x)
    if x.requires_grad and torch.is_grad_enabled():
        return _Mish.apply(x) if x.numel() >= FAST_MISH_MIN_NUMEL_GRAD else F.mish(x)
    return _mish_values(x) if x.numel() >= FAST_MISH_MIN_NUMEL else F.mish(x)


def activation_fn(name: str) -> Callable[[torch.Tensor], torch.Tensor]:
    """The function form of a config activation (fast_mish for "mish") for the functional sampling loop."""
    return fast_mish if name == "mish" else get_activation(name)()


class ConditionalEpsMLP(nn.Module):
    """eps(x_t, c, t): MLP on concat(c, x_t, time embedding), `hidden_activation` between layers, linear output.

    The first layer is a plain Linear (so state_dict is ordinary) but a chain applies it in parts:
    W [c; x_t; emb] + b = (W_c c + b) + W_x x_t + W_e emb, where only W_x x_t changes from step to step.
    """

    def __init__(self, cond_dim: int, x_dim: int, hidden_sizes: Sequence[int] = (256, 256, 256),
                 hidden_activation: str = "mish", num_steps: int = 20, time_dim: int = 16,
                 time_hidden: int = 32) -> None:
        super().__init__()
        if len(hidden_sizes) < 1:
            raise ValueError("hidden_sizes must name at least one layer")
        self.cond_dim, self.x_dim, self.time_dim = cond_dim, x_dim, time_dim
        self.hidden_activation = hidden_activation
        self.time_emb = TimeEmbedding(num_steps, time_dim, time_hidden, "mish")
        self.first = nn.Linear(cond_dim + x_dim + time_dim, hidden_sizes[0])
        self.first_act = get_activation(hidden_activation)()
        self.rest = mlp([*hidden_sizes, x_dim], hidden_activation)

    def forward(self, x_t: torch.Tensor, cond: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """Per-sample form (training loss): x_t [B, x_dim], cond [B, cond_dim], t [B] or 0-d step indices."""
        emb = self.time_emb(t)
        if emb.dim() == 1:
            emb = emb.expand(x_t.shape[0], -1)
        act, tail = self._tail()
        return tail(act(self.first(torch.cat((cond, x_t, emb), dim=-1))))

    def _tail(self) -> tuple[Callable[[torch.Tensor], torch.Tensor], Callable[[torch.Tensor], torch.Tensor]]:
        """(activation, layers after the first hidden one) as plain functions over this module's parameters.

        (Pre-transposed contiguous weights would make each batch-1 matrix-vector product ~30 % faster, but the
        transposed copy of a 256 x 256 weight costs as much as it saves over a 20-step chain: not done.)
        """
        act = activation_fn(self.hidden_activation)
        linears = [m for m in self.rest if isinstance(m, nn.Linear)]
        hidden, (w_out, b_out) = [(m.weight, m.bias) for m in linears[:-1]], (linears[-1].weight, linears[-1].bias)

        def tail(h: torch.Tensor) -> torch.Tensor:
            for w, b in hidden:
                h = act(F.linear(h, w, b))
            return F.linear(h, w_out, b_out)

        return act, tail

    def chain_eps_fn(self, cond: torch.Tensor, n: int = 1) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
        """eps_fn(x_t, t) for a whole chain at fixed cond (n chains per row of cond, rows repeated in place).

        Everything that does not depend on x_t is hoisted out of the loop: bases[i] = W_c c + b + W_e emb(i) for
        all T steps in one broadcast add, and the layers run functionally (no Module call per layer and step).
        t must be a 0-d step index (the step the whole chain is at). Same values as forward(); gradients reach
        every parameter.
        """
        w_c, w_x, w_e = self.first.weight.split((self.cond_dim, self.x_dim, self.time_dim), dim=1)
        h_c = F.linear(cond, w_c, self.first.bias)
        if n > 1:
            h_c = h_c.repeat_interleave(n, dim=0)  # the cond part once per row, not once per sample
        bases = (h_c.unsqueeze(0) + F.linear(self.time_emb.table(), w_e).unsqueeze(1)).unbind(0)
        w_x_t = w_x.t().contiguous()  # a contiguous [x_dim, H] operand: ~30 % faster addmm at batch 1
        act, tail = self._tail()

        def eps_fn(x_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
            return tail(act(torch.addmm(bases[int(t)], x_t, w_x_t)))

        return eps_fn


class DiffusionNet(nn.Module):
    """obs -> action in [-1, 1], a sample of a conditional diffusion model (registry: DIFFUSION/DiffusionNet).

    forward(obs): one reparameterised sample [B, act_dim]; sample(obs, n=..): n per state; loss(obs, act): the
    diffusion (behaviour-cloning) loss; act(obs): the no-grad acting path. There is no log-density.
    """

    has_log_prob = False  # algorithms: no log pi for this policy (entropy comes from the mixture estimator)

    def __init__(self, obs_dim: int, act_dim: int, hidden_sizes: Sequence[int] = (256, 256, 256),
                 hidden_activation: str = "mish", num_steps: int = 20, schedule: str = "vp", beta_min: float = 0.1,
                 beta_max: float = 10.0, time_dim: int = 16, time_hidden: int = 32, beta_start: float = 1e-4,
                 beta_end: float = 2e-2, cosine_s: float = 0.008) -> None:
        # Schedule options are named, not **kwargs: create_apprfunc hands every policy_* key to a **kwargs class.
        super().__init__()
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.schedule = DiffusionSchedule(num_steps, schedule, beta_min, beta_max, beta_start, beta_end, cosine_s)
        self.eps_net = ConditionalEpsMLP(obs_dim, act_dim, hidden_sizes, hidden_activation, num_steps, time_dim,
                                         time_hidden)

    @property
    def num_steps(self) -> int:
        return self.schedule.num_steps

    def eps(self, obs: torch.Tensor, act_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """The noise prediction eps(s, a_t, t) for [B] (or 0-d) step indices t."""
        return self.eps_net(act_t, obs, t)

    def sample(self, obs: torch.Tensor, deterministic: bool = False, n: int = 1,
               generator: torch.Generator | None = None, noise: torch.Tensor | None = None) -> torch.Tensor:
        """Reparameterised actions: [B, act_dim] for n = 1, [B, n, act_dim] for n > 1 (the n samples of a state
        are folded into the batch, so the chain runs once at batch B*n).

        deterministic: no chain noise (see DiffusionSchedule.p_sample_loop): the same action for the same obs.
        noise: optional [T, B*n, act_dim] pre-drawn chain noise (row b*n + j is sample j of state b).
        """
        B = obs.shape[0]
        out = self.schedule.p_sample_loop(self.eps_net.chain_eps_fn(obs, n), (B * n, self.act_dim),
                                          clip=ACTION_BOX, deterministic=deterministic, generator=generator,
                                          noise=noise)
        return out.view(B, n, self.act_dim) if n > 1 else out

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """One reparameterised action per state, [B, act_dim], in [-1, 1]."""
        return self.sample(obs)

    def loss(self, obs: torch.Tensor, act: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """The diffusion loss L_simple of the actions `act` (in [-1, 1]) given obs: behaviour cloning."""
        return self.schedule.diffusion_loss(lambda a_t, t: self.eps_net(a_t, obs, t), act, generator)

    @torch.inference_mode()
    def act(self, obs: torch.Tensor, deterministic: bool = False,
            generator: torch.Generator | None = None) -> torch.Tensor:
        """Acting path, no autograd bookkeeping: obs [obs_dim] or [B, obs_dim] -> action [act_dim] or [B, act_dim]."""
        single = obs.dim() == 1
        a = self.sample(obs.unsqueeze(0) if single else obs, deterministic=deterministic, generator=generator)
        return a.squeeze(0) if single else a
