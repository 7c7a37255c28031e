import math

import pytest
import torch

from gops_dsacd.create_pkg.create_alg import create_alg
from gops_dsacd.utils.kde_entropy import kde_entropy
from tests.test_algorithms import make_batch, make_kwargs


def test_kde_entropy_of_gaussians_is_close_and_orders_spreads():
    g = torch.Generator().manual_seed(0)
    narrow = 0.1 * torch.randn(4, 400, 1, generator=g)
    wide = 0.5 * torch.randn(4, 400, 1, generator=g)
    h_narrow, h_wide = kde_entropy(narrow, 0.02), kde_entropy(wide, 0.1)
    true = lambda s: 0.5 * math.log(2 * math.pi * math.e * s**2)  # noqa: E731
    assert torch.allclose(h_narrow, torch.full((4,), true(0.1)), atol=0.15)
    assert torch.allclose(h_wide, torch.full((4,), true(0.5)), atol=0.15)


def test_kde_entropy_gradient_pushes_samples_apart():
    a = torch.tensor([[[-0.05], [0.0], [0.05]]], requires_grad=True)
    kde_entropy(a, 0.1).sum().backward()
    assert a.grad[0, 0, 0] < 0 < a.grad[0, 2, 0]  # ascent on entropy moves the outer samples outward


def test_kde_entropy_errors():
    with pytest.raises(ValueError, match="at least 2 samples"):
        kde_entropy(torch.zeros(3, 1, 2))
    with pytest.raises(ValueError, match="bandwidth"):
        kde_entropy(torch.zeros(3, 4, 2), 0.0)


def test_dacer_actor_entropy_option_runs_and_refuses_gaussian_policies():
    torch.manual_seed(0)
    alg = create_alg(**make_kwargs("DACER", policy_num_steps=3, policy_hidden_activation="mish",
                                   actor_entropy_weight=0.3, actor_entropy_samples=4, entropy_num_samples=20))
    info = alg.local_update(make_batch(0), 0)
    assert "actor_kde_entropy" in info and math.isfinite(info["loss_actor"])
    with pytest.raises(ValueError, match="actor_entropy_weight is for policies without log pi"):
        create_alg(**make_kwargs("DSACT", actor_entropy_weight=0.3))
    for algorithm, extra in (("SAC", {}), ("TD3", {}), ("DSACD", dict(
            policy_func_type="DIFFUSION", policy_func_name="DiffusionNet", value_func_type="DIFFUSION",
            value_func_name="DiffusionValueNet"))):  # those without the bonus refuse it instead of ignoring it
        with pytest.raises(ValueError, match=f"actor_entropy_weight=0.3: {algorithm} does not read it"):
            create_alg(**make_kwargs(algorithm, actor_entropy_weight=0.3, **extra))


def test_many_close_samples_far_from_zero_keep_exact_distances():
    """Past 25 samples cdist's default matrix-product form lost the squared distances of close samples far from the
    origin (float32 cancellation of 6e-5 against h^2 = 1e-6 here); the estimate must follow the float64 one."""
    torch.manual_seed(0)
    x = torch.randn(8, 64, 6) * 0.01 + 5.0
    h = 0.001
    ref = kde_entropy(x.double(), h)
    assert torch.allclose(kde_entropy(x, h).double(), ref, rtol=1e-4)


def test_bad_shapes_an_infinite_bandwidth_and_half_precision():
    """2-D samples failed on unpacking, d = 0 returned -0, bandwidth=inf returned inf, float16 failed in cdist."""
    x = torch.randn(3, 8, 2, generator=torch.Generator().manual_seed(0))
    for bad in (x[0], x[:, :, :0]):
        with pytest.raises(ValueError, match=r"samples \[batch, n_samples, dim >= 1\]"):
            kde_entropy(bad)
    with pytest.raises(ValueError, match="bandwidth=inf; allowed: a finite number > 0"):
        kde_entropy(x, bandwidth=math.inf)
    half = kde_entropy(x.half())
    assert half.dtype == torch.float32 and torch.allclose(half, kde_entropy(x.half().float()))


def test_non_finite_samples_raise_naming_the_state():
    """A NaN sample gave a NaN entropy (and NaN actor parameters one step later) without a word."""
    x = torch.randn(4, 8, 2, generator=torch.Generator().manual_seed(0))
    for value in (float("nan"), float("inf")):
        bad = x.clone()
        bad[2, 5, 1] = value
        with pytest.raises(ValueError, match=r"samples of 1 state\(s\) hold NaN or inf \(first: state 2\)"):
            kde_entropy(bad)
        # an actor loss leaves it to the trainer's NaN guard (which saves the last good state), without a sync
        assert not torch.isfinite(kde_entropy(bad, check_finite=False)[2])
