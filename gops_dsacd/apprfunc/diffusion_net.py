"""DiffusionNet: the diffusion policy of DACER / DSAC-D (algorithm_spec.md section 1), and its noise-prediction body.

`ConditionalEpsMLP` is eps(x_t, c, t) on concat(c, x_t, time embedding): the policy uses it with c = s and x = a,
the diffusion value network (diffusion_value_net.py) with c = (s, a) and x = z (output size 1). An action is one
reverse DDPM chain of T steps from a_T ~ N(0, I), differentiable end to end (reparameterised), the x0 prediction
clipped to [-1, 1].
"""
from __future__ import annotations

import numbers
import warnings
from typing import Callable, Sequence

import torch
from torch import nn
from torch.nn import functional as F

from gops_dsacd.apprfunc.activation import fast_mish, mish_formula  # noqa: F401 (re-exported)
from gops_dsacd.apprfunc.mlp import check_layer_sizes, get_activation, mlp
from gops_dsacd.utils.diffusion import (CLIP_GRADIENTS, TWEEDIE_STEP, Box, DiffusionSchedule, TimeEmbedding,
                                       unused_schedule_args)

ACTION_BOX = (-1.0, 1.0)
MATMUL_DTYPES = {"float32": None, "bfloat16": torch.bfloat16}  # None: the parameters' own dtype, no casts


def activation_fn(name: str) -> Callable[[torch.Tensor], torch.Tensor]:
    """The function form of a config activation (fast_mish for "mish") for the functional sampling loop."""
    return fast_mish if name == "mish" else get_activation(name)()


def warn_if_bfloat16_is_slow_here(matmul_dtype: str) -> None:
    """bfloat16 products need AVX512-BF16 / AMX on an x86 CPU: on an AVX2-only VM one 2048^3 product took 59 s
    against 0.15 s in float32 (docs/benchmarks.md). Warn where no GPU is visible and torch reports no AVX-512."""
    if matmul_dtype != "bfloat16" or torch.cuda.is_available():
        return
    capability = torch.backends.cpu.get_cpu_capability()
    if "AVX512" not in capability and "AMX" not in capability:
        warnings.warn(f"matmul_dtype='bfloat16' on a CPU whose torch capability is {capability!r} (no AVX-512): "
                      f"bfloat16 products may run hundreds of times slower than float32 here; use 'float32'",
                      RuntimeWarning, stacklevel=3)


