"""Batched GMM entropy against scikit-learn (per-state fits on the same data) and against known mixtures.

Tolerance rule: 3 % relative, with the scale floored at 0.5 * d nats, i.e. |H - H_ref| <= 0.03 * max(|H_ref|, 0.5 d).
The floor matters only where the entropy is near 0 (a d-dim Gaussian of per-dim std 0.242 has entropy 0), where a
relative check would demand an absolute precision that no estimate from a few hundred samples has.
"""
import math
import warnings

import numpy as np
import pytest
import torch

from gops_dsacd.utils.gmm_entropy import fit_gmm, gmm_entropy, mixture_entropy_formula
import gops_dsacd.utils.gmm_entropy as gmm_mod

LOG_2PIE = math.log(2 * math.pi * math.e)


def close(h: float, ref: float, d: int, rel: float = 0.03) -> bool:
    return abs(h - ref) <= rel * max(abs(ref), 0.5 * d)


def make_mixture(states: int, n: int, d: int, k: int, sep: float, seed: int):
    """Per state: K components, random SPD covariances (per-dim std about 0.1-0.3), each mean sep * 0.2 away from
    the others (0.2: the nominal per-dim std; sep >= 8 separated, sep <= 2 overlapping). Returns float32 samples
    and the true (weights, means, covariances)."""
    rng = np.random.default_rng(seed)
    x = np.empty((states, n, d))
    w_all, mu_all, cov_all = np.empty((states, k)), np.empty((states, k, d)), np.empty((states, k, d, d))
    for s in range(states):
        w = rng.dirichlet(np.full(k, 4.0))
        a = rng.normal(size=(k, d, d)) / math.sqrt(d)
        cov = 0.2 ** 2 * (0.5 * a @ a.transpose(0, 2, 1) + 0.5 * np.eye(d)) * rng.uniform(0.5, 2, (k, 1, 1))
        mu = np.zeros((k, d))
        for j in range(1, k):  # step from a previous mean along a random direction, keep clear of all others
            for _ in range(100):
                step = rng.normal(size=d)
                cand = mu[rng.integers(j)] + sep * 0.2 * step / np.linalg.norm(step)
                if np.all(np.linalg.norm(mu[:j] - cand, axis=1) >= 0.9 * sep * 0.2):
                    break
            mu[j] = cand
        comp = rng.choice(k, n, p=w)
        z = rng.standard_normal((n, d))
        x[s] = mu[comp] + np.einsum("nij,nj->ni", np.linalg.cholesky(cov)[comp], z)
        w_all[s], mu_all[s], cov_all[s] = w, mu, cov
    return torch.tensor(x, dtype=torch.float32), (w_all, mu_all, cov_all)


def sklearn_entropy(x: torch.Tensor, k: int) -> np.ndarray:
    from sklearn.mixture import GaussianMixture
    out = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for s, xs in enumerate(x.double().numpy()):
            g = GaussianMixture(k, covariance_type="full", reg_covar=1e-6, random_state=s).fit(xs)
            out.append(mixture_entropy_formula(torch.tensor(g.weights_[None]), torch.tensor(g.covariances_[None])))
    return torch.cat(out).numpy()


def gaussian_entropy(cov: np.ndarray) -> np.ndarray:
    return 0.5 * (cov.shape[-1] * LOG_2PIE + np.linalg.slogdet(cov)[1])


@pytest.mark.parametrize("d,k,sep,n,states", [
    (1, 1, 0, 200, 8), (1, 2, 8, 200, 8), (1, 3, 1.5, 300, 16),
    (2, 2, 1.5, 200, 16), (2, 3, 8, 300, 8),
    (6, 3, 8, 200, 8), (6, 2, 2, 200, 16),
    (17, 1, 0, 300, 8), (17, 3, 14, 600, 8), (17, 2, 2, 600, 8),
])
def test_matches_sklearn(d, k, sep, n, states):
    x, _ = make_mixture(states, n, d, k, sep, seed=100 * d + 10 * k + int(sep))
    h = gmm_entropy(x, n_components=k, generator=torch.Generator().manual_seed(1))
    ref = sklearn_entropy(x, k)
    assert close(h.double().mean().item(), float(ref.mean()), d), (h.mean().item(), ref.mean())
    # state by state too: a batched fit that mixed states up (when it compacts converged ones) keeps the mean.
    # Measured: median <= 0.015, max 0.18 (1-D, 3 overlapping components); states rolled by one: max 0.49 to 1.4
    rel = np.abs(h.double().numpy() - ref) / np.maximum(np.abs(ref), 0.5 * d)
    assert np.median(rel) <= 0.03 and rel.max() <= 0.35, (np.median(rel), rel.max())


