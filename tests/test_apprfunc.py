"""Building blocks: networks (apprfunc/mlp.py), action distributions (utils/act_distribution.py) and the DSAC-T
critic math (utils/distributional.py)."""
from __future__ import annotations

import math
import re

import pytest
import torch
from torch.distributions import Normal, TanhTransform, TransformedDistribution

from gops_dsacd.apprfunc.mlp import (ACTIVATIONS, ActionValue, ActionValueDistri, DetermPolicy, StateValue,
                                     StochaPolicy, get_activation, mlp)
from gops_dsacd.create_pkg.create_apprfunc import create_apprfunc, get_apprfunc_dict
from gops_dsacd.utils.act_distribution import (DiracDistribution, GaussDistribution, TanhGaussDistribution,
                                               get_distribution_cls)
from gops_dsacd.utils.config import ACTIVATIONS as CONFIG_ACTIVATIONS
from gops_dsacd.utils.distributional import bounded_target, dsact_critic_loss, sample_clipped_normal

NET = dict(obs_dim=3, act_dim=2, hidden_sizes=[16, 16], hidden_activation="relu")


@pytest.mark.parametrize("name", CONFIG_ACTIVATIONS)
def test_every_config_activation_builds_and_runs(name: str) -> None:
    net = mlp([3, 8, 2], name, name)
    out = net(torch.randn(5, 3))
    assert out.shape == (5, 2) and torch.isfinite(out).all()


def test_activation_set_matches_config_and_linear_is_identity() -> None:
    assert set(ACTIVATIONS) == set(CONFIG_ACTIVATIONS)
    x = torch.randn(4)
    assert torch.equal(get_activation("linear")()(x), x)


def test_unknown_activation_names_itself_and_the_allowed_ones() -> None:
    with pytest.raises(ValueError, match="swish") as err:
        get_activation("swish")
    assert "relu" in str(err.value) and "softplus" in str(err.value)


def test_mlp_layers_and_output_activation() -> None:
    net = mlp([3, 8, 4], "relu", "tanh")
    assert [m.out_features for m in net if isinstance(m, torch.nn.Linear)] == [8, 4]
    assert net(100 * torch.randn(50, 3)).abs().max() <= 1.0


def test_determ_policy_acts_in_unit_box() -> None:
    pi = DetermPolicy(**NET)
    a = pi(1e3 * torch.randn(64, 3))
    assert a.shape == (64, 2) and a.abs().max() <= 1.0


@pytest.mark.parametrize("std_type", StochaPolicy.STD_TYPES)
def test_stocha_policy_logits_are_mean_and_clamped_std(std_type: str) -> None:
    pi = StochaPolicy(**NET, std_type=std_type, min_log_std=-5.0, max_log_std=0.5)
    logits = pi(100 * torch.randn(32, 3))
    assert logits.shape == (32, 4)
    std = logits[:, 2:]
    assert (std >= math.exp(-5.0) - 1e-6).all() and (std <= math.exp(0.5) + 1e-6).all()
    if std_type == "parameter":  # state independent
        assert torch.equal(std, std[:1].expand_as(std))
    logits.sum().backward()
    assert all(p.grad is not None for p in pi.parameters())
    single = torch.randn(3)  # one unbatched observation ("parameter" failed to expand its [1, d] log std)
    assert torch.allclose(pi(single), pi(single[None])[0])


def test_stocha_policy_defaults_and_bad_std_type() -> None:
    pi = StochaPolicy(**NET)
    assert (pi.std_type, pi.min_log_std, pi.max_log_std) == ("mlp_shared", -20.0, 0.5)
    with pytest.raises(ValueError, match="bogus"):
        StochaPolicy(**NET, std_type="bogus")
    # one bound given alone past the other's default: the std would be a constant exp(0.5) without a gradient
    with pytest.raises(ValueError, match=r"min_log_std=1.0 must be below max_log_std=0.5"):
        StochaPolicy(**NET, min_log_std=1.0)


def test_value_shapes() -> None:
    obs, act = torch.randn(7, 3), torch.rand(7, 2)
    assert ActionValue(**NET)(obs, act).shape == (7,)
    assert StateValue(**NET)(obs).shape == (7,)
    out = ActionValueDistri(**NET)(obs, act)
    assert out.shape == (7, 2) and (out[:, 1] > 0).all()


def test_action_value_distri_std_is_softplus_of_the_raw_output() -> None:
    net = ActionValueDistri(**NET)
    obs, act = torch.randn(7, 3), torch.rand(7, 2)
    raw = net.q(torch.cat((obs, act), -1))
    assert torch.allclose(net(obs, act), torch.stack((raw[:, 0], torch.nn.functional.softplus(raw[:, 1])), -1))