class ConditionalEpsMLP(nn.Module):
    """eps(x_t, c, t): MLP on concat(c, x_t, time embedding), `hidden_activation` between layers, linear output.

    The first layer is a plain Linear (so state_dict is ordinary) but a chain applies it in parts:
    W [c; x_t; emb] + b = (W_c c + b) + W_x x_t + W_e emb, where only W_x x_t changes from step to step.

    matmul_dtype "bfloat16": the hidden layers (products, biases, activations, and their backward) run in
    bfloat16, from bfloat16 copies of the weights made once per call or chain (differentiable casts; a chain's T
    steps add their weight gradients up on that copy, in bfloat16, before it reaches the float32 .grad). The output
    layer, the eps it returns, the chain's own arithmetic, the parameters and the optimizer stay in the parameters'
    dtype. On CPUs with AMX or AVX512-BF16 the products are 3 to 4 times faster (docs/benchmarks.md); elsewhere
    bfloat16 is emulated and slow. "float32" (default): no casts at all, everything in the parameters' dtype.
    """

    def __init__(self, cond_dim: int, x_dim: int, hidden_sizes: Sequence[int] = (256, 256, 256),
                 hidden_activation: str = "mish", num_steps: int = 20, time_dim: int = 16,
                 time_hidden: int = 32, matmul_dtype: str = "float32") -> None:
        super().__init__()
        if len(hidden_sizes) < 1:
            raise ValueError("hidden_sizes must name at least one layer")
        check_layer_sizes(hidden_sizes)  # 0 built a network of constant output, with a torch warning only
        if matmul_dtype not in MATMUL_DTYPES:
            raise ValueError(f"matmul_dtype={matmul_dtype!r}; allowed: {', '.join(map(repr, MATMUL_DTYPES))}")
        self.matmul_dtype, self.low_dtype = matmul_dtype, MATMUL_DTYPES[matmul_dtype]
        warn_if_bfloat16_is_slow_here(matmul_dtype)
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
        h, low = torch.cat((cond, x_t, emb), dim=-1), self.low_dtype
        h = self.first(h) if low is None else F.linear(h.to(low), self.first.weight.to(low), self.first.bias.to(low))
        return tail(act(h))

    def _tail(self) -> tuple[Callable[[torch.Tensor], torch.Tensor], Callable[[torch.Tensor], torch.Tensor]]:
        """(activation, layers after the first hidden one) as plain functions over this module's parameters.

        (Pre-transposed contiguous weights would make each batch-1 matrix-vector product ~30 % faster, but the
        transposed copy of a 256 x 256 weight costs as much as it saves over a 20-step chain: not done.)
        """
        act, low = activation_fn(self.hidden_activation), self.low_dtype
        linears = [m for m in self.rest if isinstance(m, nn.Linear)]
        hidden = [(m.weight, m.bias) if low is None else (m.weight.to(low), m.bias.to(low)) for m in linears[:-1]]
        w_out, b_out = linears[-1].weight, linears[-1].bias  # the small output layer in the parameters' dtype

        def tail(h: torch.Tensor) -> torch.Tensor:
            for w, b in hidden:
                h = act(F.linear(h, w, b))
            return F.linear(h.to(w_out.dtype), w_out, b_out)  # .to: a no-op without low_dtype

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
        low = self.low_dtype
        time_part = F.linear(self.time_emb.table(), w_e)  # [T, H]
        w_x_t = w_x.t().contiguous()  # a contiguous [x_dim, H] operand: ~30 % faster addmm at batch 1
        if low is not None:
            w_x_t = w_x_t.to(low)
        act, tail = self._tail()
        if time_part.shape[0] * h_c.numel() * h_c.element_size() <= BASES_MAX_BYTES:
            bases = h_c.unsqueeze(0) + time_part.unsqueeze(1)  # summed in float32, then cast once
            bases = (bases if low is None else bases.to(low)).unbind(0)

            def eps_fn(x_t: torch.Tensor, t: int | torch.Tensor) -> torch.Tensor:
                return tail(act(torch.addmm(bases[int(t)], x_t if low is None else x_t.to(low), w_x_t)))
        else:  # many rows (the entropy estimate's 256 x 200): one add per step, not all T bases in memory at once
            def eps_fn(x_t: torch.Tensor, t: int | torch.Tensor) -> torch.Tensor:
                base = h_c + time_part[int(t)]
                return tail(act(torch.addmm(base if low is None else base.to(low), x_t if low is None else
                                            x_t.to(low), w_x_t)))

        return eps_fn


# The chain's per-step first-layer inputs (cond part + time part, [T, rows, H]) are built once when they fit in this
# many bytes (5 MB for an update's 256 rows at T = 20, H = 256); beyond it (200 samples of 256 states: 1 GiB) each
# step adds its time part itself.
BASES_MAX_BYTES = 64 * 2 ** 20


# ---------------------------------------------------------------------------------------------- compiled chains
# compile_chain=True runs a whole reverse chain (all T steps) as one torch.compile graph, forward and backward: the
# element-wise work between the matrix products (mish, its derivative, the chain's adds) fuses into a few loops.
# compile_loss=True (the DVN) does the same for its training loss. Measured at HalfCheetah sizes
# (benchmarks/bench_dsac_d.py --compile): docs/benchmarks.md. Small batches stay eager: a compiled call has a fixed
# overhead, and batch-1 acting was measured slower compiled.
COMPILE_MIN_ROWS = 64
# One function compiles to a graph per network kind (policy / DVN: other input widths), autograd or not, dtype and
# batch-size class: DSAC-D beside DACER in one process needs more than dynamo's default limit of 8, past which the
# chains would silently run eagerly. Raised for these functions' compilations only.
CHAIN_RECOMPILE_LIMIT = 64
_OUT_OF_MEMORY = getattr(torch, "OutOfMemoryError", torch.cuda.OutOfMemoryError)  # the generic name: torch >= 2.5


