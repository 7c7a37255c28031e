"""Diffusion math (utils/diffusion.py) and the diffusion policy (apprfunc/diffusion_net.py)."""
from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch
from torch.nn import functional as F

from gops_dsacd.apprfunc.diffusion_net import ConditionalEpsMLP, DiffusionNet, fast_mish
from gops_dsacd.apprfunc.diffusion_value_net import DiffusionValueNet
from gops_dsacd.create_pkg.create_apprfunc import create_apprfunc, get_apprfunc_dict, register
from gops_dsacd.utils.diffusion import (SCHEDULES, DiffusionSchedule, SinusoidalTimeEmbedding, TimeEmbedding,
                                        make_betas)

SMALL = dict(obs_dim=3, act_dim=2, hidden_sizes=(32, 32))


@pytest.mark.parametrize("T", [5, 20, 100])
def test_vp_schedule_matches_the_spec(T: int) -> None:
    s = DiffusionSchedule(T, "vp")
    assert s.alpha_bars[-1].item() == pytest.approx(math.exp(-0.1 - 0.5 * 9.9), rel=1e-4)
    assert s.alpha_bars[-1].item() == pytest.approx(0.0064, abs=1e-4)
    t = 3  # alpha_t of the spec for the paper's t = 3, our index 2
    assert s.alphas[t - 1].item() == pytest.approx(math.exp(-0.1 / T - 0.5 * 9.9 * (2 * t - 1) / T ** 2), rel=1e-6)


@pytest.mark.parametrize("schedule", SCHEDULES)
@pytest.mark.parametrize("T", [5, 20, 100])
def test_every_schedule_is_monotone_and_has_positive_posterior_variance(schedule: str, T: int) -> None:
    if schedule == "linear" and T == 5:  # 4 of its 5 betas capped at 0.999: built, with a warning that says so
        with pytest.warns(RuntimeWarning, match="'linear' at num_steps=5: 4 of 5 betas exceed 0.999"):
            s = DiffusionSchedule(T, schedule)
    else:
        with warnings.catch_warnings():
            warnings.simplefilter("error", RuntimeWarning)
            s = DiffusionSchedule(T, schedule)
    assert ((s.betas > 0) & (s.betas < 1)).all()
    assert (s.alpha_bars[1:] < s.alpha_bars[:-1]).all() and s.alpha_bars[-1] < 0.01
    assert s.posterior_variance[0] == 0 and (s.posterior_variance[1:] > 0).all()
    assert torch.isfinite(s.posterior_log_variance).all()
    assert torch.allclose(s.posterior_log_variance[1:].exp(), s.posterior_variance[1:], rtol=1e-5)
    assert not s.state_dict()  # derived buffers stay out of checkpoints


def test_unknown_schedule_names_the_allowed_ones() -> None:
    with pytest.raises(ValueError, match="cosine"):
        make_betas(10, "sigmoid")
    with pytest.raises(ValueError, match="outside"):
        make_betas(10, "vp", beta_min=0.0, beta_max=0.0)


def test_q_sample_and_predict_x0_are_inverse() -> None:
    g = torch.Generator().manual_seed(0)
    s = DiffusionSchedule(20)
    x0, noise = torch.rand(64, 3, generator=g) * 2 - 1, torch.randn(64, 3, generator=g)
    t = torch.randint(0, 20, (64,), generator=g)
    assert torch.allclose(s.predict_x0(s.q_sample(x0, t, noise), t, noise), x0, atol=1e-4)
    assert torch.allclose(s.q_sample(x0, 0, noise), s.sqrt_alpha_bars[0] * x0 + s.sqrt_one_minus_alpha_bars[0] * noise)
    # a negative step read the chain from its end (t = -1 was t = 19) without a word
    with pytest.raises(IndexError, match=r"diffusion step t=-1; allowed: 0 to 19"):
        s.q_sample(x0, -1, noise)
    with pytest.raises(IndexError, match=r"negative entries \(min -2\); allowed: 0 to 19"):
        s.predict_x0(x0, torch.full((64,), -2), noise)
    with pytest.raises(IndexError):
        s.posterior(x0, x0, 20)


def test_a_float64_schedule_holds_the_exact_values_and_float32_is_unchanged() -> None:
    """.double() widened the float32 buffers (2e-6 off the float64 values); float64 chains read them too."""
    from gops_dsacd.utils.diffusion import make_betas

    betas = make_betas(20)
    alpha_bars = torch.cumprod(1.0 - betas, 0)
    s32 = DiffusionSchedule(20)
    s64 = DiffusionSchedule(20).double()
    assert s64.sqrt_alpha_bars.dtype == torch.float64 and torch.equal(s64.sqrt_alpha_bars, alpha_bars.sqrt())
    assert not torch.equal(s32.sqrt_alpha_bars.double(), alpha_bars.sqrt())  # what .double() used to give
    cpu = torch.device("cpu")
    for s in (s32, s64):  # a float64 chain is exact whatever the module's own dtype
        assert torch.equal(torch.stack(s._loop_tensors(cpu, torch.float64)[0]), alpha_bars.rsqrt().flip(0))
    # float32 chains: the float32 values as before, also after a round trip through float64
    assert torch.equal(torch.stack(s32._loop_tensors(cpu, torch.float32)[0]), s32.sqrt_recip_alpha_bars.flip(0))
    back = DiffusionSchedule(20).double().float()
    assert torch.equal(back.sqrt_alpha_bars, s32.sqrt_alpha_bars)
    assert all(torch.equal(torch.stack(a), torch.stack(b)) for a, b in zip(back._loop_tensors(cpu, torch.float32)[:3],
                                                                       s32._loop_tensors(cpu, torch.float32)[:3]))


def test_posterior_is_the_gaussian_conditional() -> None:
    s, t = DiffusionSchedule(20), 7
    x0, x_t = torch.tensor([[0.3]]), torch.tensor([[-0.5]])
    ab_prev, a, b = s.alpha_bars[t - 1].double(), s.alphas[t].double(), s.betas[t].double()
    var = 1.0 / (1.0 / (1 - ab_prev) + a / b)  # prior N(sqrt(ab_prev) x0, 1 - ab_prev), x_t | x ~ N(sqrt(a) x, b)
    mean = var * (ab_prev.sqrt() * 0.3 / (1 - ab_prev) + a.sqrt() * -0.5 / b)
    m, v, log_v = s.posterior(x0, x_t, torch.tensor([t]))
    assert m.item() == pytest.approx(mean.item(), rel=1e-4) and v.item() == pytest.approx(var.item(), rel=1e-4)
    assert log_v.exp().item() == pytest.approx(var.item(), rel=1e-4)