@pytest.mark.parametrize("d,k,n", [(1, 2, 8000), (2, 3, 8000), (6, 1, 4000), (6, 2, 8000)])
def test_matches_true_parameters_when_well_sampled(d, k, n):
    x, (w, _, cov) = make_mixture(8, n, d, k, sep=10, seed=7 + d + k)
    h = gmm_entropy(x, n_components=k, generator=torch.Generator().manual_seed(2)).double().mean().item()
    truth = float(mixture_entropy_formula(torch.tensor(w), torch.tensor(cov)).mean())
    assert close(h, truth, d), (h, truth)


def true_mixture_entropy(w, mu, cov, m=200_000, seed=0) -> float:
    """-E[log f] of the TRUE mixture by plain Monte Carlo with scipy's densities (independent of the module)."""
    from scipy.stats import multivariate_normal
    rng = np.random.default_rng(seed)
    comp = rng.choice(len(w), m, p=w)
    a = np.concatenate([rng.multivariate_normal(mu[j], cov[j], int((comp == j).sum())) for j in range(len(w))])
    dens = sum(w[j] * multivariate_normal(mu[j], cov[j]).pdf(a) for j in range(len(w)))
    return float(-np.log(dens).mean())


def test_monte_carlo_below_formula_and_near_truth():
    # separated: the formula is nearly tight, MC must not exceed it (beyond its sampling error)
    x, (w, mu, cov) = make_mixture(4, 1500, 2, 3, sep=8, seed=3)
    g = torch.Generator().manual_seed(0)
    h_f, p = gmm_entropy(x, 3, generator=g, return_params=True)
    h_mc = gmm_entropy(x, 3, method="monte_carlo", mc_samples=20_000, generator=torch.Generator().manual_seed(0))
    assert torch.all(h_mc <= h_f + 0.02)
    truth = np.mean([true_mixture_entropy(w[s], mu[s], cov[s], 50_000, s) for s in range(4)])
    assert close(h_mc.double().mean().item(), truth, 2), (h_mc.mean().item(), truth)
    # overlapping: the gap is real, so the bound is strict for every state
    x, _ = make_mixture(4, 1500, 1, 2, sep=1.0, seed=4)
    h_f = gmm_entropy(x, 2, generator=torch.Generator().manual_seed(1))
    h_mc = gmm_entropy(x, 2, method="monte_carlo", mc_samples=20_000, generator=torch.Generator().manual_seed(1))
    assert torch.all(h_mc < h_f), (h_mc, h_f)


def test_formula_against_numpy():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(3, 4, 4))
    cov, w = a @ a.transpose(0, 2, 1) + 0.1 * np.eye(4), np.array([0.2, 0.3, 0.5])
    ref = -(w * np.log(w)).sum() + (w * gaussian_entropy(cov)).sum()
    assert mixture_entropy_formula(torch.tensor(w[None]), torch.tensor(cov[None])).item() == pytest.approx(ref)


@pytest.mark.parametrize("d", [1, 6, 17])
def test_identical_samples_give_reg_covar_floor(d):
    x = torch.full((3, 50, d), 0.3)
    x[1] = -0.7
    h, p = gmm_entropy(x, 3, return_params=True)
    floor = 0.5 * d * math.log(2 * math.pi * math.e * 1e-6)
    assert torch.isfinite(h).all() and torch.allclose(h.double(), torch.full((3,), floor, dtype=torch.float64),
                                                      atol=1e-3)
    assert torch.allclose(p.weights.sum(-1), torch.ones(3, dtype=torch.float64))


def test_empty_components_and_constant_dimension_stay_finite():
    # two distinct points for three components: one component has no data at all
    x = torch.zeros(4, 60, 3)
    x[:, 30:] = 1.0
    h, p = gmm_entropy(x, 3, return_params=True)
    assert torch.isfinite(h).all() and all(torch.isfinite(t).all() for t in p[:3])
    assert (p.weights > 0).all() and torch.allclose(p.weights.sum(-1), torch.ones(4, dtype=torch.float64))
    # a clipped action dimension (constant in every sample) hits the reg_covar floor in that dimension only
    y, _ = make_mixture(8, 300, 4, 2, sep=8, seed=11)
    y[..., 0] = 1.0
    h = gmm_entropy(y, 2).double().mean().item()
    assert math.isfinite(h) and close(h, float(sklearn_entropy(y, 2).mean()), 4)