class CompiledFunction:
    """torch.compile(fn, dynamic=True), made on first use. If compiling fails (no C++ compiler, unsupported device),
    a RuntimeWarning says why once, this call returns fn's eager result and every later call returns None: the
    caller then runs fn eagerly. A call that fails eagerly too (bad input: a wrong shape or dtype) raises fn's own
    error and leaves compilation on for the other networks of the process."""

    def __init__(self, fn: Callable, option: str) -> None:
        self.fn, self.option = fn, option
        self.compiled: Callable | None = None
        self.error: str | None = None

    def __call__(self, *args: object) -> torch.Tensor | None:
        if self.error is not None:
            return None
        if self.compiled is None:
            self.compiled = torch.compile(self.fn, dynamic=True)
        # dynamo's name for that limit: "recompile_limit" since torch 2.7, "cache_size_limit" before
        limit = "recompile_limit" if hasattr(torch._dynamo.config, "recompile_limit") else "cache_size_limit"
        try:
            with torch._dynamo.config.patch(**{limit: CHAIN_RECOMPILE_LIMIT}):
                return self.compiled(*args)
        except _OUT_OF_MEMORY:  # not a compile failure: the caller must see it
            raise
        except Exception as err:  # noqa: BLE001 - a compile failure, or the input's own error: eager tells which
            failure = f"{type(err).__name__}: {err}"
        out = self.fn(*args)  # raises the input's error as eager code would (outside the except: no chained trace)
        self.error = failure
        warnings.warn(f"{self.option}: torch.compile failed, this part runs eagerly from now on "
                      f"({self.error[:400]})", RuntimeWarning, stacklevel=3)
        return out


def _chain(eps_net: ConditionalEpsMLP, schedule: DiffusionSchedule, cond: torch.Tensor, n: int, noise: torch.Tensor,
           clip: Box | None, clip_gradient: str) -> torch.Tensor:
    return schedule.p_sample_loop(eps_net.chain_eps_fn(cond, n), tuple(noise.shape[1:]), clip=clip, noise=noise,
                                  clip_gradient=clip_gradient)


COMPILED_CHAIN = CompiledFunction(_chain, "compile_chain")


def sample_chain(eps_net: ConditionalEpsMLP, schedule: DiffusionSchedule, cond: torch.Tensor, n: int,
                 shape: tuple[int, ...], clip: Box | None, deterministic: bool = False,
                 generator: torch.Generator | None = None, noise: torch.Tensor | None = None,
                 clip_gradient: str = "hard", compile_chain: bool = False) -> torch.Tensor:
    """One reverse chain of eps_net at cond (n chains per row), [shape]: DiffusionSchedule.p_sample_loop, eagerly or,
    with compile_chain, stochastic and at least COMPILE_MIN_ROWS rows, as one compiled graph. The noise is drawn
    eagerly either way (same generator, same values), so both paths give the same samples up to rounding."""
    if compile_chain and not deterministic and shape[0] >= COMPILE_MIN_ROWS and COMPILED_CHAIN.error is None:
        if noise is None:
            noise = schedule.draw_noise(shape, generator, device=cond.device, dtype=cond.dtype)
        elif tuple(noise.shape) != (schedule.noise_steps, *shape):  # the traced chain takes its shape from noise
            raise ValueError(f"noise has shape {tuple(noise.shape)}; expected (noise_steps, *shape) = "
                             f"{(schedule.noise_steps, *shape)}")
        schedule._loop_tensors(cond.device, cond.dtype)  # fill the cache outside the traced region
        out = COMPILED_CHAIN(eps_net, schedule, cond, n, noise, clip, clip_gradient)
        if out is not None:
            return out
    return schedule.p_sample_loop(eps_net.chain_eps_fn(cond, n), shape, clip=clip, deterministic=deterministic,
                                  generator=generator, noise=noise, clip_gradient=clip_gradient)


def _check_num_samples(n: object) -> int:
    """n as an int (a numpy integer too)."""
    if isinstance(n, bool) or not isinstance(n, numbers.Integral) or n < 1:
        raise ValueError(f"n={n!r}; allowed: an integer >= 1 (samples per row)")
    return int(n)


def _check_rows(name: str, x: torch.Tensor, unbatched: bool = True, net: nn.Module | None = None) -> None:
    """x is a [batch, dim] tensor (of net's parameter dtype, where net is given): torch's own errors said 'no
    attribute dim' for numpy input and 'mat1 and mat2 must have the same dtype' for float64 into float32."""
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name} is a {type(x).__name__}; allowed: a torch.Tensor (utils.controller.TrainedPolicy "
                        "takes numpy observations)")
    if x.dim() != 2:
        also = f" or unbatched [{name}_dim]" if unbatched else ""
        raise ValueError(f"{name} has shape {tuple(x.shape)}; allowed: [batch, {name}_dim]{also}")
    if net is not None:
        dtype = next(net.parameters()).dtype
        if x.dtype != dtype:
            raise TypeError(f"{name} is {str(x.dtype).replace('torch.', '')}, the network's parameters "
                            f"{str(dtype).replace('torch.', '')}; allowed: {name}.to({dtype}) (or the network "
                            "converted with .to(dtype))")