def test_create_apprfunc_from_config_keys_ignores_unrelated_ones() -> None:
    kw = dict(obsv_dim=3, action_dim=2, policy_func_type="MLP", policy_func_name="StochaPolicy",
              policy_hidden_sizes=[8], policy_hidden_activation="gelu", policy_act_distribution="default",
              policy_min_log_std=-10.0, value_hidden_sizes=[4])
    pi = create_apprfunc(**get_apprfunc_dict("policy", **kw))
    assert isinstance(pi, StochaPolicy) and pi.min_log_std == -10.0 and pi(torch.randn(2, 3)).shape == (2, 4)


def test_a_kwargs_network_gets_network_keys_only_and_func_types_without_slash() -> None:
    """A plugin class taking **kwargs used to receive the algorithm's policy_learning_rate as learning_rate."""
    from gops_dsacd.create_pkg.create_apprfunc import register

    class KwPolicy(torch.nn.Module):
        def __init__(self, **kwargs):
            super().__init__()
            self.got = sorted(kwargs)

    register("MLP", "TestKwPolicy", KwPolicy, overwrite=True)
    kw = dict(obsv_dim=3, action_dim=2, policy_func_type="MLP", policy_func_name="TestKwPolicy",
              policy_learning_rate=1e-3, policy_act_distribution="default", policy_hidden_sizes=[8])
    assert create_apprfunc(**get_apprfunc_dict("policy", **kw)).got == ["act_dim", "hidden_sizes", "obs_dim"]
    with pytest.raises(ValueError, match=r"func_type='A/B'; allowed: a name without '/'"):
        register("A/B", "C", KwPolicy)