def test_time_embedding_table_matches_per_step_calls() -> None:
    torch.manual_seed(0)  # its weights must not depend on which tests ran before (allclose's atol is 1e-8)
    emb = TimeEmbedding(20, 16)
    t = torch.tensor([0, 5, 19])
    assert emb(t).shape == (3, 16) and torch.allclose(emb.table()[t], emb(t))
    assert torch.allclose(SinusoidalTimeEmbedding(16)(t), emb.sinusoid[t])


def test_fast_mish_matches_pytorch_values_and_gradients() -> None:
    x = torch.randn(64, 256) * 5
    x[0, :7] = torch.tensor([-100.0, -30.0, -10.0, 0.0, 30.0, 60.0, 100.0])  # 60, 100: (1 + e^x)^2 overflows
    xa, xb = x.clone().requires_grad_(), x.clone().requires_grad_()
    ya, yb = F.mish(xa), fast_mish(xb)
    (ya * x).sum().backward()
    (yb * x).sum().backward()
    assert torch.allclose(ya, yb, atol=1e-5) and torch.allclose(xa.grad, xb.grad, atol=1e-4)
    with torch.no_grad():  # the path without autograd
        assert torch.allclose(fast_mish(x), F.mish(x), atol=1e-5)


def test_shapes_bounds_and_acting_path() -> None:
    torch.manual_seed(0)
    net = DiffusionNet(**SMALL, num_steps=5)
    obs = torch.randn(4, 3) * 10
    a = net(obs)
    assert a.shape == (4, 2) and a.abs().max() <= 1.0 and a.requires_grad
    many = net.sample(obs, n=7)
    assert many.shape == (4, 7, 2) and many.abs().max() <= 1.0 and not torch.equal(many[:, 0], many[:, 1])
    with pytest.raises(ValueError, match="expected"):
        net.sample(obs, noise=torch.zeros(5, 3, 2))
    one = net.act(obs[0])
    assert one.shape == (2,) and not one.requires_grad and one.abs().max() <= 1.0
    assert net.act(obs).shape == (4, 2) and DiffusionNet.has_log_prob is False


def test_factory_passes_the_policy_keys_and_drops_the_others() -> None:
    """What create_apprfunc does with a config: policy_num_steps etc. arrive, policy_learning_rate does not."""
    register("TEST_DIFFUSION", "DiffusionNet", "gops_dsacd.apprfunc.diffusion_net:DiffusionNet", overwrite=True)
    kw = dict(policy_func_type="TEST_DIFFUSION", policy_func_name="DiffusionNet", policy_hidden_sizes=[16, 16],
              policy_hidden_activation="mish", policy_num_steps=5, policy_schedule="cosine", policy_time_dim=8,
              policy_learning_rate=1e-4, policy_act_distribution="default", policy_output_activation="linear",
              obsv_dim=3, action_dim=2)
    net = create_apprfunc(**get_apprfunc_dict("policy", **kw))
    assert isinstance(net, DiffusionNet) and net.num_steps == 5 and net.schedule.schedule == "cosine"
    assert net.eps_net.time_dim == 8 and net(torch.zeros(2, 3)).shape == (2, 2)


@pytest.mark.parametrize("n", [1, 8])
def test_chain_form_equals_per_sample_form(n: int) -> None:
    torch.manual_seed(0)
    net = DiffusionNet(**SMALL, num_steps=5)
    obs, a_t = torch.randn(3, 3), torch.randn(3 * n, 2)
    eps_fn = net.eps_net.chain_eps_fn(obs, n=n)
    for t in range(5):
        ref = net.eps(obs.repeat_interleave(n, 0), a_t, torch.full((3 * n,), t))
        assert torch.allclose(eps_fn(a_t, torch.tensor(t)), ref, atol=1e-5)


@pytest.mark.parametrize("batch", [8, 64])
def test_gradients_reach_every_parameter_through_all_steps(batch: int) -> None:
    torch.manual_seed(0)
    net = DiffusionNet(**SMALL, num_steps=20)
    net.act(torch.randn(2, 3))  # acting first: the step tensors it caches must serve autograd as well
    noise = torch.randn(20, batch, 2, requires_grad=True)
    net.sample(torch.randn(batch, 3), noise=noise).sum().backward()
    for name, p in net.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name
    assert noise.grad[0].abs().sum() > 0  # x_T reaches the action through all 20 steps


def test_deterministic_mode_and_generator_are_repeatable() -> None:
    torch.manual_seed(0)
    net = DiffusionNet(**SMALL, num_steps=10)
    obs = torch.randn(5, 3)
    assert torch.equal(net.sample(obs, deterministic=True), net.sample(obs, deterministic=True))
    assert torch.equal(net.act(obs, deterministic=True), net.act(obs, deterministic=True))
    g1, g2 = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    assert torch.equal(net.act(obs, generator=g1), net.act(obs, generator=g2))
    assert not torch.equal(net.act(obs), net.act(obs))