def test_component_on_the_bound_keeps_zero_variance_in_float32():
    # the per-sample products run in float32: a component whose samples all sit on the bound in one dimension must
    # still get variance reg_covar there (centring before the product; a moment form loses it to cancellation),
    # and its other covariance entries must match the float64 sample covariance
    g = torch.Generator().manual_seed(0)
    x = torch.randn(16, 200, 6, generator=g) * 0.1
    x[:, :100] += 0.6
    x[:, :100, 0] = 1.0
    x[:, 100:] -= 0.6
    p = fit_gmm(x, 2)
    on_bound = p.means[..., 0].argmax(-1)
    cov = p.covariances[torch.arange(16), on_bound]
    assert (cov[:, 0, 0] - 1e-6).abs().max() < 1e-9
    xs = x[:, :100, 1:].double()
    ref = (xs - xs.mean(1, keepdim=True)).mT @ (xs - xs.mean(1, keepdim=True)) / 100
    assert torch.allclose(cov[:, 1:, 1:], ref + 1e-6 * torch.eye(5, dtype=torch.float64), rtol=1e-4, atol=1e-7)


def test_clipped_policy_actions_match_sklearn():
    # the realistic case: modes near the action bound, a quarter of all coordinates clipped exactly to +-1. EM then
    # has many local optima and a state's estimate moves by up to ~1.5 nats between initialisations (sklearn's own
    # too), so compare the fit quality (mean log-likelihood) and the batch entropy over many states, at 5 %.
    from sklearn.mixture import GaussianMixture
    rng = np.random.default_rng(0)
    x = np.empty((64, 200, 6))
    for s in range(len(x)):
        m = rng.integers(1, 4)
        mu, sd, c = rng.uniform(-1.3, 1.3, (m, 6)), rng.uniform(0.05, 0.3, (m, 6)), rng.choice(m, 200)
        x[s] = np.clip(mu[c] + sd[c] * rng.standard_normal((200, 6)), -1, 1)
    h, p = gmm_entropy(torch.tensor(x, dtype=torch.float32), 3, return_params=True)
    assert torch.isfinite(h).all() and p.converged.all()
    lb, hs = [], []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for s, xs in enumerate(x.astype(np.float32).astype(np.float64)):
            g = GaussianMixture(3, covariance_type="full", reg_covar=1e-6, random_state=s).fit(xs)
            lb.append(g.lower_bound_)
            w, cov = torch.tensor(g.weights_[None]), torch.tensor(g.covariances_[None])
            hs.append(float(mixture_entropy_formula(w, cov)))
    assert p.lower_bound.mean().item() >= np.mean(lb) - 0.15  # seed-to-seed spread of this mean: about 0.1
    assert close(h.double().mean().item(), float(np.mean(hs)), 6, rel=0.05)


def test_invalid_inputs_raise():
    x = torch.randn(4, 20, 2)
    x[1, 3, 0], x[2, 0, 1] = float("nan"), float("inf")
    with pytest.raises(ValueError, match=r"NaN or inf.*2 of 4 states"):
        gmm_entropy(x)
    with pytest.raises(ValueError, match="n_samples=2 < n_components=3"):
        gmm_entropy(torch.randn(4, 2, 2))
    with pytest.raises(ValueError, match="batch, n_samples, dim"):
        gmm_entropy(torch.randn(20, 2))
    with pytest.raises(ValueError, match="method"):
        gmm_entropy(torch.randn(2, 20, 2), method="exact")


def test_shapes_dtype_params_and_determinism():
    x, _ = make_mixture(5, 120, 3, 2, sep=8, seed=5)
    h, p = gmm_entropy(x, 2, return_params=True)
    assert h.shape == (5,) and h.dtype == torch.float32 and h.device == x.device
    assert p.weights.shape == (5, 2) and p.means.shape == (5, 2, 3) and p.covariances.shape == (5, 2, 3, 3)
    assert p.lower_bound.shape == (5,) and p.converged.all()
    assert gmm_entropy(x.double(), 2).dtype == torch.float32
    assert torch.equal(gmm_entropy(x, 2, generator=torch.Generator().manual_seed(3)),
                       gmm_entropy(x, 2, generator=torch.Generator().manual_seed(3)))
    for kw in (dict(n_init=3), dict(init="random"), dict(kmeans_iter=0)):
        assert close(gmm_entropy(x, 2, **kw).mean().item(), h.mean().item(), 3), kw


