"""The diffusion value network (apprfunc/diffusion_value_net.py: DiffusionValueNet), algorithm_spec.md section 4."""
from __future__ import annotations

import copy
import math

import pytest
import torch
from torch import nn

from gops_dsacd.apprfunc.diffusion_value_net import DiffusionValueNet
from gops_dsacd.create_pkg.create_apprfunc import APPRFUNC_REGISTRY, create_apprfunc, get_apprfunc_dict, register
from gops_dsacd.utils.common import polyak_update

SMALL = dict(obs_dim=3, act_dim=2, hidden_sizes=(16, 16, 16), num_steps=5)
PLAIN = dict(SMALL, mean_estimator="sample_mean")  # no mean head
ESTIMATORS = DiffusionValueNet.MEAN_ESTIMATORS


def _pairs(B: int = 4, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(B, 3, generator=g), torch.rand(B, 2, generator=g) * 2 - 1


# ------------------------------------------------------------------------------------------------ API and shapes
def test_shapes_and_api() -> None:
    torch.manual_seed(0)
    assert DiffusionValueNet(**SMALL).mean_head is not None  # the default estimator is the mean head
    net = DiffusionValueNet(**PLAIN)
    obs, act = _pairs()
    z = net.sample(obs, act)
    assert z.shape == (4,) and z.requires_grad
    many = net.sample(obs, act, n=6)
    assert many.shape == (4, 6) and not torch.equal(many[:, 0], many[:, 1])
    g1, g2 = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    assert torch.equal(net.sample(obs, act, n=2, generator=g1), net.sample(obs, act, n=2, generator=g2))
    assert torch.equal(net.sample(obs, act, deterministic=True), net.sample(obs, act, deterministic=True))
    noise = torch.randn(5, 4 * 3, 1)
    assert torch.equal(net.sample(obs, act, n=3, noise=noise), net.sample(obs, act, n=3, noise=noise))
    with pytest.raises(ValueError, match="expected"):
        net.sample(obs, act, noise=torch.zeros(5, 3, 1))
    for est in ("sample_mean", "x0_one_step", "ddim_few_step"):
        assert net.mean_q(obs, act, estimator=est).shape == (4,)
        assert net.mean_q(obs, act, estimator=est, n=3).shape == (4,)
    assert net.mean_q(obs, act, estimator="ddim_few_step", ddim_steps=5).shape == (4,)
    # one DDIM step is the one-step x0 prediction; ddim_few_step's default is mean_samples quantile starts
    assert torch.allclose(net.mean_q(obs, act, "ddim_few_step", 1, ddim_steps=1), net.mean_q(obs, act, "x0_one_step"))
    assert torch.equal(net.mean_q(obs, act, "ddim_few_step"), net.mean_q(obs, act, "ddim_few_step", n=8))
    assert not torch.equal(net.mean_q(obs, act, "ddim_few_step"), net.mean_q(obs, act, "ddim_few_step", n=1))
    g1, g2 = torch.Generator().manual_seed(4), torch.Generator().manual_seed(4)
    det = DiffusionValueNet(**SMALL, mean_estimator="x0_one_step")
    assert torch.equal(det(obs, act), det.mean_q(obs, act, "x0_one_step"))  # forward = the default estimator
    assert torch.allclose(net.mean_q(obs, act, generator=g1), net.mean_q(obs, act, "sample_mean", 8, generator=g2))
    stats = net.statistics()
    assert {"z_mean", "z_std", "z_count", "sample_mean", "sample_std", "sample_std_within"} <= set(stats)
    assert stats["z_count"] == 0 and stats["z_std"] == 1.0
    assert net.loss(obs, act, torch.full((4, 1), 1000.0)).dim() == 0
    with pytest.raises(ValueError, match="mean_head"):
        net.mean_q(obs, act, "mean_head")
    with pytest.raises(ValueError, match="estimator='median'; allowed: 'sample_mean'"):
        net.mean_q(obs, act, "median")
    with pytest.raises(ValueError, match="expected"):
        net.loss(obs, act, torch.zeros(5))
    for bad in (dict(norm_mode="popart"), dict(norm_rate=0.0), dict(norm_scale=0.0), dict(mean_estimator="max"),
                dict(ddim_steps=6), dict(mean_samples=0), dict(norm_min_std=0.0)):
        key, value = next(iter(bad.items()))  # the message names the argument and its value, then what is allowed
        with pytest.raises(ValueError, match=rf"{key}={value!r}.*; allowed: "):
            DiffusionValueNet(**SMALL, **bad)


def test_factory_builds_it_from_value_keys() -> None:
    """What create_apprfunc does with a config: value_* keys arrive without the prefix, the others are dropped."""
    name = "DIFFUSION/DiffusionValueNet"
    func_type = "DIFFUSION"
    if name not in APPRFUNC_REGISTRY:  # until the lead registers it: a test-only name
        func_type = "TEST_DIFFUSION"
        register(func_type, "DiffusionValueNet", "gops_dsacd.apprfunc.diffusion_value_net:DiffusionValueNet",
                 overwrite=True)
    kw = dict(value_func_type=func_type, value_func_name="DiffusionValueNet", value_hidden_sizes=[16, 16],
              value_hidden_activation="mish", value_num_steps=6, value_schedule="cosine", value_norm_mode="fixed",
              value_norm_scale=100.0, value_norm_shift=-50.0, value_mean_estimator="ddim_few_step",
              value_ddim_steps=3, value_mean_samples=4, value_learning_rate=1e-4, value_output_activation="linear",
              value_min_log_std=-5.0, obsv_dim=3, action_dim=2)
    net = create_apprfunc(**get_apprfunc_dict("value", **kw))
    assert isinstance(net, DiffusionValueNet) and net.num_steps == 6 and net.schedule.schedule == "cosine"
    assert net.mean_estimator == "ddim_few_step" and net.ddim_steps == 3 and net.mean_samples == 4
    assert net.z_mean.item() == -50.0 and net.z_std.item() == 100.0
    assert net(*_pairs(2)).shape == (2,)


# ------------------------------------------------------------------------------------------------ gradients
@pytest.mark.parametrize("body", ["separate", "shared"])
@pytest.mark.parametrize("estimator", ESTIMATORS)
def test_every_estimator_is_differentiable_wrt_the_action_and_the_parameters(estimator: str, body: str) -> None:
    torch.manual_seed(0)
    # the head exists; unused by the other estimators
    net = DiffusionValueNet(**SMALL, mean_estimator="mean_head", mean_head_body=body)
    net.update_statistics(torch.tensor([900.0, 1100.0]))
    obs, act = _pairs()
    act.requires_grad_(True)
    q = net.mean_q(obs, act, estimator=estimator, n=None if estimator == "mean_head" else 3)
    q.sum().backward()
    assert act.grad is not None and act.grad.abs().sum() > 0 and torch.isfinite(act.grad).all()
    head = {name for name, _ in net.named_parameters() if name.startswith("mean_head.")}
    if estimator != "mean_head":
        unused = head
    elif body == "shared":  # the head reads the last hidden layer: the eps output layer is not on its path
        unused = {f"eps_net.rest.{len(net.eps_net.rest) - 2}.weight", f"eps_net.rest.{len(net.eps_net.rest) - 2}.bias"}
    else:  # its own MLP: nothing of the denoiser is on its path
        unused = {name for name, _ in net.named_parameters() if not name.startswith("mean_head.")}
    for name, p in net.named_parameters():
        if name in unused:
            assert p.grad is None, name
        else:
            assert p.grad is not None and p.grad.abs().sum() > 0, f"{estimator}: no gradient reaches {name}"


def test_chain_target_is_validated() -> None:
    with pytest.raises(ValueError, match="chain_target='head'; allowed: 'return', 'residual'"):
        DiffusionValueNet(**SMALL, chain_target="head")
    with pytest.raises(ValueError, match="chain_target='residual'.*needs mean_estimator='mean_head'"):
        DiffusionValueNet(**PLAIN, chain_target="residual")


def test_residual_chain_is_centred_on_the_head() -> None:
    # the chain's data space is (z - head) / z_std, the head a constant there; samples and the DDIM estimators add
    # the head back in reward units
    torch.manual_seed(0)
    net = DiffusionValueNet(**SMALL, norm_mode="fixed", norm_shift=-50.0, norm_scale=20.0, chain_target="residual")
    obs, act = _pairs(6)
    cond = torch.cat((obs, act), -1)
    head = net.mean_q(obs, act)
    z = head + torch.linspace(-30, 30, 6)
    assert torch.allclose(net.chain_space(z, cond), torch.linspace(-30, 30, 6) / 20.0, atol=1e-5)
    assert torch.allclose(net.chain_to_reward(net.chain_space(z, cond), cond), z, atol=1e-4)
    noise = net.schedule.draw_noise((6, 1))
    x = net.sample(obs, act, noise=noise, deterministic=False)
    plain = copy.deepcopy(net)
    plain.chain_target = "return"
    assert torch.allclose(x - head, plain.sample(obs, act, noise=noise) - plain.denormalise(torch.zeros(())),
                          atol=1e-4)
    z = z.detach().requires_grad_(True)
    net.loss(obs, act, z).backward()
    assert z.grad is None and all(p.grad is not None for p in net.mean_head.parameters())


def test_mean_head_options_are_validated() -> None:
    with pytest.raises(ValueError, match="mean_head_body='both'; allowed: 'shared', 'separate'"):
        DiffusionValueNet(**SMALL, mean_head_body="both")
    with pytest.raises(ValueError, match="mean_head_weight=0"):
        DiffusionValueNet(**SMALL, mean_head_weight=0)


def test_loss_reaches_every_parameter_and_treats_targets_as_constants() -> None:
    torch.manual_seed(0)
    net = DiffusionValueNet(**SMALL, mean_estimator="mean_head")  # default: its own body, also trained by loss()
    obs, act = _pairs(8)
    z = (torch.randn(8) * 300 + 2000).requires_grad_(True)
    net.loss(obs, act, z).backward()
    assert z.grad is None
    for name, p in net.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name


# ------------------------------------------------------------------------------------------------ normalisation
def test_running_statistics_ema_floor_and_convergence() -> None:
    g = torch.Generator().manual_seed(0)
    net = DiffusionValueNet(**SMALL, norm_rate=0.02, norm_min_std=0.5)
    first = torch.randn(64, generator=g) * 10 - 40
    net.update_statistics(first)  # the first batch initialises
    assert net.z_count.item() == 1
    assert math.isclose(net.z_mean.item(), first.mean().item(), rel_tol=1e-5)
    assert math.isclose(net.z_std.item(), first.std(correction=0).item(), rel_tol=1e-5)
    second = torch.randn(64, generator=g) * 20 + 60
    m, v, r = first.double().mean(), first.double().var(correction=0), 0.02
    d = second.double().mean() - m
    net.update_statistics(second.unsqueeze(1))  # any shape
    assert math.isclose(net.z_mean.item(), (m + r * d).item(), rel_tol=1e-5)
    expected_var = (1 - r) * v + r * second.double().var(correction=0) + r * (1 - r) * d * d
    assert math.isclose(net.z_var.item(), expected_var.item(), rel_tol=1e-5)
    # a stationary stream: mean and std converge to the stream's (5000 +- 700) from the far-off start
    for _ in range(600):  # (1 - 0.02)^600 = 5e-6 of the start is left
        net.update_statistics(torch.randn(256, generator=g) * 700 + 5000)
    assert abs(net.z_mean.item() - 5000) < 10 and abs(net.z_std.item() - 700) < 0.03 * 700
    # the floor: constant targets give z_var 0 but z_std = norm_min_std
    const = DiffusionValueNet(**SMALL, norm_min_std=0.5)
    const.update_statistics(torch.full((16,), 7.0))
    assert const.z_var.item() == 0.0 and const.z_std.item() == 0.5
    x = const.normalise(torch.tensor([7.0, 8.0]))
    assert torch.allclose(x, torch.tensor([0.0, 2.0])) and torch.allclose(const.denormalise(x), torch.tensor([7., 8.]))


@pytest.mark.parametrize("body", ("separate", "shared"))
def test_popart_keeps_the_head_estimate_in_reward_units_when_the_statistics_move(body: str) -> None:
    obs, act = _pairs(8)
    for popart in (True, False):
        torch.manual_seed(0)
        net = DiffusionValueNet(**SMALL, mean_head_body=body, mean_head_popart=popart, norm_rate=0.5)
        net.update_statistics(torch.randn(64) * 30 + 100)  # the first batch: 0 / 1 -> about 100 / 30
        before = net.mean_q(obs, act, "mean_head")
        net.update_statistics(torch.randn(64) * 80 + 400)  # both statistics move far
        after = net.mean_q(obs, act, "mean_head")
        assert net.z_mean.item() > 200
        if popart:
            assert torch.allclose(after, before, rtol=1e-5, atol=1e-3)
            before = net.mean_q(obs, act, "mean_head")
            net.preserve_head_outputs(net.z_mean.clone(), net.z_std.clone())  # unchanged statistics: nothing moves
            assert torch.equal(net.mean_q(obs, act, "mean_head"), before)
        else:
            assert (after - before).abs().min() > 50
    torch.manual_seed(0)
    fresh = DiffusionValueNet(**SMALL, mean_head_body=body, mean_head_popart=True)
    weights = [p.clone() for p in fresh.mean_head.parameters()]
    fresh.update_statistics(torch.randn(64) * 30 + 100)  # the first statistics replace 0 / 1: the head is left alone
    assert all(torch.equal(a, b) for a, b in zip(weights, fresh.mean_head.parameters()))
    with pytest.raises(ValueError, match="mean_head_popart=True rescales the mean head, which needs mean_estimator"):
        DiffusionValueNet(**PLAIN, mean_head_popart=True)


def test_fixed_normalisation_and_update_stats_false_leave_the_statistics_alone() -> None:
    obs, act = _pairs()
    fixed = DiffusionValueNet(**PLAIN, norm_mode="fixed", norm_scale=250.0, norm_shift=1000.0)
    fixed.loss(obs, act, torch.randn(4) * 5000)
    fixed.update_statistics(torch.randn(10))
    assert (fixed.z_mean.item(), fixed.z_std.item(), fixed.z_count.item()) == (1000.0, 250.0, 0)
    running = DiffusionValueNet(**SMALL)
    running.loss(obs, act, torch.randn(4) + 3.0, update_stats=False)
    assert (running.z_mean.item(), running.z_std.item(), running.z_count.item()) == (0.0, 1.0, 0)
    running.loss(obs, act, torch.randn(4) + 3.0)
    assert running.z_count.item() == 1 and running.z_mean.item() > 1.0


def test_statistics_are_buffers_kept_by_state_dict_and_the_target_update() -> None:
    torch.manual_seed(0)
    net = DiffusionValueNet(**SMALL)
    for k in range(3):
        net.update_statistics(torch.randn(32) * 400 + 2500 + 100 * k)
    sd = net.state_dict()
    assert {"z_mean", "z_var", "z_std", "z_count"} <= set(sd)
    assert not any(k.startswith("schedule.") for k in sd)  # the schedule stays derived from the arguments
    fresh = DiffusionValueNet(**SMALL)
    fresh.load_state_dict(sd)
    for name in ("z_mean", "z_var", "z_std", "z_count"):
        assert torch.equal(getattr(fresh, name), getattr(net, name)), name
    obs, act = _pairs()
    noise = torch.randn(5, 4, 1)
    assert torch.equal(fresh.sample(obs, act, noise=noise), net.sample(obs, act, noise=noise))
    target = copy.deepcopy(DiffusionValueNet(**SMALL))  # an untouched target: statistics 0 / 1
    polyak_update(target, net, 0.005)  # parameters lerp, buffers (the statistics) are copied
    assert target.z_mean.item() == net.z_mean.item() and target.z_count.item() == 3


# ------------------------------------------------------------------------------------------------ the estimators
class _GaussianEps(nn.Module):
    """The exact noise prediction for x0 | c ~ N(mu(c), sd^2) in model space, mu(c) = 0.8 c_0 - 0.5 c_last:
    E[eps | x_t] = sqrt(1 - ab) (x_t - sqrt(ab) mu) / (ab sd^2 + 1 - ab). Same interface as ConditionalEpsMLP."""

    def __init__(self, alpha_bars: torch.Tensor, sd: float) -> None:
        super().__init__()
        self.ab, self.sd = alpha_bars, sd
        self.anchor = nn.Parameter(torch.zeros(()))  # so that the net has a parameter

    @staticmethod
    def mu(cond: torch.Tensor) -> torch.Tensor:
        return 0.8 * cond[:, :1] - 0.5 * cond[:, -1:]

    def forward(self, x_t: torch.Tensor, cond: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        ab = self.ab[t].reshape(-1, 1) if torch.is_tensor(t) and t.dim() else self.ab[t]  # chains pass ints
        return (1 - ab).sqrt() * (x_t - ab.sqrt() * self.mu(cond)) / (ab * self.sd ** 2 + 1 - ab) + 0 * self.anchor

    def chain_eps_fn(self, cond: torch.Tensor, n: int = 1):
        c = cond.repeat_interleave(n, dim=0)
        return lambda x_t, t: self.forward(x_t, c, t)


def _ddpm_sample_std(net: DiffusionValueNet, sd: float) -> float:
    """The std of DDPM ancestral samples (model space) for the exact eps of N(mu, sd^2): x0_hat(x_t) is linear,
    x0_hat = mu + k_t (x_t - sqrt(ab_t) mu), so the variance follows v <- (c1 k + c2)^2 v + posterior_variance."""
    s = net.schedule
    ab, c1, c2, pv = (b.double() for b in (s.alpha_bars, s.posterior_mean_coef1, s.posterior_mean_coef2,
                                            s.posterior_variance))
    v = torch.tensor(1.0, dtype=torch.float64)
    for t in range(net.num_steps - 1, -1, -1):
        k = ab[t].sqrt() * sd ** 2 / (ab[t] * sd ** 2 + 1 - ab[t])
        v = k * k * v if t == 0 else (c1[t] * k + c2[t]) ** 2 * v + pv[t]
    return v.sqrt().item()


@pytest.mark.parametrize("schedule", ["vp", "cosine"])
def test_estimators_recover_the_mean_of_an_exact_gaussian_model(schedule: str) -> None:
    """With the exact eps of a Gaussian law every estimator must return its mean (in reward units): this checks the
    chain arithmetic and the denormalisation apart from any training."""
    torch.manual_seed(0)
    net = DiffusionValueNet(**{**PLAIN, "num_steps": 20}, schedule=schedule, norm_mode="fixed", norm_scale=1000.0,
                            norm_shift=3000.0)
    net.eps_net = _GaussianEps(net.schedule.alpha_bars, sd=0.4)
    obs, act = _pairs(6, seed=1)
    truth = 3000.0 + 1000.0 * _GaussianEps.mu(torch.cat((obs, act), -1)).squeeze(1)
    g = torch.Generator().manual_seed(0)
    z = net.sample(obs, act, n=4000, generator=g)
    assert (z.mean(1) - truth).abs().max() < 25  # MC error 400 / sqrt(4000) = 6, prior-mean offset ~ 0.08 mu
    # DDPM's reverse variance (the posterior variance of a known x0) makes the spread of a narrow law come out low
    # with T = 20 even for the exact eps (vp: 322 for 400): compare with the linear-Gaussian recursion instead.
    assert ((z.std(1) - _ddpm_sample_std(net, 0.4) * 1000) / 1000).abs().max() < 0.02  # MC error ~ 0.005
    # x0_one_step: E[z0 | z_T] at t = T, off by alpha_bar_T sd^2 mu / (1 - alpha_bar_T) = 0.1 % of mu. DDIM from
    # z_T = 0: the VP prior's own mean offset (z_T is ~ N(sqrt(alpha_bar_T) mu, .), not N(0, 1)) maps to
    # -sqrt(alpha_bar_T) sd mu, 3 % of mu here; exact for the cosine schedule (alpha_bar_T ~ 0).
    mu = (truth - 3000.0).abs() / 1000.0
    for est, kw, rel in (("x0_one_step", {}, 0.005), ("x0_one_step", dict(n=8), 0.005),
                         ("ddim_few_step", dict(n=1), 0.035), ("ddim_few_step", dict(n=1, ddim_steps=20), 0.035),
                         ("ddim_few_step", {}, 0.035)):
        q = net.mean_q(obs, act, estimator=est, **kw)
        assert ((q - truth).abs() < 2.0 + 1000.0 * rel * mu).all(), (est, kw, (q - truth).tolist())


# ------------------------------------------------------------------------------------------------ learning
def _draw(n: int, g: torch.Generator) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Z | s, a = 800 s_0 + (2000 w.p. p, else 5000) + N(0, 100^2), p = 0.7 if a_0 > 0 else 0.3."""
    s = torch.rand(n, 2, generator=g) * 2 - 1
    a = torch.rand(n, 1, generator=g) * 2 - 1
    low = torch.rand(n, generator=g) < torch.where(a[:, 0] > 0, 0.7, 0.3)
    return s, a, 800 * s[:, 0] + torch.where(low, 2000.0, 5000.0) + 100 * torch.randn(n, generator=g)


def _fit(net: DiffusionValueNet, g: torch.Generator, steps: int = 800, lr: float = 1e-2) -> list[float]:
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.MultiStepLR(opt, [int(0.7 * steps)], 0.1)
    losses = []
    for _ in range(steps):
        s, a, z = _draw(256, g)
        loss = net.loss(s, a, z, generator=g)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        losses.append(loss.item())
    return losses


CONDITIONS = [(s0, a0) for s0 in (-0.5, 0.5) for a0 in (-0.5, 0.5)]


@pytest.fixture(scope="module")
def fitted() -> dict[str, DiffusionValueNet]:
    """Two small DVNs (3 x 64 mish, T = 20, running statistics) fitted to the bimodal law in reward units."""
    out = {}
    for est in ("sample_mean", "mean_head"):
        torch.manual_seed(0)
        g = torch.Generator().manual_seed(0)
        net = DiffusionValueNet(2, 1, (64, 64, 64), mean_estimator=est)
        losses = _fit(net, g)
        # measured ratios (seeds 0-3): 0.26-0.30, and 0.62-0.66 with the head's MSE (its floor Var[Z | s, a] / z_var
        # = 0.77 does not fall)
        assert sum(losses[-50:]) / 50 < (0.5 if est == "sample_mean" else 0.8) * sum(losses[:10]) / 10
        out[est] = net
    return out


def test_running_statistics_track_the_return_law(fitted) -> None:
    # E[Z] = 3500, Var = 800^2/3 + 0.25 * 3000^2 + 100^2 (p averages to 0.5 over a)
    std = math.sqrt(800 ** 2 / 3 + 0.25 * 3000 ** 2 + 100 ** 2)
    for net in fitted.values():
        assert abs(net.z_mean.item() - 3500) < 0.02 * std and abs(net.z_std.item() - std) < 0.03 * std
        assert net.z_count.item() == 800


@pytest.mark.parametrize("s0,a0", CONDITIONS)
def test_samples_come_back_in_reward_units_with_the_right_modes_and_masses(fitted, s0: float, a0: float) -> None:
    g = torch.Generator().manual_seed(1)
    lo, hi, p = 2000 + 800 * s0, 5000 + 800 * s0, 0.7 if a0 > 0 else 0.3
    for net in fitted.values():
        with torch.no_grad():
            z = net.sample(torch.tensor([[s0, 0.0]]).expand(2000, 2), torch.full((2000, 1), a0), generator=g)
        low = z < (lo + hi) / 2
        assert abs(low.float().mean().item() - p) < 0.10  # mass within 10 points
        assert abs(z[low].median().item() - lo) < 300 and abs(z[~low].median().item() - hi) < 300  # 10 % of 3000
        assert z.min() > lo - 1500 and z.max() < hi + 1500  # no stray samples far outside the law


# Tolerances against the true conditional mean (reward units; the modes are 3000 apart). Worst of the four
# conditions, measured for seeds 0-3: sample_mean (n = 8 x 256 copies) 118-219, ddim k=4 with 8 quantile starts
# 86-131, mean_head 84-175; the one-step x0 prediction 417-2904 and DDIM from z_T = 0 alone 703-840. The
# one-step x0 prediction and DDIM from z_T = 0 alone are NOT accurate mean estimators of a trained model (x0's
# eps error is amplified 12x at t = T; DDIM from 0 tends to the median): only their finiteness is checked here,
# their correctness on an exact model above.
MEAN_TOLERANCE = {("sample_mean", "sample_mean"): 300, ("sample_mean", "ddim_few_step"): 400,
                  ("mean_head", "mean_head"): 250}


@pytest.mark.parametrize("s0,a0", CONDITIONS)
def test_mean_q_estimators_land_near_the_true_conditional_mean(fitted, s0: float, a0: float) -> None:
    g = torch.Generator().manual_seed(2)
    truth = 800 * s0 + 5000 - 3000 * (0.7 if a0 > 0 else 0.3)
    obs, act = torch.tensor([[s0, 0.0]]).expand(256, 2), torch.full((256, 1), a0)
    for (key, est), tol in MEAN_TOLERANCE.items():
        with torch.no_grad():
            q = fitted[key].mean_q(obs, act, estimator=est, n=8 if est != "mean_head" else None, generator=g)
        assert q.shape == (256,)
        err = q.mean().item() - truth  # sample_mean: 2048 samples, MC error ~ 1375 / 45 = 30
        assert abs(err) < tol, (key, est, err)
    for est in ("x0_one_step", "ddim_few_step"):
        assert torch.isfinite(fitted["sample_mean"].mean_q(obs[:4], act[:4], estimator=est, n=1)).all()


# ------------------------------------------------------------------------------------------------ the clip window
def _fit_far_tail(net: DiffusionValueNet, steps: int = 600) -> None:
    """Z | s = -9 + N(0, 0.3^2) where s_0 < -0.5 (a quarter of the rows), else 1 + N(0, 0.3^2): in the model space
    of a fixed 0 / 1 normalisation, the low targets sit beyond the +/- 5 of sample_clip (as a terminal step of an
    alive-bonus task does under reward-fed statistics)."""
    g = torch.Generator().manual_seed(0)
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    for _ in range(steps):
        s = torch.rand(256, 2, generator=g) * 2 - 1
        z = torch.where(s[:, 0] < -0.5, -9.0, 1.0) + 0.3 * torch.randn(256, generator=g)
        loss = net.loss(s, torch.zeros(256, 1), z, generator=g)
        opt.zero_grad()
        loss.backward()
        opt.step()


@pytest.mark.parametrize("track", [True, False])
def test_the_clip_window_widens_to_the_targets_so_the_chain_reaches_them(track: bool, monkeypatch) -> None:
    torch.manual_seed(0)
    net = DiffusionValueNet(2, 1, (64, 64, 64), num_steps=10, norm_mode="fixed", norm_shift=0.0, norm_scale=1.0,
                            mean_estimator="sample_mean")
    if not track:  # the fixed +/- 5 clip of before: it cuts the low mode off at -5
        monkeypatch.setattr(net, "track_target_range", lambda x0: None)
    _fit_far_tail(net)
    lo, hi = net.clip_window()
    g = torch.Generator().manual_seed(1)
    with torch.no_grad():
        low = net.sample(torch.tensor([[-0.9, 0.0]]).expand(1000, 2), torch.zeros(1000, 1), generator=g)
        high = net.sample(torch.tensor([[0.5, 0.0]]).expand(1000, 2), torch.zeros(1000, 1), generator=g)
    assert abs(high.median().item() - 1.0) < 0.5  # the mode inside +/- 5 is unaffected either way
    if track:
        assert -10.5 < lo.item() < -9.0 and hi.item() == 5.0  # the targets' minimum, the default upper bound
        assert abs(low.median().item() + 9.0) < 0.7
    else:
        assert (lo.item(), hi.item()) == (-5.0, 5.0) and low.min().item() >= -5.0


def test_the_clip_window_does_not_feed_itself_through_bootstrapping() -> None:
    """Targets r + gamma z' from the net's own samples (r = 0): an untrained chain pins its samples at the clip's
    edges, yet the window must stay at +/- sample_clip (a margin beyond the targets would grow it to 99)."""
    torch.manual_seed(0)
    net = DiffusionValueNet(2, 1, (16, 16, 16), num_steps=5, norm_mode="fixed", mean_estimator="sample_mean")
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    edge = 0
    for _ in range(100):
        s = torch.rand(256, 2) * 2 - 1
        with torch.no_grad():
            z_next = net.sample(s, torch.zeros(256, 1))
        edge = max(edge, int((z_next.abs() > 4.99).sum()))
        loss = net.loss(s, torch.zeros(256, 1), 0.99 * z_next)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert edge > 0  # the chain did sit on the edges
    lo, hi = net.clip_window()
    assert (lo.item(), hi.item()) == (-5.0, 5.0) and -5.0 < net.target_lo.item() and net.target_hi.item() < 5.0


def test_the_clip_window_is_saved_and_older_state_dicts_still_load() -> None:
    net = DiffusionValueNet(**SMALL)
    obs, act = _pairs(8)
    net.loss(obs, act, torch.tensor([-40.0, 1, 2, 3, 4, 5, 6, 70]))  # normalised by the first batch's statistics
    sd = net.state_dict()
    assert sd["target_lo"].item() < -1.0 and sd["target_hi"].item() > 1.0
    fresh = DiffusionValueNet(**SMALL)
    fresh.load_state_dict(sd)
    assert torch.equal(fresh.target_lo, net.target_lo) and torch.equal(fresh.target_hi, net.target_hi)
    old = {k: v for k, v in sd.items() if k not in ("target_lo", "target_hi")}  # saved before the window existed
    fresh.load_state_dict(old)
    assert (fresh.target_lo.item(), fresh.target_hi.item()) == (0.0, 0.0)
    with pytest.raises(RuntimeError, match="Unexpected"):
        fresh.load_state_dict({**sd, "not_a_buffer": torch.zeros(())})
    with pytest.raises(ValueError, match="sample_clip"):
        DiffusionValueNet(**SMALL, sample_clip=0.0)


@pytest.mark.parametrize("estimator", ["x0_one_step", "ddim_few_step"])
def test_deterministic_estimators_stay_inside_the_chain_clip_window(estimator: str) -> None:
    """sample() clips every x0 prediction to the window; the DDIM estimators did not, so one eps error amplified by
    sqrt(1 / alpha_bar_T - 1) put their mean outside what the chain can produce."""
    torch.manual_seed(0)
    net = DiffusionValueNet(**SMALL, sample_clip=0.05)
    with torch.no_grad():  # an untrained net pushed to a large noise prediction
        [m for m in net.eps_net.rest if isinstance(m, torch.nn.Linear)][-1].bias.fill_(3.0)
    obs, act = torch.randn(64, 3), torch.randn(64, 2)
    x = net.normalise(net.mean_q(obs, act, estimator))
    assert float(x.abs().max()) <= 0.05 + 1e-6


# ------------------------------------------------------------------------------------------------ spread calibration
def test_spread_calibration_is_validated() -> None:
    with pytest.raises(ValueError, match="spread_calibration=True .* mean_estimator='mean_head'"):
        DiffusionValueNet(**PLAIN, spread_calibration=True)
    for rows in (0, True, 2.0):
        with pytest.raises(ValueError, match=f"spread_calibration_rows={rows!r}; allowed: an integer >= 1"):
            DiffusionValueNet(**SMALL, spread_calibration=True, spread_calibration_rows=rows)
    with pytest.raises(ValueError, match="spread_calibration"):
        DiffusionValueNet(**SMALL, spread_calibration="yes")
    assert "spread_calibration_rows" in DiffusionValueNet(**SMALL).unused_args
    assert "spread_calibration_rows" not in DiffusionValueNet(**SMALL, spread_calibration=True).unused_args


def test_calibrated_samples_are_the_chains_scaled_about_the_head() -> None:
    torch.manual_seed(0)
    net = DiffusionValueNet(**SMALL, spread_calibration=True)
    obs, act = _pairs(4)
    noise = torch.randn(5, 4 * 3, 1)
    with torch.no_grad():
        centre = net.mean_q(obs, act).repeat_interleave(3).view(4, 3)
        assert net.spread_gain().item() == 1.0  # equal EMAs at the start: the chain's own samples
        raw = net.sample(obs, act, n=3, noise=noise)
        net.spread_target_var.fill_(0.36)
        net.spread_chain_var.fill_(0.04)  # the chain's spread a third of the targets': gain 3
        assert net.spread_gain().item() == pytest.approx(3.0)
        assert torch.allclose(net.sample(obs, act, n=3, noise=noise), centre + 3.0 * (raw - centre), atol=1e-5)
        net.spread_target_var.fill_(100.0)
        assert net.spread_gain().item() == pytest.approx(4.0)  # bounded: SPREAD_GAIN_MAX
        net.spread_target_var.fill_(1e-6)
        assert net.spread_gain().item() == pytest.approx(0.25)
        net.spread_target_var.fill_(-0.1)  # a merged stale step can cross 0: still the bound, not NaN
        assert net.spread_gain().item() == pytest.approx(0.25)
    assert net.statistics()["spread_gain"] == pytest.approx(0.25)


def test_track_spread_reads_the_first_rows_targets_against_the_head() -> None:
    torch.manual_seed(0)
    net = DiffusionValueNet(**SMALL, norm_mode="fixed", norm_scale=2.0, norm_rate=1.0, spread_calibration=True,
                            spread_calibration_rows=4)
    obs, act = _pairs(8)
    z = torch.tensor([1.0, -2.0, 3.0, 0.5, 100.0, -100.0, 50.0, 7.0])
    net.loss(obs, act, z)
    with torch.no_grad():
        centre = net.mean_q(obs[:4], act[:4])
    assert net.spread_target_var.item() == pytest.approx(((z[:4] - centre) / 2.0).square().mean().item(), rel=1e-5)
    chain_var = net.spread_chain_var.item()
    z[4:] = 0.0  # rows past spread_calibration_rows are not read
    torch.manual_seed(0)
    net.spread_target_var.fill_(1.0)
    net.loss(obs, act, z)
    assert net.spread_target_var.item() == pytest.approx(((z[:4] - centre) / 2.0).square().mean().item(), rel=1e-5)
    assert 0.0 < chain_var and net.spread_chain_var.item() > 0.0
    twin = copy.deepcopy(net)
    for module, seed in ((net, 1), (twin, 2)):  # the loss's generator draws the calibration chain too
        torch.manual_seed(seed)
        module.loss(obs, act, z, generator=torch.Generator().manual_seed(7))
    assert torch.equal(net.spread_chain_var, twin.spread_chain_var)


def test_spread_buffers_are_saved_and_older_state_dicts_load_with_gain_one() -> None:
    net = DiffusionValueNet(**SMALL, spread_calibration=True)
    net.spread_target_var.fill_(0.5)
    sd = net.state_dict()
    fresh = DiffusionValueNet(**SMALL, spread_calibration=True)
    fresh.load_state_dict(sd)
    assert fresh.spread_target_var.item() == 0.5
    fresh.load_state_dict({k: v for k, v in sd.items() if not k.startswith("spread_")})  # saved before the option
    assert fresh.spread_gain().item() == 1.0


def test_calibration_restores_the_spread_a_trained_chain_narrows() -> None:
    """A narrow law, Z | s = s + N(0, 0.05^2) in a fixed 0 / 1 normalisation: a 20-step chain with the posterior
    variance narrows it (the exact predictor's chain to 0.017; docs/results.md). Calibrated, the samples' mean
    squared deviation from the head, pooled over states, is the targets' again. Per state the chain's spread varies
    (the gain is one number): that is not what this checks. Measured (seeds 0-2): the chain's pooled RMS deviation
    0.017-0.019, the calibrated one 0.045-0.048, gains 2.6-2.8."""
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    net = DiffusionValueNet(1, 1, (64, 64, 64), num_steps=20, norm_mode="fixed", norm_rate=0.02,
                            spread_calibration=True)
    opt = torch.optim.Adam(net.parameters(), lr=2e-3)
    # the rate falls for the last third: at a constant rate the chain's spread swings from one update to the next
    # (0.007 to 0.023 at one state), and the gain, an EMA over updates, fits their average, not the last one
    sched = torch.optim.lr_scheduler.MultiStepLR(opt, [1000], 0.1)
    for _ in range(1500):
        s = torch.rand(256, 1, generator=g) * 2 - 1
        loss = net.loss(s, torch.zeros(256, 1), s[:, 0] + 0.05 * torch.randn(256, generator=g), generator=g)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
    obs = torch.rand(4000, 1, generator=g) * 2 - 1
    act = torch.zeros(4000, 1)
    with torch.no_grad():
        head = net.mean_q(obs, act)
        calibrated = net.sample(obs, act, generator=torch.Generator().manual_seed(1))
        cond = torch.cat((obs, act), -1)
        raw = net.chain_to_reward(net._chain_x(cond, generator=torch.Generator().manual_seed(1)), cond)
    rms = lambda z: (z - head).square().mean().sqrt().item()  # noqa: E731
    assert rms(raw) < 0.8 * 0.05
    assert abs(rms(calibrated) - 0.05) < 0.2 * 0.05
    assert (head - obs[:, 0]).abs().mean().item() < 0.02  # the centre is the law's mean



def test_unbatched_pairs_give_a_scalar_and_bad_shapes_counts_or_batches_are_refused() -> None:
    obs, act = _pairs()
    for est in ESTIMATORS:
        net = DiffusionValueNet(**SMALL, mean_estimator=est)
        torch.manual_seed(1)
        one = net.mean_q(obs[0], act[0])
        torch.manual_seed(1)
        assert one.shape == () and torch.allclose(one, net.mean_q(obs[:1], act[:1])[0])
    net = DiffusionValueNet(**SMALL)
    assert net.sample(obs[0], act[0]).shape == () and net.sample(obs[0], act[0], n=3).shape == (3,)
    with pytest.raises(ValueError, match="obs has 4 rows and act 3"):
        net.sample(obs, act[:3])
    with pytest.raises(ValueError, match=r"act has shape \(2,\)"):
        net.mean_q(obs, act[0])
    with pytest.raises(ValueError, match="n=0; allowed: an integer >= 1"):
        DiffusionValueNet(**PLAIN).mean_q(obs, act, n=0)
    with pytest.raises(ValueError, match="an empty batch"):
        net.loss(obs[:0], act[:0], torch.zeros(0))
    loss = net.loss(obs, act, torch.randn(4, dtype=torch.float64) * 10)  # a float64 target: the net's own dtype
    assert loss.dtype == torch.float32 and torch.isfinite(loss)
    from gops_dsacd.create_pkg.create_apprfunc import create_network
    with pytest.raises(ValueError, match="value_num_steps=0") as err:  # not value_ddim_steps, never set
        create_network("value", dict(value_func_type="DIFFUSION", value_func_name="DiffusionValueNet",
                                     value_num_steps=0, obsv_dim=3, action_dim=2))
    assert "ddim" not in str(err.value)