def _mixture_eps_fn(s: DiffusionSchedule, mus: torch.Tensor, sd: float, weights: torch.Tensor | None = None):
    """The exact noise prediction for x0 ~ mixture of N(mu_k, sd^2) (equal weights unless given): -sqrt(1 - ab) *
    score."""
    log_w = 0.0 if weights is None else weights.log()

    def eps_fn(x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        ab = s.alpha_bars[t]
        m, v = ab.sqrt() * mus, ab * sd ** 2 + 1 - ab
        w = torch.softmax(log_w - (x - m) ** 2 / (2 * v), dim=-1)
        return -(1 - ab).sqrt() * (w * (m - x) / v).sum(-1, keepdim=True)
    return eps_fn


@pytest.mark.parametrize("schedule", SCHEDULES)
def test_samplers_with_the_exact_noise_prediction_recover_both_modes(schedule: str) -> None:
    """The chains themselves, without learning: 20 steps of either sampler reproduce the two modes."""
    s, g = DiffusionSchedule(20, schedule), torch.Generator().manual_seed(0)
    eps_fn = _mixture_eps_fn(s, torch.tensor([-0.6, 0.6]), 0.05)
    _assert_two_modes(s.p_sample_loop(eps_fn, (2000, 1), generator=g).squeeze(1), 0.0, -0.6, 0.6, 0.03)
    _assert_two_modes(s.ddim_sample_loop(eps_fn, (2000, 1), generator=g).squeeze(1), 0.0, -0.6, 0.6, 0.03)


def _train(loss_fn, params, steps: int = 700, lr: float = 2e-2, drop_at: int = 500) -> list[float]:
    """Adam, lr / 10 after `drop_at` steps. A small net at a high rate leaves the early plateau (the Gaussian fit of
    the two modes, loss about 0.25) within about 350 steps for seeds 0-7; the drop then sharpens the modes."""
    opt = torch.optim.Adam(params, lr=lr)
    sched = torch.optim.lr_scheduler.MultiStepLR(opt, [drop_at], 0.1)
    losses = []
    for _ in range(steps):
        loss = loss_fn()
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        losses.append(loss.item())
    return losses


def _assert_two_modes(x: torch.Tensor, split: float, lo: float, hi: float, tol: float) -> None:
    left = x < split
    assert 0.25 <= left.float().mean().item() <= 0.75
    assert abs(x[left].median().item() - lo) < tol and abs(x[~left].median().item() - hi) < tol
    # the medians of the two halves alone pass one wide mode too (a clipped N(0, 0.89^2) put 27 % in this valley):
    # the band between the modes must be nearly empty (measured 2.2 % to 4.2 % in these tests, 2026-12-24)
    valley = ((x - split).abs() < 0.25 * (hi - lo)).float().mean().item()
    assert valley < 0.10, valley


def _bimodal(n: int, g: torch.Generator) -> torch.Tensor:
    """n draws of 0.5 N(-1, 0.05^2 / 0.6^2) + 0.5 N(1, .): the unit-scale two-mode law both tests rescale."""
    return torch.where(torch.rand(n, generator=g) < 0.5, -1.0, 1.0) + torch.randn(n, generator=g) * 0.05 / 0.6


def test_policy_learns_a_bimodal_action_law() -> None:
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    net = DiffusionNet(obs_dim=1, act_dim=1, hidden_sizes=(32, 32, 32), num_steps=20)
    obs = torch.zeros(256, 1)  # a constant dummy state: the law of a is unconditional
    losses = _train(lambda: net.loss(obs, (0.6 * _bimodal(256, g)).unsqueeze(1), g), net.parameters())
    assert sum(losses[-50:]) / 50 < 0.6 * sum(losses[:10]) / 10
    a = net.act(torch.zeros(500, 1), generator=g).squeeze(1)
    assert a.abs().max() <= 1.0
    _assert_two_modes(a, 0.0, -0.6, 0.6, 0.1)


def test_value_stand_in_scalar_return_given_a_2d_condition() -> None:
    """z | c = 500 + 200 c_0 +- 80 (two modes), in return-like units: standardise, fit, sample with clip=None."""
    torch.manual_seed(1)
    g = torch.Generator().manual_seed(1)
    sched, net = DiffusionSchedule(20), ConditionalEpsMLP(cond_dim=2, x_dim=1, hidden_sizes=(32, 32, 32))

    def draw(n: int) -> tuple[torch.Tensor, torch.Tensor]:
        c = torch.rand(n, 2, generator=g) * 2 - 1
        return c, 500 + 200 * c[:, :1] + 80 * _bimodal(n, g).unsqueeze(1)

    c, z = draw(4096)
    mu, sd = z.mean(), z.std()  # the fixed standardisation a DVN would keep as running statistics

    def loss() -> torch.Tensor:
        cb, zb = draw(256)
        return sched.diffusion_loss(lambda x, t: net(x, cb, t), (zb - mu) / sd, g)

    losses = _train(loss, net.parameters())
    assert sum(losses[-50:]) / 50 < 0.6 * sum(losses[:10]) / 10
    with torch.no_grad():
        for c0 in (-0.5, 0.5):
            cond = torch.tensor([[c0, 0.0]]).expand(500, 2)
            x = sched.p_sample_loop(net.chain_eps_fn(cond), (500, 1), clip=None, generator=g)
            centre = 500 + 200 * c0
            _assert_two_modes(x.squeeze(1) * sd + mu, centre, centre - 80, centre + 80, 0.1 * sd.item())
            x = sched.ddim_sample_loop(net.chain_eps_fn(cond), (500, 1), generator=g)
            _assert_two_modes(x.squeeze(1) * sd + mu, centre, centre - 80, centre + 80, 0.1 * sd.item())


def test_inward_clip_gradient_passes_only_the_part_that_points_back_inside() -> None:
    from gops_dsacd.utils.diffusion import clamp_box

    x = torch.tensor([-1.5, -0.5, 0.5, 1.5, 1.5, -1.5], requires_grad=True)
    upstream = torch.tensor([1.0, 1.0, -1.0, -1.0, 1.0, -1.0])  # dL/d(clamped x)
    hard = torch.autograd.grad(clamp_box(x, -1.0, 1.0, "hard"), x, upstream)[0]
    inward = torch.autograd.grad(clamp_box(x, -1.0, 1.0, "inward"), x, upstream)[0]
    assert hard.tolist() == [0.0, 1.0, -1.0, 0.0, 0.0, 0.0]
    # x = 1.5 with dL/dx = +1: descent lowers x (inward), passed; with -1 it would push further out, blocked
    assert inward.tolist() == [0.0, 1.0, -1.0, 0.0, 1.0, -1.0]
    assert torch.equal(clamp_box(x, -1.0, 1.0, "inward"), x.clamp(-1, 1))
    with pytest.raises(ValueError, match="clip gradient 'soft'; allowed: 'hard', 'inward'"):
        clamp_box(x, -1.0, 1.0, "soft")


def test_policy_with_inward_clip_gets_gradient_when_every_sample_sits_at_the_bound() -> None:
    torch.manual_seed(0)
    nets = {g: DiffusionNet(**SMALL, num_steps=5, clip_gradient=g) for g in ("hard", "inward")}
    nets["inward"].load_state_dict(nets["hard"].state_dict())
    obs = torch.randn(64, 3)
    grads = {}
    for g, net in nets.items():
        with torch.no_grad():  # push every x0 prediction far above the box
            [m for m in net.eps_net.rest if isinstance(m, torch.nn.Linear)][-1].bias.fill_(-50.0)
        a = net.sample(obs, generator=torch.Generator().manual_seed(1))
        assert torch.all(a == 1.0)
        a.sum().backward()  # loss = sum(a): descent wants smaller actions, i.e. back inside
        grads[g] = sum(p.grad.abs().sum().item() for p in net.parameters() if p.grad is not None)
    assert grads["hard"] == 0.0 and grads["inward"] > 0.0
    with pytest.raises(ValueError, match="clip_gradient='x'"):
        DiffusionNet(**SMALL, clip_gradient="x")


def test_mish_formula_matches_pytorch_values_and_gradients_including_extremes() -> None:
    from gops_dsacd.apprfunc.diffusion_net import mish_formula
    x = torch.cat((torch.linspace(-60, 60, 2001), torch.tensor([-1e4, 1e4])), 0).requires_grad_()
    ref = x.detach().clone().requires_grad_()
    y, y_ref = mish_formula(x), F.mish(ref)
    assert torch.allclose(y, y_ref, atol=1e-5, rtol=1e-5)
    y.sum().backward()
    y_ref.sum().backward()
    assert torch.isfinite(x.grad).all() and torch.allclose(x.grad, ref.grad, atol=1e-5)


# compile_chain: tiny nets and T = 3 keep the compilations to seconds (a cold inductor cache costs ~30 s once)
COMPILE_SMALL = dict(obs_dim=3, act_dim=2, hidden_sizes=(16, 16), num_steps=3)


@pytest.mark.slow  # 55 s of compilation here; the bfloat16 and DVN-loss compile checks stay in the default suite
def test_compiled_chain_gives_the_eager_samples_and_gradients() -> None:
    """Same generator, same noise: the compiled chain reproduces the eager one (values and every parameter's
    gradient) for the policy, with and without autograd, and for the diffusion value network."""
    from gops_dsacd.apprfunc.diffusion_net import COMPILE_MIN_ROWS
    from gops_dsacd.apprfunc.diffusion_value_net import DiffusionValueNet
    torch.manual_seed(0)
    eager = DiffusionNet(**COMPILE_SMALL)
    compiled = DiffusionNet(**COMPILE_SMALL, compile_chain=True)
    compiled.load_state_dict(eager.state_dict())
    obs = torch.randn(COMPILE_MIN_ROWS + 6, 3)
    outs = []
    for net in (eager, compiled):
        a = net.sample(obs, generator=torch.Generator().manual_seed(1))
        (a * torch.linspace(-1, 1, 2)).sum().backward()
        outs.append((a.detach(), [p.grad.clone() for p in net.parameters()]))
    assert torch.allclose(outs[0][0], outs[1][0], atol=1e-5)
    for g_eager, g_compiled in zip(outs[0][1], outs[1][1]):
        assert torch.allclose(g_eager, g_compiled, atol=1e-5, rtol=1e-4)
    with torch.no_grad():  # a second batch size and no autograd: another graph, same law
        a_e = eager.sample(obs[:-3], n=2, generator=torch.Generator().manual_seed(2))
        a_c = compiled.sample(obs[:-3], n=2, generator=torch.Generator().manual_seed(2))
    assert torch.allclose(a_e, a_c, atol=1e-5)
    dvn_e = DiffusionValueNet(3, 2, hidden_sizes=(16, 16), num_steps=3)
    dvn_c = DiffusionValueNet(3, 2, hidden_sizes=(16, 16), num_steps=3, compile_chain=True)
    dvn_c.load_state_dict(dvn_e.state_dict())
    act = torch.rand(obs.shape[0], 2) * 2 - 1
    with torch.no_grad():
        z_e = dvn_e.sample(obs, act, generator=torch.Generator().manual_seed(3))
        z_c = dvn_c.sample(obs, act, generator=torch.Generator().manual_seed(3))
    assert torch.allclose(z_e, z_c, atol=1e-4)


def test_compiled_chain_falls_back_to_eager_with_a_warning_and_small_batches_stay_eager(monkeypatch) -> None:
    import gops_dsacd.apprfunc.diffusion_net as dn

    calls = []

    def broken(*args, **kwargs):
        calls.append(args[2].shape[0])
        raise RuntimeError("no C++ compiler here")

    monkeypatch.setattr(dn.COMPILED_CHAIN, "compiled", broken)
    monkeypatch.setattr(dn.COMPILED_CHAIN, "error", None)
    torch.manual_seed(0)
    net = DiffusionNet(**COMPILE_SMALL, compile_chain=True)
    ref = DiffusionNet(**COMPILE_SMALL)
    ref.load_state_dict(net.state_dict())
    small = torch.randn(dn.COMPILE_MIN_ROWS - 1, 3)
    net.sample(small)
    assert calls == []  # below COMPILE_MIN_ROWS: never compiled
    obs = torch.randn(dn.COMPILE_MIN_ROWS, 3)
    with pytest.warns(RuntimeWarning, match="no C\\+\\+ compiler here"):
        a = net.sample(obs, generator=torch.Generator().manual_seed(0))
    assert calls == [dn.COMPILE_MIN_ROWS]
    assert torch.allclose(a, ref.sample(obs, generator=torch.Generator().manual_seed(0)))
    net.sample(obs)  # eager from now on, no second attempt
    assert calls == [dn.COMPILE_MIN_ROWS]


def _dvn_loss_and_grads(net, generator_seed: int = 4):
    from gops_dsacd.apprfunc.diffusion_net import COMPILE_MIN_ROWS
    g = torch.Generator().manual_seed(0)
    B = COMPILE_MIN_ROWS + 5
    obs, act, z = torch.randn(B, 3, generator=g), torch.rand(B, 2, generator=g) * 2 - 1, 10 * torch.randn(B, generator=g)
    net.zero_grad(set_to_none=True)
    loss = net.loss(obs, act, z, generator=torch.Generator().manual_seed(generator_seed), mean_target=z + 1.0)
    loss.backward()
    return loss.detach(), [p.grad.clone() for p in net.parameters()]


@pytest.mark.parametrize("body", ["separate", "shared"])  # "separate" compiles more graphs: 7 to 26 s here
def test_compiled_dvn_loss_gives_the_eager_loss_and_gradients(body: str) -> None:
    from gops_dsacd.apprfunc.diffusion_value_net import DiffusionValueNet
    torch.manual_seed(0)
    kw = dict(hidden_sizes=(16, 16), num_steps=3, mean_head_body=body, norm_mode="fixed", norm_scale=10.0)
    eager = DiffusionValueNet(3, 2, **kw)
    compiled = DiffusionValueNet(3, 2, **kw, compile_loss=True)
    compiled.load_state_dict(eager.state_dict())
    (l_e, g_e), (l_c, g_c) = _dvn_loss_and_grads(eager), _dvn_loss_and_grads(compiled)
    from gops_dsacd.apprfunc.diffusion_value_net import COMPILED_DVN_LOSS
    assert COMPILED_DVN_LOSS.error is None and COMPILED_DVN_LOSS.compiled is not None  # it did run compiled
    assert torch.allclose(l_e, l_c, rtol=1e-5, atol=1e-6)
    for a, b in zip(g_e, g_c):
        assert torch.allclose(a, b, rtol=1e-4, atol=1e-6)
    assert not torch.equal(l_e, _dvn_loss_and_grads(eager, generator_seed=5)[0])  # the draws matter


def test_compiled_dvn_loss_falls_back_to_eager_with_a_warning(monkeypatch) -> None:
    import gops_dsacd.apprfunc.diffusion_value_net as dn

    def broken(*args, **kwargs):
        raise RuntimeError("no C++ compiler here")

    monkeypatch.setattr(dn.COMPILED_DVN_LOSS, "compiled", broken)
    monkeypatch.setattr(dn.COMPILED_DVN_LOSS, "error", None)
    torch.manual_seed(0)
    net = dn.DiffusionValueNet(3, 2, hidden_sizes=(16, 16), num_steps=3, compile_loss=True, norm_mode="fixed")
    ref = dn.DiffusionValueNet(3, 2, hidden_sizes=(16, 16), num_steps=3, norm_mode="fixed")
    ref.load_state_dict(net.state_dict())
    with pytest.warns(RuntimeWarning, match="compile_loss: torch.compile failed.*no C\\+\\+ compiler here"):
        loss = _dvn_loss_and_grads(net)[0]
    assert torch.equal(loss, _dvn_loss_and_grads(ref)[0])
    with pytest.raises(ValueError, match="compile_loss='yes'; allowed: True or False"):
        dn.DiffusionValueNet(3, 2, compile_loss="yes")


@pytest.mark.parametrize("bad", ["yes", 1, None])
def test_compile_chain_must_be_a_bool(bad) -> None:
    from gops_dsacd.apprfunc.diffusion_value_net import DiffusionValueNet
    with pytest.raises(ValueError, match="compile_chain"):
        DiffusionNet(**SMALL, compile_chain=bad)
    with pytest.raises(ValueError, match="compile_chain"):
        DiffusionValueNet(3, 2, compile_chain=bad)


def test_bfloat16_matmuls_give_float32_outputs_close_to_float32_and_gradients_everywhere() -> None:
    """matmul_dtype='bfloat16': the denoiser's hidden layers in bfloat16 (8 bits of mantissa), the chain in float32.
    Same weights, same noise: a 20-step chain's actions agree to bfloat16 precision, not bit for bit, and every
    float32 parameter still gets a gradient through the casts."""
    from gops_dsacd.apprfunc.diffusion_value_net import DiffusionValueNet
    torch.manual_seed(0)
    ref = DiffusionNet(**SMALL, num_steps=20)
    low = DiffusionNet(**SMALL, num_steps=20, matmul_dtype="bfloat16")
    low.load_state_dict(ref.state_dict())
    obs = torch.randn(64, 3)
    a_ref = ref.sample(obs, generator=torch.Generator().manual_seed(1))
    a_low = low.sample(obs, generator=torch.Generator().manual_seed(1))
    assert a_low.dtype == torch.float32 and all(p.dtype == torch.float32 for p in low.parameters())
    err = (a_low - a_ref).abs()
    assert 0 < err.max() < 0.1 and err.mean() < 0.02, (err.max(), err.mean())
    a_low.sum().backward()
    for name, p in low.named_parameters():
        assert p.grad is not None and p.grad.dtype == torch.float32 and p.grad.abs().sum() > 0, name
    eps_ref = ref.eps(obs, a_ref.detach(), torch.full((64,), 5))
    eps_low = low.eps(obs, a_ref.detach(), torch.full((64,), 5))  # the per-sample form (training loss) too
    assert eps_low.dtype == torch.float32 and 0 < (eps_low - eps_ref).abs().max() < 0.05
    dvn_ref = DiffusionValueNet(3, 2, hidden_sizes=(16, 16), num_steps=3)
    dvn_low = DiffusionValueNet(3, 2, hidden_sizes=(16, 16), num_steps=3, matmul_dtype="bfloat16")
    dvn_low.load_state_dict(dvn_ref.state_dict())
    act = torch.zeros(64, 2)
    z_ref = dvn_ref.sample(obs, act, generator=torch.Generator().manual_seed(2))
    z_low = dvn_low.sample(obs, act, generator=torch.Generator().manual_seed(2))
    assert z_low.dtype == torch.float32 and 0 < (z_low - z_ref).abs().max() < 0.1
    with pytest.raises(ValueError, match="matmul_dtype='float16'; allowed: 'float32', 'bfloat16'"):
        DiffusionNet(**SMALL, matmul_dtype="float16")


def test_default_matmul_dtype_keeps_the_parameters_dtype() -> None:
    """'float32' means no casts: a float64 network samples in float64."""
    torch.manual_seed(0)
    net = DiffusionNet(**SMALL, num_steps=5).double()
    obs = torch.randn(8, 3, dtype=torch.float64)
    assert net.sample(obs).dtype == torch.float64
    assert net.eps(obs, torch.zeros(8, 2, dtype=torch.float64), torch.full((8,), 2)).dtype == torch.float64


def test_fast_mish_in_bfloat16_is_computed_in_float32() -> None:
    x = torch.linspace(-12, 12, 20001)
    for grad in (False, True):
        xb = x.to(torch.bfloat16).requires_grad_(grad)
        y = fast_mish(xb)
        assert y.dtype == torch.bfloat16
        # bfloat16 rounding of input and output only (the float32-in-bfloat16 formula was off by up to 0.025)
        assert (y.double() - F.mish(xb.detach().double())).abs().max() < 0.01
    assert float(fast_mish(torch.tensor([-8.0], dtype=torch.bfloat16))) < 0  # mish(-8) = -0.0027, not 0


def test_compiled_bfloat16_chain_gives_the_eager_bfloat16_samples() -> None:  # 4 to 10 s: bfloat16 emulated here
    from gops_dsacd.apprfunc.diffusion_net import COMPILE_MIN_ROWS
    torch.manual_seed(0)
    eager = DiffusionNet(**COMPILE_SMALL, matmul_dtype="bfloat16")
    compiled = DiffusionNet(**COMPILE_SMALL, matmul_dtype="bfloat16", compile_chain=True)
    compiled.load_state_dict(eager.state_dict())
    obs = torch.randn(COMPILE_MIN_ROWS, 3)
    with torch.no_grad():
        a_e = eager.sample(obs, generator=torch.Generator().manual_seed(1))
        a_c = compiled.sample(obs, generator=torch.Generator().manual_seed(1))
    assert a_c.dtype == torch.float32 and (a_e - a_c).abs().max() < 0.05


def test_matmul_dtype_key_reaches_both_networks_and_bad_values_are_refused() -> None:
    from gops_dsacd.create_pkg.create_alg import create_alg
    from gops_dsacd.utils.config import ConfigError, validate_config
    from tests.test_algorithms import make_kwargs

    alg = create_alg(**make_kwargs("DSACD", policy_func_type="DIFFUSION", policy_func_name="DiffusionNet",
                                   value_func_type="DIFFUSION", value_func_name="DiffusionValueNet",
                                   policy_num_steps=3, value_num_steps=3, policy_matmul_dtype="bfloat16",
                                   value_matmul_dtype="bfloat16"))
    n = alg.networks
    assert {n.policy.eps_net.low_dtype, n.q1.eps_net.low_dtype, n.q2_target.eps_net.low_dtype} == {torch.bfloat16}
    with pytest.raises(ConfigError, match="policy_matmul_dtype"):
        validate_config({"algorithm": "DACER", "env_id": "gym_pendulum", "policy_matmul_dtype": "half"})


@pytest.mark.parametrize("gradient", ["hard", "inward"])
def test_inward_gradient_applies_to_the_action_clip_only(gradient, monkeypatch) -> None:
    """The intermediate x0 predictions keep the hard clip: their inward gradient was noise (docs/results.md)."""
    import gops_dsacd.utils.diffusion as diffusion_mod

    modes = []
    real = diffusion_mod.clamp_box
    monkeypatch.setattr(diffusion_mod, "clamp_box", lambda x, lo, hi, gradient="hard":
                        modes.append(gradient) or real(x, lo, hi, gradient))
    net = DiffusionNet(**SMALL, num_steps=5, clip_gradient=gradient)
    net.sample(torch.randn(4, 3)).sum().backward()
    assert modes == ["hard"] * 4 + [gradient]


def test_bfloat16_warns_on_a_cpu_without_bfloat16_products(monkeypatch) -> None:
    """An AVX2-only CPU ran a bfloat16 product 390 times slower than float32: say so when the net is built there,
    and stay silent for float32 or where torch reports AVX-512."""
    import warnings as warnings_module

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    monkeypatch.setattr(torch.backends.cpu, "get_cpu_capability", lambda: "AVX2")
    with pytest.warns(RuntimeWarning, match="capability is 'AVX2'.*use 'float32'"):
        DiffusionNet(**SMALL, matmul_dtype="bfloat16")
    with warnings_module.catch_warnings():
        warnings_module.simplefilter("error")
        DiffusionNet(**SMALL)  # float32: nothing to say
        monkeypatch.setattr(torch.backends.cpu, "get_cpu_capability", lambda: "AVX512")
        DiffusionNet(**SMALL, matmul_dtype="bfloat16")


def _gaussian_eps_fn(s: DiffusionSchedule, data_std: float):
    """The exact noise prediction of N(0, data_std^2) data at every step."""
    def eps_fn(x: torch.Tensor, t: int | torch.Tensor) -> torch.Tensor:
        ab = s.alpha_bars[t]
        return (1.0 - ab).sqrt() * x / (ab * data_std ** 2 + 1.0 - ab)
    return eps_fn


@pytest.mark.parametrize("variance, expected", [("posterior", 0.231), ("beta", 0.315), ("tweedie", 0.300)])
def test_sampling_variance_sets_the_chain_noise_and_its_spread(variance: str, expected: float) -> None:
    """With the exact predictor of N(0, 0.3^2) data the 20-step VP chain's output std has a closed form
    (benchmarks/dvn_sampling_variance.py): 0.231 with the posterior variance, 0.315 with beta_t, and the data's own
    0.300 with "tweedie" (its reverse step is then exact). Sampled: within 2 %."""
    import benchmarks.dvn_sampling_variance as bench

    s = DiffusionSchedule(20, sampling_variance=variance)
    if variance != "tweedie":  # tweedie's noise scale depends on the sample (the predictor's slope)
        std = s._loop_std.flip(0)[1:]  # the noise scale of the steps that add noise (t = 1 .. T-1)
        ref = s.betas[1:].sqrt() if variance == "beta" else s.posterior_variance[1:].sqrt()
        assert torch.allclose(std, ref, rtol=1e-5)
    assert bench.exact_chain_std(s, 0.3) == pytest.approx(expected, abs=5e-4)
    x = s.p_sample_loop(_gaussian_eps_fn(s, 0.3), (200_000, 1), clip=None, generator=torch.Generator().manual_seed(0))
    assert x.std().item() == pytest.approx(bench.exact_chain_std(s, 0.3), rel=0.02)
    assert abs(x.mean().item()) < 0.005


def test_tweedie_variance_recovers_a_bimodal_law_with_the_exact_predictor() -> None:
    """A 20-step chain with the exact predictor of 0.7 N(-0.5, 0.15^2) + 0.3 N(1, 0.15^2): "tweedie" lands within a
    W1 of 0.015 of the law (measured 0.009; the posterior variance 0.059, narrowing each mode), and keeps the mass of
    the low mode within 1.5 points. 40 000 samples each, seeded; the sampling error of W1 is ~0.005."""
    from gops_dsacd.utils.return_distribution import wasserstein1

    gen = torch.Generator().manual_seed(0)
    comp = torch.multinomial(torch.tensor([0.7, 0.3]), 40_000, replacement=True, generator=gen)
    truth = (torch.tensor([-0.5, 1.0])[comp] + 0.15 * torch.randn(40_000, generator=gen)).numpy()
    w1 = {}
    for variance in ("posterior", "tweedie"):
        s = DiffusionSchedule(20, sampling_variance=variance)
        eps_fn = _mixture_eps_fn(s, torch.tensor([-0.5, 1.0]), 0.15, torch.tensor([0.7, 0.3]))
        x = s.p_sample_loop(eps_fn, (40_000, 1), clip=None,
                            generator=torch.Generator().manual_seed(1))[:, 0].numpy()
        w1[variance] = wasserstein1(x, truth)
        if variance == "tweedie":
            assert abs((x < 0.25).mean() - 0.7) < 0.015
    assert w1["tweedie"] < 0.015 and w1["tweedie"] < w1["posterior"] / 3, w1


def test_tweedie_variance_needs_a_scalar_float32_sample_and_keeps_gradients_finite() -> None:
    from gops_dsacd.apprfunc.diffusion_value_net import DiffusionValueNet

    with pytest.raises(ValueError, match=r"act_dim=2: allowed for this policy: 'posterior', 'beta'"):
        DiffusionNet(obs_dim=3, act_dim=2, hidden_sizes=[16], num_steps=5, sampling_variance="tweedie")
    with pytest.raises(ValueError, match=r"matmul_dtype='bfloat16'; allowed with it: 'float32'"):
        DiffusionValueNet(3, 1, (16,), sampling_variance="tweedie", matmul_dtype="bfloat16")
    s = DiffusionSchedule(5, sampling_variance="tweedie")
    with pytest.raises(ValueError, match=r"needs scalar samples"):
        s.p_sample_loop(lambda x, t: x, (4, 2), clip=None)
    with pytest.raises(ValueError, match=r"expected \(noise_steps, \*shape\) = \(6, 4, 1\)"):
        s.p_sample_loop(lambda x, t: x, (4, 1), clip=None, noise=torch.randn(5, 4, 1))
    assert s.draw_noise((4, 1)).shape == (6, 4, 1)  # x_T, T - 1 steps, and the last step's draw
    policy = DiffusionNet(obs_dim=3, act_dim=1, hidden_sizes=[16], num_steps=5, sampling_variance="tweedie")
    assert policy.sample(torch.randn(8, 3)).abs().max() <= 1.0
    torch.manual_seed(0)
    net = DiffusionValueNet(3, 1, (16, 16), num_steps=5, sampling_variance="tweedie")
    obs, act = torch.randn(64, 3), torch.randn(64, 1, requires_grad=True)
    z = net.sample(obs, act, n=4)
    z.sum().backward()
    grads = [p.grad for p in net.eps_net.parameters()] + [act.grad]
    assert all(g is not None and bool(torch.isfinite(g).all()) for g in grads)
    # deterministic chains draw nothing and ignore the slope: the same output for the same input
    assert torch.equal(net.sample(obs, act, deterministic=True), net.sample(obs, act, deterministic=True))


def test_sampling_variance_reaches_both_networks_and_bad_values_are_refused() -> None:
    from gops_dsacd.apprfunc.diffusion_value_net import DiffusionValueNet
    from gops_dsacd.utils.config import ConfigError, validate_config

    assert DiffusionValueNet(3, 1, (16,), sampling_variance="beta").schedule.sampling_variance == "beta"
    assert DiffusionNet(**SMALL).schedule.sampling_variance == "posterior"
    with pytest.raises(ValueError, match=r"sampling_variance='sqrt'; allowed: 'posterior', 'beta'"):
        DiffusionSchedule(20, sampling_variance="sqrt")
    with pytest.raises(ConfigError, match="value_sampling_variance"):
        validate_config({"algorithm": "DSACD", "env_id": "gym_pendulum", "value_sampling_variance": "sqrt"})


@pytest.mark.parametrize("matmul_dtype", ["float32", "bfloat16"])
def test_chain_without_precomputed_bases_gives_the_same_samples_and_gradients(monkeypatch, matmul_dtype):
    """Past BASES_MAX_BYTES (the entropy estimate's 200 samples of 256 states: about 1 GiB of per-step bases) each
    step adds its time part itself; the values and gradients must be those of the precomputed path (in bfloat16
    too: both sum in float32 and cast once)."""
    import gops_dsacd.apprfunc.diffusion_net as dn
    torch.manual_seed(0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # bfloat16 on a CPU without AVX-512 warns that it is slow
        net = DiffusionNet(obs_dim=3, act_dim=2, hidden_sizes=[16, 16], num_steps=5, matmul_dtype=matmul_dtype)
    obs = torch.randn(4, 3)
    noise = torch.randn(5, 4 * 3, 2)
    results = []
    for limit in (dn.BASES_MAX_BYTES, 0):
        monkeypatch.setattr(dn, "BASES_MAX_BYTES", limit)
        net.zero_grad()
        out = net.sample(obs, n=3, noise=noise)
        out.square().sum().backward()
        results.append((out.detach(), [p.grad.clone() for p in net.parameters()]))
    (a, ga), (b, gb) = results
    assert torch.allclose(a, b, atol=1e-6)
    assert all(torch.allclose(x, y, atol=1e-5) for x, y in zip(ga, gb))


def test_sinusoidal_embedding_stays_on_the_device_of_its_steps():
    from gops_dsacd.utils.diffusion import SinusoidalTimeEmbedding
    assert SinusoidalTimeEmbedding(16)(torch.arange(3, device="meta")).device.type == "meta"


def test_the_loss_and_ddim_refuse_mismatched_shapes_and_an_unknown_reduction() -> None:
    """A [B, 1] prediction against [B] data broadcast into a [B, B] error; reduction="sum" returned the per-sample
    vector; x_T alone passed as DDIM's noise used its first row only."""
    s = DiffusionSchedule(5)
    x0 = torch.randn(8)
    with pytest.raises(ValueError, match=r"eps_fn returned shape \(8, 1\) for data of shape \(8,\)"):
        s.diffusion_loss(lambda x, t: x.unsqueeze(1), x0)
    with pytest.raises(ValueError, match="reduction='sum'; allowed: 'mean', 'none'"):
        s.diffusion_loss(lambda x, t: x, x0, reduction="sum")
    assert s.diffusion_loss(lambda x, t: x, x0, reduction="none").shape == (8,)
    with pytest.raises(ValueError, match=r"noise of shape \(8, 2\); allowed: \[k, \*\(8, 2\)\]"):
        s.ddim_sample_loop(lambda x, t: torch.zeros_like(x), (8, 2), noise=torch.randn(8, 2))
    assert s.ddim_sample_loop(lambda x, t: torch.zeros_like(x), (8, 2), noise=torch.randn(1, 8, 2)).shape == (8, 2)


def test_a_bad_input_to_a_compiled_chain_raises_its_own_error_and_leaves_compilation_on(monkeypatch) -> None:
    """A wrong noise shape is refused before any compiled call; an input that fails eagerly too (an obs with a feature
    too many) raises the eager error, with no 'torch.compile failed' warning and compilation still on for the
    process's other networks. Only a failure that eager code does not share turns compilation off."""
    import gops_dsacd.apprfunc.diffusion_net as dn

    calls = []

    def traced(*args, **kwargs):  # stands in for dynamo tracing an input that cannot run
        calls.append(args[2].shape[0])
        raise RuntimeError("traced failure")

    monkeypatch.setattr(dn.COMPILED_CHAIN, "compiled", traced)
    monkeypatch.setattr(dn.COMPILED_CHAIN, "error", None)
    net = DiffusionNet(**COMPILE_SMALL, compile_chain=True)
    obs = torch.randn(dn.COMPILE_MIN_ROWS, 3)
    with pytest.raises(ValueError, match=r"noise has shape \(3, 64, 5\); expected"):
        net.sample(obs, noise=torch.randn(3, dn.COMPILE_MIN_ROWS, 5))
    assert calls == []
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        with pytest.raises(RuntimeError, match="shapes cannot be multiplied") as err:
            net.sample(torch.randn(dn.COMPILE_MIN_ROWS, 4))  # one feature too many
    assert err.value.__context__ is None  # the eager error alone, not chained under the traced one
    assert calls == [dn.COMPILE_MIN_ROWS] and dn.COMPILED_CHAIN.error is None


def test_unbatched_obs_give_one_action_and_bad_shapes_or_counts_are_refused() -> None:
    torch.manual_seed(0)
    net = DiffusionNet(**SMALL, num_steps=4)
    obs = torch.randn(3)
    one = net.sample(obs, generator=torch.Generator().manual_seed(1))
    batch = net.sample(obs.unsqueeze(0), generator=torch.Generator().manual_seed(1))
    assert one.shape == (2,) and torch.equal(one, batch[0]) and net(obs).shape == (2,)
    assert net.sample(obs, n=5).shape == (5, 2)
    with pytest.raises(ValueError, match=r"obs has shape \(2, 4, 3\); allowed: \[batch, obs_dim\]"):
        net.sample(torch.randn(2, 4, 3))
    for n in (0, 2.5, True):
        with pytest.raises(ValueError, match=f"n={n!r}; allowed: an integer >= 1"):
            net.sample(obs.unsqueeze(0), n=n)
    with pytest.raises(ValueError, match="an empty batch"):
        net.loss(torch.zeros(0, 3), torch.zeros(0, 2))
    assert net.sample(obs.unsqueeze(0), n=np.int64(3)).shape == (1, 3, 2)  # a numpy integer count is an integer


def test_inputs_torch_would_fail_on_deep_inside_are_refused_by_name() -> None:
    """Found by an API review: numpy observations ('no attribute dim'), float64 into float32 ('mat1 and mat2 must
    have the same dtype'), an unbatched pair to loss (its message offered unbatched input), num_steps 2.5 (inside
    randn) or True (T = 1, silently), and a negative step to eps (read from the end of the chain)."""
    net = DiffusionNet(**SMALL, num_steps=4)
    value = DiffusionValueNet(3, 2, [8], num_steps=4)
    obs, act = torch.zeros(2, 3), torch.zeros(2, 2)
    for call in (lambda: net.sample(np.zeros((2, 3), np.float32)), lambda: net.act(np.zeros(3))):
        with pytest.raises(TypeError, match=r"obs is a ndarray; allowed: a torch.Tensor \(utils.controller"):
            call()
    for call in (lambda: net.sample(obs.double()), lambda: net.loss(obs.double(), act.double()),
                 lambda: value.sample(obs.double(), act.double()), lambda: value.loss(obs.double(), act.double(),
                                                                                      torch.zeros(2))):
        with pytest.raises(TypeError, match=r"obs is float64, the network's parameters float32; allowed: "
                                            r"obs.to\(torch.float32\)"):
            call()
    assert net.double().sample(obs.double()).dtype == torch.float64  # the network converted: accepted
    with pytest.raises(ValueError, match=r"obs has shape \(3,\); allowed: \[batch, obs_dim\]$"):
        DiffusionNet(**SMALL, num_steps=4).loss(obs[0], act[0])
    for steps in (2.5, True, 0):
        with pytest.raises(ValueError, match=rf"num_steps={steps!r}; allowed: an integer >= 1"):
            DiffusionNet(**SMALL, num_steps=steps)
    assert DiffusionNet(**SMALL, num_steps=np.int64(3)).num_steps == 3
    with pytest.raises(IndexError, match=r"diffusion step t has negative entries \(min -1\); allowed: 0 to 3"):
        DiffusionNet(**SMALL, num_steps=4).eps(obs, act, torch.tensor([-1, 0]))


def test_act_refuses_nan_or_inf_observations_naming_the_entries() -> None:
    """act, the direct acting API, gave NaN actions for a NaN observation (found in a review; TrainedPolicy
    checked, the network did not); finite observations still act."""
    net = DiffusionNet(**SMALL, num_steps=4)
    obs = torch.zeros(3, 3)
    obs[1, 2] = float("nan")
    with pytest.raises(ValueError, match=r"obs entries \[\[1, 2\]\] are NaN or inf; allowed: finite observations"):
        net.act(obs)
    with pytest.raises(ValueError, match=r"obs entries \[\[0\]\] are NaN or inf"):
        net.act(torch.tensor([float("inf"), 0.0, 0.0]))
    assert torch.isfinite(net.act(torch.zeros(3, 3))).all()


def test_time_dim_below_two_and_misspelt_names_are_refused_naming_the_key() -> None:
    from gops_dsacd.create_pkg.create_apprfunc import create_network
    from gops_dsacd.utils.config import ConfigError, validate_config

    base = dict(policy_func_type="DIFFUSION", policy_func_name="DiffusionNet", policy_hidden_sizes=[8],
                policy_num_steps=3, obsv_dim=3, action_dim=2)
    with pytest.raises(ValueError, match="policy_time_dim=1; allowed: an integer >= 2"):
        create_network("policy", {**base, "policy_time_dim": 1})
    with pytest.raises(ConfigError, match="policy_time_dim"):
        validate_config({"policy_time_dim": 1})
    with pytest.raises(ValueError, match="policy_schedule='VP'; allowed: 'vp'"):
        create_network("policy", {**base, "policy_schedule": "VP"})
    with pytest.raises(ValueError, match="policy_hidden_activation='Mish'; allowed: 'relu'"):
        create_network("policy", {**base, "policy_hidden_activation": "Mish"})


def test_a_one_step_linear_schedule_ends_near_noise():
    """linspace(start, end, 1) is its start: the one beta was 0.1 (alpha_bar_T 0.9), so a chain started at N(0, I)
    sampled data the network was trained to see only slightly noised."""
    assert DiffusionSchedule(1, "linear").alpha_bars[-1].item() < 0.01
    assert torch.allclose(DiffusionSchedule(2, "linear").betas, torch.tensor([0.05, 0.999]))