def _check_pairs(obs: torch.Tensor, act: torch.Tensor, unbatched: bool = False, net: nn.Module | None = None
                 ) -> None:
    _check_rows("obs", obs, unbatched, net)
    _check_rows("act", act, unbatched, net)
    if obs.shape[0] != act.shape[0]:
        raise ValueError(f"obs has {obs.shape[0]} rows and act {act.shape[0]}; allowed: the same number of rows")


def _check_tweedie_dtype(sampling_variance: str, matmul_dtype: str) -> None:
    if sampling_variance == "tweedie" and matmul_dtype != "float32":
        raise ValueError(f"sampling_variance='tweedie' takes a finite difference of eps (step {TWEEDIE_STEP}), "
                         f"below the resolution of matmul_dtype={matmul_dtype!r}; allowed with it: 'float32'")


def _check_bool(name: str, value: object) -> None:
    if not isinstance(value, bool):
        raise ValueError(f"{name}={value!r}; allowed: True or False")


class DiffusionNet(nn.Module):
    """obs -> action in [-1, 1], a sample of a conditional diffusion model (registry: DIFFUSION/DiffusionNet).

    forward(obs): one reparameterised sample [B, act_dim]; sample(obs, n=..): n per state; loss(obs, act): the
    diffusion (behaviour-cloning) loss; act(obs): the no-grad acting path. There is no log-density.
    Observations are not checked for NaN here (a check per call is a device sync): a NaN observation gives a NaN
    action; TrainedPolicy refuses them, and the trainer's NaN guard stops a run that meets one.
    """

    role = "diffusion_policy"  # what algorithms check it against (common_parts.require_networks)

    has_log_prob = False  # algorithms: no log pi for this policy (entropy comes from the mixture estimator)

    def __init__(self, obs_dim: int, act_dim: int, hidden_sizes: Sequence[int] = (256, 256, 256),
                 hidden_activation: str = "mish", num_steps: int = 20, schedule: str = "vp", beta_min: float = 0.1,
                 beta_max: float = 10.0, time_dim: int = 16, time_hidden: int = 32, beta_start: float = 1e-4,
                 beta_end: float = 2e-2, cosine_s: float = 0.008, clip_gradient: str = "hard",
                 compile_chain: bool = False, matmul_dtype: str = "float32",
                 sampling_variance: str = "posterior") -> None:
        # Schedule options are named, not **kwargs: create_apprfunc hands every policy_* key to a **kwargs class.
        super().__init__()
        if clip_gradient not in CLIP_GRADIENTS:
            raise ValueError(f"clip_gradient={clip_gradient!r}; allowed: {', '.join(map(repr, CLIP_GRADIENTS))}")
        _check_bool("compile_chain", compile_chain)
        if sampling_variance == "tweedie" and act_dim != 1:
            raise ValueError(f"sampling_variance='tweedie' reads Var[x0 | x_t] off the slope of a scalar sample; "
                             f"act_dim={act_dim}: allowed for this policy: 'posterior', 'beta'")
        _check_tweedie_dtype(sampling_variance, matmul_dtype)
        self.obs_dim, self.act_dim, self.clip_gradient = obs_dim, act_dim, clip_gradient
        self.compile_chain = compile_chain
        self.schedule = DiffusionSchedule(num_steps, schedule, beta_min, beta_max, beta_start, beta_end, cosine_s,
                                          sampling_variance)
        self.eps_net = ConditionalEpsMLP(obs_dim, act_dim, hidden_sizes, hidden_activation, num_steps, time_dim,
                                         time_hidden, matmul_dtype)
        self.unused_args = unused_schedule_args(schedule)  # taken, but without effect here: see unread keys

    @property
    def num_steps(self) -> int:
        return self.schedule.num_steps

    def eps(self, obs: torch.Tensor, act_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """The noise prediction eps(s, a_t, t) for [B] (or 0-d) step indices t."""
        self.schedule._check_step(t)  # a negative index read a step from the end of the chain
        return self.eps_net(act_t, obs, t)

    def compiled_parts(self, rows: int) -> list[str]:
        """What a training batch of `rows` compiles on first use (the trainer says so before its progress bar):
        the stochastic chains, where compile_chain is on, rows reach COMPILE_MIN_ROWS and compiling works here."""
        on = self.compile_chain and rows >= COMPILE_MIN_ROWS and COMPILED_CHAIN.error is None
        return ["the diffusion chains"] if on else []

    def sample(self, obs: torch.Tensor, deterministic: bool = False, n: int = 1,
               generator: torch.Generator | None = None, noise: torch.Tensor | None = None) -> torch.Tensor:
        """Reparameterised actions: [B, act_dim] for n = 1, [B, n, act_dim] for n > 1 (the n samples of a state
        are folded into the batch, so the chain runs once at batch B*n).

        deterministic: no chain noise (see DiffusionSchedule.p_sample_loop): the same action for the same obs.
        noise: optional [T, B*n, act_dim] pre-drawn chain noise (row b*n + j is sample j of state b).
        An unbatched obs [obs_dim] gives [act_dim] (or [n, act_dim]), as a batch of one.
        """
        n = _check_num_samples(n)
        if isinstance(obs, torch.Tensor) and obs.dim() == 1:
            return self.sample(obs.unsqueeze(0), deterministic, n, generator, noise)[0]
        _check_rows("obs", obs, net=self)
        B = obs.shape[0]
        out = sample_chain(self.eps_net, self.schedule, obs, n, (B * n, self.act_dim), ACTION_BOX, deterministic,
                           generator, noise, self.clip_gradient, self.compile_chain)
        return out.view(B, n, self.act_dim) if n > 1 else out

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """One reparameterised action per state, [B, act_dim], in [-1, 1]."""
        return self.sample(obs)

    def loss(self, obs: torch.Tensor, act: torch.Tensor, generator: torch.Generator | None = None,
             reduction: str = "mean") -> torch.Tensor:
        """The diffusion loss L_simple of the actions `act` (in [-1, 1]) given obs: behaviour cloning.
        reduction "none": one loss per row [B] (for weighted fits)."""
        _check_pairs(obs, act, net=self)
        if obs.shape[0] == 0:
            raise ValueError("DiffusionNet.loss: an empty batch (0 rows); allowed: at least one row")
        return self.schedule.diffusion_loss(lambda a_t, t: self.eps_net(a_t, obs, t), act, generator, reduction)

    @torch.inference_mode()
    def act(self, obs: torch.Tensor, deterministic: bool = False,
            generator: torch.Generator | None = None) -> torch.Tensor:
        """Acting path, no autograd bookkeeping: obs [obs_dim] or [B, obs_dim] -> action [act_dim] or [B, act_dim].
        A NaN or inf in obs is an error naming its entries: the chain would turn it into NaN actions for a
        controller to apply (the training path, `sample`, leaves the check to the replay buffer's)."""
        single = isinstance(obs, torch.Tensor) and obs.dim() == 1
        if isinstance(obs, torch.Tensor) and obs.is_floating_point() and not bool(torch.isfinite(obs).all()):
            bad = (~torch.isfinite(obs)).nonzero()[:5].tolist()
            raise ValueError(f"obs entries {bad} are NaN or inf; allowed: finite observations")
        a = self.sample(obs.unsqueeze(0) if single else obs, deterministic=deterministic, generator=generator)
        return a.squeeze(0) if single else a


_MOVED_TO_VALUE_NET = ("DiffusionValueNet",)  # not its settings: a patch of them here would reach nothing


def __getattr__(name: str) -> object:
    """The diffusion value network's names, which moved to diffusion_value_net.py: a plugin's older import
    (`from gops_dsacd.apprfunc.diffusion_net import DiffusionValueNet`) still works, with a DeprecationWarning."""
    if name in _MOVED_TO_VALUE_NET:
        from gops_dsacd.apprfunc import diffusion_value_net

        warnings.warn(f"gops_dsacd.apprfunc.diffusion_net.{name} moved to gops_dsacd.apprfunc.diffusion_value_net",
                      DeprecationWarning, stacklevel=2)
        return getattr(diffusion_value_net, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