# ---- action distributions ----
def _logits(batch: int = 4096, dim: int = 2, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    g = torch.Generator().manual_seed(0)
    mean = torch.empty(batch, dim, dtype=dtype).uniform_(-1.5, 1.5, generator=g)
    std = torch.empty(batch, dim, dtype=dtype).uniform_(0.1, 1.0, generator=g)
    return torch.cat((mean, std), -1)


def test_tanh_gauss_log_prob_matches_torch_transformed_distribution() -> None:
    torch.manual_seed(0)
    logits = _logits()
    mean, std = logits.chunk(2, -1)
    dist = TanhGaussDistribution(logits)
    reference = TransformedDistribution(Normal(mean, std), TanhTransform())
    for action, log_prob in (dist.sample(), dist.rsample()):
        assert action.abs().max() < 1.0 and log_prob.shape == (4096,)
        assert torch.allclose(log_prob, reference.log_prob(action).sum(-1), atol=1e-6)
        assert torch.allclose(dist.log_prob(action), log_prob, atol=1e-6)


def test_log_prob_of_a_sample_stays_exact_at_the_smallest_std() -> None:
    """log N of a drawn sample comes from its noise, not from (u - mean) / std of the rounded u: at std e^-17
    about a mean of 3, float32 rounding of u alone moved the mean log-density by 0.4 nats."""
    torch.manual_seed(0)
    for log_std in (-17.0, -20.0):
        logits = torch.cat([torch.full((50000, 1), 3.0), torch.full((50000, 1), math.exp(log_std))], -1)
        exact = -log_std - 0.5 * math.log(2 * math.pi) - 0.5  # E[log N] = -log std - log(2 pi)/2 - 1/2
        _, log_prob = GaussDistribution(logits).rsample()
        assert abs(float(log_prob.mean()) - exact) < 0.02
        eps = torch.randn(4, 1)
        _, log_prob_t = TanhGaussDistribution(logits[:4]).from_noise(eps)
        u = 3.0 + math.exp(log_std) * eps.double()  # the same sample in float64
        want = -0.5 * eps.double() ** 2 - log_std - 0.5 * math.log(2 * math.pi) - torch.log1p(-torch.tanh(u) ** 2)
        assert torch.allclose(log_prob_t.double(), want[:, 0], rtol=1e-5)


def test_tanh_gauss_density_integrates_to_one() -> None:
    # Change of variables check: the density pi(a) on (-1, 1) integrates to 1 (1-D, midpoint rule).
    logits = torch.tensor([[0.7, 0.6], [-1.2, 0.3]], dtype=torch.float64)
    n = 200_000
    a = (torch.arange(n, dtype=torch.float64) + 0.5) / n * 2 - 1
    for row in logits:
        dens = TanhGaussDistribution(row.expand(n, 2)).log_prob(a[:, None], eps=1e-12).exp()
        assert abs(dens.sum().item() * 2 / n - 1.0) < 1e-3


def test_tanh_gauss_monte_carlo_mean_and_mode() -> None:
    torch.manual_seed(1)
    logits = torch.tensor([[0.5, 0.4]]).expand(200_000, 2)
    dist = TanhGaussDistribution(logits)
    action, _ = dist.sample()
    u = 0.5 + 0.4 * torch.randn(200_000)
    assert abs(action.mean().item() - torch.tanh(u).mean().item()) < 5e-3
    assert torch.allclose(dist.mode(), torch.tanh(torch.tensor(0.5)).expand(200_000, 1))


def test_tanh_gauss_is_stable_when_saturated_and_reparameterised() -> None:
    logits = torch.tensor([[25.0, -30.0, 0.5, 0.5]], requires_grad=True)
    action, log_prob = TanhGaussDistribution(logits).rsample()
    assert torch.isfinite(log_prob).all()
    log_prob.sum().backward()
    assert torch.isfinite(logits.grad).all() and logits.grad.abs().sum() > 0


def test_gauss_and_dirac_distributions() -> None:
    logits = _logits(64, 2, torch.float32)
    mean, std = logits.chunk(2, -1)
    action, log_prob = GaussDistribution(logits).sample()
    assert torch.allclose(log_prob, Normal(mean, std).log_prob(action).sum(-1))
    assert torch.equal(GaussDistribution(logits).mode(), mean)
    a = torch.rand(5, 2)
    assert torch.equal(DiracDistribution(a).mode(), a) and DiracDistribution(a).sample()[1].shape == (5,)


def test_distribution_lookup() -> None:
    assert get_distribution_cls("default", "TanhGaussDistribution") is TanhGaussDistribution
    assert get_distribution_cls("GaussDistribution", "TanhGaussDistribution") is GaussDistribution
    with pytest.raises(ValueError, match="Beta"):
        get_distribution_cls("Beta", "TanhGaussDistribution")


# ---- DSAC-T critic math ----
def test_dsact_critic_loss_formula_and_gradient_directions() -> None:
    mu = torch.tensor([0.0, 2.0, -1.0], requires_grad=True)
    sigma = torch.tensor([0.5, 1.0, 2.0], requires_grad=True)
    y, y_b, b, eps = torch.tensor([1.0, 1.0, 3.0]), torch.tensor([2.0, 1.5, -1.5]), torch.tensor(0.8), 0.1
    loss = dsact_critic_loss(mu, sigma, y, y_b, b)
    s, m = sigma.detach(), mu.detach()
    manual = (0.64 + eps) * (-(y - m) / (s ** 2 + eps) * m - ((m - y_b) ** 2 - s ** 2) / (s ** 3 + eps) * s).mean()
    assert torch.allclose(loss, manual)
    loss.backward()
    mu_next = mu.detach() - 0.1 * mu.grad
    assert ((y - mu_next).abs() < (y - mu.detach()).abs()).all()  # a descent step moves mu toward y
    grows = (m - y_b) ** 2 > s ** 2
    assert grows.tolist() == [True, False, False]
    assert (sigma.grad[grows] < 0).all() and (sigma.grad[~grows] > 0).all()  # descent grows sigma iff error > sigma
    with pytest.raises(ValueError, match=r"y \(3, 1\).*allowed: one shape \[B\]"):
        dsact_critic_loss(mu, sigma, y[:, None], y_b, b)  # broadcast into [3, 3] terms before


def test_bounded_target_and_clipped_sample() -> None:
    mu, y_s = torch.tensor([0.0, 0.0, 1.0]), torch.tensor([10.0, -0.5, -10.0])
    assert torch.equal(bounded_target(mu, y_s, torch.tensor(1.0)), torch.tensor([3.0, -0.5, -2.0]))
    torch.manual_seed(0)
    z = sample_clipped_normal(torch.full((100_000,), 2.0), torch.full((100_000,), 0.5))
    assert z.min() >= 0.5 and z.max() <= 3.5 and abs(z.mean().item() - 2.0) < 0.01


@pytest.mark.parametrize("kwargs, needle", [
    (dict(hidden_sizes=[0]), "hidden_sizes=[0]; allowed: integers >= 1"),
    (dict(hidden_sizes=[64, 2.5]), "hidden_sizes=[64, 2.5]; allowed: integers >= 1"),
    (dict(hidden_sizes=[True]), "hidden_sizes=[True]"),
    (dict(time_hidden=0), "time_hidden=0; allowed: an integer >= 1"),
])
def test_networks_built_directly_refuse_layer_sizes_below_one(kwargs, needle) -> None:
    """DiffusionNet(hidden_sizes=[0]) built a network of constant output with a torch warning only (the kwargs path
    validates them; the direct API did not)."""
    from gops_dsacd.apprfunc.diffusion_net import DiffusionNet
    from gops_dsacd.apprfunc.mlp import ActionValue

    with pytest.raises(ValueError, match=re.escape(needle)):
        DiffusionNet(3, 2, **kwargs)
    if "hidden_sizes" in kwargs:
        with pytest.raises(ValueError, match=re.escape(needle)):
            ActionValue(obs_dim=3, act_dim=2, **kwargs)