def test_converged_states_are_frozen():
    x, _ = make_mixture(6, 200, 2, 3, sep=1.5, seed=8)
    full = fit_gmm(x, 3, generator=torch.Generator().manual_seed(0))
    assert full.n_iter.min() < full.n_iter.max()
    first = int(full.n_iter.argmin())
    short = fit_gmm(x, 3, max_iter=int(full.n_iter[first]), generator=torch.Generator().manual_seed(0))
    assert torch.equal(short.covariances[first], full.covariances[first]) and short.converged[first]


def test_benchmark_script_smoke(tmp_path):
    import importlib.util
    import os
    path = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmarks",
                        "bench_gmm_entropy.py")
    spec = importlib.util.spec_from_file_location("bench_gmm_entropy", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    text = bench.main(["--states", "4", "--repeats", "1", "--dims", "2", "--out", str(tmp_path / "b.md")])
    assert (tmp_path / "b.md").read_text() == text and "CPU:" in text and "torch " in text
    assert [r.split("|")[1].strip() for r in text.splitlines() if r.startswith("| 2 ")] == ["2"]


def test_workspace_reuse_gives_the_fresh_answer():
    # reuse after a shape change, smaller then larger; compaction shrinks the working set inside the kept buffer
    ws = gmm_mod.GMMWorkspace()
    for states, dim, seed in ((40, 3, 1), (12, 5, 2), (40, 3, 3)):
        x, _ = make_mixture(states, 150, dim, 3, sep=1.5, seed=seed)
        fresh = fit_gmm(x, 3)
        reused = fit_gmm(x, 3, workspace=ws)
        assert fresh.n_iter.min() < fresh.n_iter.max()  # some states finished early: compaction ran
        for a, b in zip(fresh, reused):
            assert torch.equal(a, b)
    assert ws.nbytes == 40 * 3 * 3 * 150 * 4  # it kept its largest float32 buffer (B K d N)
    assert torch.equal(gmm_entropy(x, 3, workspace=ws), gmm_entropy(x, 3))


@pytest.mark.parametrize("n_init", [1, 3])
def test_log_det_matches_the_covariances_and_far_offsets_change_nothing(n_init):
    # GMMParams.log_det comes from the fit's own Cholesky factors; the formula uses it instead of a new slogdet
    x, _ = make_mixture(8, 150, 4, 2, sep=3, seed=4)
    h, p = gmm_entropy(x, 2, n_init=n_init, return_params=True)
    torch.testing.assert_close(p.log_det, torch.linalg.slogdet(p.covariances)[1], rtol=0, atol=1e-4)
    assert torch.allclose(h, mixture_entropy_formula(p.weights, p.covariances).float(), atol=1e-4)
    # float64 input far from 0 is centred in float64 before the float32 work: no precision lost to the offset
    far = gmm_entropy(x.double() + 1e5, 2, n_init=n_init)
    assert torch.allclose(far, h, atol=2e-3), (far - h).abs().max()
    assert fit_gmm(x[:0], 2).log_det.shape == (0, 2)


def test_bad_fit_arguments_are_named():
    """reg_covar 0 failed with "0.0 cannot be raised to a negative power", max_iter 0 gave a lower bound of -inf,
    mc_samples 0 a NaN entropy, and 0-dimensional actions an entropy of about 0."""
    x = torch.randn(2, 30, 2)
    for kwargs, match in (({"reg_covar": 0.0}, "reg_covar=0.0; allowed: a finite number > 0"),
                          ({"max_iter": 0}, "max_iter=0; allowed: an integer >= 1"),
                          ({"n_init": 0}, "n_init=0"), ({"kmeans_iter": -1}, "kmeans_iter=-1"),
                          ({"method": "monte_carlo", "mc_samples": 0}, "mc_samples=0; allowed"),
                          ({"n_components": 0}, "n_components=0")):
        with pytest.raises(ValueError, match=match):
            gmm_entropy(x, **{"n_components": 2, **kwargs})
    with pytest.raises(ValueError, match="actions of dimension 0"):
        gmm_entropy(torch.randn(2, 30, 0), 2)


def test_huge_values_bad_argument_types_and_an_empty_regulator_batch_are_named():
    """1e19 failed in torch.multinomial (k-means++) or returned NaN (random start); reg_covar=inf returned NaN;
    n_components=3.0 and a numpy array failed deep inside; the regulator's mean over no states made log alpha NaN."""
    x = torch.randn(4, 50, 3, generator=torch.Generator().manual_seed(0))
    for kwargs in ({}, {"init": "random"}):
        with pytest.raises(ValueError, match="actions lie up to 3.*e\\+19 from their state's mean; allowed: below"):
            gmm_entropy(x * 1e19, **kwargs)
    with pytest.raises(ValueError, match="reg_covar=inf; allowed: a finite number > 0"):
        gmm_entropy(x, reg_covar=math.inf)
    for key in ("n_components", "max_iter"):
        with pytest.raises(TypeError, match=f"{key}=3.0; allowed: an integer"):
            gmm_entropy(x, **{key: 3.0})
    with pytest.raises(TypeError, match="actions must be a torch.Tensor.*got ndarray"):
        gmm_entropy(x.numpy())
    for bad in (x.to(torch.complex64), x > 0):  # complex lost its imaginary part with only torch's warning
        with pytest.raises(TypeError, match=r"actions of dtype (complex64|bool); allowed: real numbers"):
            gmm_entropy(bad)
    assert torch.equal(gmm_entropy(x, n_components=np.int64(2)), gmm_entropy(x, n_components=2))
    from gops_dsacd.algorithm.entropy_regulator import EntropyRegulator

    regulator = EntropyRegulator({"action_dim": 3})
    with pytest.raises(ValueError, match="obs holds no states"):
        regulator.estimate_entropy(None, torch.zeros(0, 5), torch.tensor(1.0))


def test_samples_near_a_subspace_at_a_large_scale_match_sklearn():
    """Rank-1 samples in 3-D at scale 10: float32 products round by about 1e-7 of the variance, past reg_covar,
    so Cholesky failed in the null direction and the component kept the start's mean 0 and reg_covar I, reported
    converged: -16.47 (a point's entropy) against sklearn's -7.0. float64 input is now fitted in float64, and a
    float32 component that loses definiteness is fitted again in float64."""
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(8, 200, 1, generator=gen, dtype=torch.float64) * 10 * torch.tensor([1.0, 0.3, 0.7],
                                                                                      dtype=torch.float64)
    ref = sklearn_entropy(x, 1)
    h, p = gmm_entropy(x, 1, return_params=True)
    assert np.abs(h.numpy() - ref).max() < 0.03 and bool(p.converged.all())
    h32 = gmm_entropy(x.float(), 1).numpy()  # float32 products: no component stuck at the floor any more
    assert h32.min() > ref.min() - 0.5 and np.median(np.abs(h32 - ref)) < 0.05
    low = torch.randn(8, 200, 3, generator=gen, dtype=torch.float64) @ torch.randn(3, 6, generator=gen,
                                                                                   dtype=torch.float64) * 10
    assert close(float(gmm_entropy(low, 3).mean()), float(sklearn_entropy(low, 3).mean()), 6)


def test_tol_reg_covar_mc_samples_and_an_overflowing_mean_are_named():
    x = torch.randn(2, 30, 2, generator=torch.Generator().manual_seed(0))
    for tol in (-1.0, math.nan, math.inf):  # a negative or NaN tol ran max_iter iterations, none converged
        with pytest.raises(ValueError, match=f"tol={tol}; allowed: a finite number >= 0"):
            gmm_entropy(x, 2, tol=tol)
    with pytest.raises(TypeError, match="reg_covar='1e-6'; allowed: a number"):
        gmm_entropy(x, 2, reg_covar="1e-6")
    for n in (100.0, True, math.nan):  # 100.0 and NaN failed deep inside, True drew one sample
        with pytest.raises(ValueError, match=f"mc_samples={n!r}; allowed: an integer >= 1"):
            gmm_entropy(x, 2, method="monte_carlo", mc_samples=n)
    with pytest.raises(ValueError, match="their per-state mean overflows float64"):  # said "up to inf from the mean"
        gmm_entropy(torch.full((2, 200, 2), 1.7e308, dtype=torch.float64), 1)
