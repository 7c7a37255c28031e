"""Per-state entropy of a sampled action distribution via a Gaussian mixture (spec section 2, the paper's GMM part).

DACER fits scikit-learn's GaussianMixture state by state (seconds per estimate). Here one EM runs over all states at
once in torch, following sklearn's algorithm (k-means init, full covariances with reg_covar on the diagonal, stop on
the change of the mean log-likelihood), so that sklearn stays the reference in tests.

Speed: the per-sample work of an EM step is two batched products per state, on the centred samples in float32
(in float64 for float64 input):
the E-step whitens the samples for all K components at once, [L_k^-1, -L_k^-1 mu_k] @ [x; 1]; the M-step sums
r_nk (x_n - mu_k) [x_n; 1]^T. The small per-component work (Cholesky, inverse factor, log-determinant) stays in
float64. Converged states leave the working set. docs/benchmarks.md has the timings and what was tried before.

Precision: float32 products round by about 1e-7 of the variance. For actions in [-1, 1] (the entropy regulator's)
that stays below reg_covar (1e-6); for samples near a lower-dimensional subspace at scales above about 3 it does
not, and the null directions' variances come out too large (entropies too high): pass float64 samples there (or a
larger reg_covar). A component whose float32 covariance loses definiteness is fitted again in float64.
"""
from __future__ import annotations

import contextlib
import functools
import math
import numbers
from typing import Iterator, NamedTuple, Optional

import torch
from torch import Tensor

_LOG_2PI = math.log(2.0 * math.pi)
_EXP_FLOOR = -50.0  # lower log-responsibilities are clamped: denormals make exp and gemm ~100x slower
_Params = tuple[Tensor, Tensor, Tensor, Tensor]  # weights [b,K], means [b,K,d], covs [b,K,d,d], L^-1 (covs = L L^T)


class GMMParams(NamedTuple):
    weights: Tensor  # [B, K]
    means: Tensor  # [B, K, d]
    covariances: Tensor  # [B, K, d, d]
    lower_bound: Tensor  # [B] mean log-likelihood at the last E-step (sklearn's lower_bound_)
    n_iter: Tensor  # [B] EM iterations run per state
    converged: Tensor  # [B] bool
    log_det: Tensor  # [B, K] log |Sigma_k| from the fit's Cholesky factors (the formula needs no new factorisation)


def _check(actions: Tensor, n_components: int, max_iter: int = 1, reg_covar: float = 1.0,
           n_init: int = 1, kmeans_iter: int = 0, tol: float = 0.0) -> None:
    if not isinstance(actions, torch.Tensor):
        raise TypeError(f"actions must be a torch.Tensor [batch, n_samples, dim], got {type(actions).__name__}")
    for name, value in (("reg_covar", reg_covar), ("tol", tol)):  # '<' between int and str, or NaN let through
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise TypeError(f"{name}={value!r}; allowed: a number")
    if not 0 <= tol < math.inf:  # a negative or NaN tol ran max_iter iterations and reported no state converged
        raise ValueError(f"tol={tol!r}; allowed: a finite number >= 0")
    for name, value in (("n_components", n_components), ("max_iter", max_iter), ("n_init", n_init),
                        ("kmeans_iter", kmeans_iter)):  # 3.0 failed deep inside ('cannot be interpreted as an int')
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            raise TypeError(f"{name}={value!r}; allowed: an integer")
    if actions.is_complex() or actions.dtype == torch.bool:  # complex lost its imaginary part with a warning only
        raise TypeError(f"actions of dtype {str(actions.dtype).replace('torch.', '')}; allowed: real numbers "
                        "(a floating or integer dtype)")
    if actions.dim() != 3:
        raise ValueError(f"actions must be [batch, n_samples, dim], got shape {tuple(actions.shape)}")
    b, n, d = actions.shape
    if d < 1:
        raise ValueError(f"actions of dimension {d}; allowed: at least 1")
    # reg_covar 0 failed with '0.0 cannot be raised to a negative power'; max_iter 0 returned a lower bound of -inf
    for name, value, ok, allowed in (("n_components", n_components, n_components >= 1, "an integer >= 1"),
                                     ("max_iter", max_iter, max_iter >= 1, "an integer >= 1"),
                                     ("reg_covar", reg_covar, 0 < reg_covar < math.inf, "a finite number > 0"),
                                     ("n_init", n_init, n_init >= 1, "an integer >= 1"),
                                     ("kmeans_iter", kmeans_iter, kmeans_iter >= 0, "an integer >= 0")):
        if not ok:
            raise ValueError(f"{name}={value!r}; allowed: {allowed}")
    if n < n_components:
        raise ValueError(f"n_samples={n} < n_components={n_components}: a mixture needs at least one sample "
                         "per component")
    bad = int((~torch.isfinite(actions)).flatten(1).any(1).sum())
    if bad:
        raise ValueError(f"actions contain NaN or inf values in {bad} of {b} states")


def _nearest(dist: Tensor) -> Tensor:
    """One-hot [b, K, N] of the first minimum over the small dim 1 of dist [b, K, N] (a loop over K: torch's
    reductions over a short non-inner dim are slow)."""
    best, label = dist[:, 0], torch.zeros_like(dist[:, 0])
    for j in range(1, dist.shape[1]):
        label = torch.where(dist[:, j] < best, float(j), label)
        best = torch.minimum(best, dist[:, j])
    ks = torch.arange(dist.shape[1], dtype=dist.dtype, device=dist.device).view(1, -1, 1)
    return (label[:, None] == ks).to(dist.dtype)


def _kmeans_resp(x: Tensor, k: int, gen: torch.Generator, kmeans_iter: int) -> Tensor:
    """Hard responsibilities [b, K, N] from greedy k-means++ seeding (as sklearn) and batched Lloyd steps."""
    b, n, _ = x.shape
    rows = torch.arange(b, device=x.device)
    xt, x_sq = x.mT, x.square().sum(-1)[:, None, :]
    centres = x[rows, torch.randint(n, (b,), generator=gen, device=x.device)][:, None]
    pot = (centres.square().sum(-1)[..., None] - 2.0 * centres @ xt + x_sq).clamp_min(0.0)[:, 0]
    trials = 2 + int(math.log(k))  # sklearn's n_local_trials
    for _ in range(1, k):
        # D^2 sampling; an all-zero potential (all samples identical) falls back to uniform
        p = pot + (pot.sum(1, keepdim=True) <= 0).to(pot.dtype)
        cand = x[rows[:, None], torch.multinomial(p, trials, replacement=True, generator=gen)]  # [b, T, d]
        dist = (cand.square().sum(-1)[..., None] - 2.0 * cand @ xt + x_sq).clamp_min(0.0)
        new_pot = torch.minimum(pot[:, None, :], dist)  # [b, T, N]
        best = new_pot.sum(-1).argmin(1)
        pot = new_pot[rows, best]
        centres = torch.cat([centres, cand[rows, best][:, None]], 1)
    onehot = _nearest(centres.square().sum(-1)[..., None] - 2.0 * centres @ xt)
    for _ in range(kmeans_iter):  # Lloyd steps; |x|^2 is left out of the distances (same argmin)
        cnt = onehot.sum(-1, keepdim=True)
        centres = torch.where(cnt > 0, onehot @ x / cnt.clamp_min(1.0), centres)  # an empty cluster stays
        new = _nearest(centres.square().sum(-1)[..., None] - 2.0 * centres @ xt)
        if torch.equal(new, onehot):
            break
        onehot = new
    return onehot


class GMMWorkspace:
    """Scratch memory of `fit_gmm`, kept from one fit to the next.

    One EM step writes two [b, K, d, N] intermediates (float32: 10 MB for 256 states x 200 samples x 3 components at
    d = 17) into one buffer. Fresh memory of that size is page-faulted in on every fit; a caller that estimates
    entropies again and again (the entropy regulator) keeps one workspace and passes it. It holds the largest
    buffer seen so far until it is dropped. One fit at a time: not for two threads at once.
    """

    def __init__(self) -> None:
        self._buffer: Tensor = torch.empty(0)

    def buffer(self, numel: int, like: Tensor) -> Tensor:
        """Flat storage of at least `numel` elements of like's dtype and device."""
        buf = self._buffer
        if buf.numel() < numel or buf.dtype != like.dtype or buf.device != like.device:
            buf = self._buffer = like.new_empty(numel)
        return buf[:numel]

    @property
    def nbytes(self) -> int:
        return self._buffer.numel() * self._buffer.element_size()


def _augment(x: Tensor) -> Tensor:
    """[x; 1] per sample, transposed and contiguous, [b, d + 1, N]: the row of ones carries the means' offsets and
    the responsibilities' sums through the same products. (Its transposed view serves the products that want
    [b, N, d + 1]: a kept copy of that layout cost a gather per compaction and was slower in bmm.)"""
    return torch.cat([x, x.new_ones(x.shape[:2] + (1,))], -1).mT.contiguous()


def _log_det(linv: Tensor) -> Tensor:
    """log |Sigma| = -2 sum log diag(L^-1) from the inverse Cholesky factor [..., d, d]."""
    return -2.0 * linv.diagonal(dim1=-2, dim2=-1).log().sum(-1)


@contextlib.contextmanager
def _one_thread(device: torch.device) -> Iterator[None]:
    """Run the enclosed CPU work on one thread. LAPACK's batched calls on small matrices (Cholesky and triangular
    solve, 768 of 17 x 17) took 5.0 ms with 2 threads against 2.0 to 2.7 ms with 1 here (docs/benchmarks.md), and
    torch has no per-call thread count, so the process's count is lowered around them and restored."""
    threads = torch.get_num_threads()
    if device.type != "cpu" or threads == 1:
        yield
        return
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def _factor(covs: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Cholesky factor L of each covariance, its inverse L^-1 and cholesky_ex's info (> 0: not positive definite)."""
    with _one_thread(covs.device):
        chol, info = torch.linalg.cholesky_ex(covs)
        eye = torch.eye(covs.shape[-1], dtype=covs.dtype, device=covs.device)
        linv = torch.linalg.solve_triangular(chol, eye.expand_as(chol), upper=False)
    return chol, linv, info


def _log_prob(xat: Tensor, p: _Params, buf: Tensor) -> Tensor:
    """log(w_k N(x_n | mu_k, Sigma_k)) as [b, K, N] (xat [b, d + 1, N] from `_augment`; buf holds b K d N).

    y = L_k^-1 (x_n - mu_k) for all components in one product per state, [L^-1, -L^-1 mu] (K d x (d + 1)) times
    [x; 1]; the squared norm of y is the Mahalanobis distance. Computed in xat's dtype from float64 parameters.
    """
    weights, means, _, linv = p
    b, k, d = means.shape
    n = xat.shape[2]
    w_aug = xat.new_empty(b, k, d, d + 1)  # filled in place: fewer float64 temporaries (docs/benchmarks.md)
    w_aug[..., :d].copy_(linv)
    w_aug[..., d:].copy_((linv @ means[..., None]).neg_())
    w_aug = w_aug.view(b, k * d, d + 1)
    const = (weights.log() - 0.5 * (d * _LOG_2PI + _log_det(linv))).to(xat.dtype)
    y = buf.view(b, k * d, n)
    torch.bmm(w_aug, xat, out=y)
    return y.square_().view(b, k, d, n).sum(2).mul_(-0.5).add_(const[..., None])


def _m_step(xat: Tensor, resp: Tensor, reg: float, prev: _Params, buf: Tensor) -> _Params:
    """sklearn's M-step (resp [b, K, N]; xat from `_augment`; buf holds b K d N elements).

    The covariance is formed from the centred samples, sum_n r_nk (x_n - mu_k) [x_n; 1]^T: its last column is
    sum_n r_nk (x_n - mu_k), about 0, and subtracting it times mu_k gives sum_n r_nk (x_n - mu_k)(x_n - mu_k)^T.
    Centring before the product keeps float32 accurate where a component sits on the action bound (variance 0):
    the moment form E[x x^T] - mu mu^T loses it to cancellation.
    """
    b, k, n = resp.shape
    d = xat.shape[1] - 1
    s = torch.bmm(resp, xat.mT)  # [b, K, d + 1]: sum r x and sum r
    nk = s[..., -1].double() + 10.0 * torch.finfo(torch.float64).eps  # sklearn's floor: an empty component stays
    means = s[..., :d] / nk.to(s.dtype)[..., None]
    centred = buf.view(b, k, d, n)
    torch.sub(xat[:, None, :d], means[..., None], out=centred).mul_(resp[:, :, None, :])
    pt = torch.bmm(centred.view(b, k * d, n), xat.mT).view(b, k, d, d + 1)
    means = means.double()
    covs = pt[..., :d].double()  # in place from here: each float64 temporary costs as much as a product
    covs.addcmul_(pt[..., d:].double(), means[..., None, :], value=-1.0).div_(nk[..., None, None])
    covs.diagonal(dim1=-2, dim2=-1).add_(reg)  # not symmetrised here: Cholesky reads the lower triangle only
    _, linv, info = _factor(covs)
    if xat.dtype != torch.float64 and bool((info > 0).any()):
        means, covs, linv, info = _refit_in_float64(xat, resp, nk, reg, means, covs, linv, info)
    keep = (info > 0) | (nk < 1e-8)
    if bool(keep.any()):  # a component that emptied out or lost definiteness keeps its previous mean and cov
        means = torch.where(keep[..., None], prev[1], means)
        covs = torch.where(keep[..., None, None], prev[2], covs)
        linv = torch.where(keep[..., None, None], prev[3], linv)
    return nk / n, means, covs, linv


def _refit_in_float64(xat: Tensor, resp: Tensor, nk: Tensor, reg: float, means: Tensor, covs: Tensor,
                      linv: Tensor, info: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """The mean and covariance of the components whose float32 covariance lost definiteness (samples near a
    subspace at scales where float32's rounding, about 1e-7 of the variance, passes reg_covar), again in float64
    from the samples. They used to keep their previous parameters, at the first step the start's mean 0 and
    reg_covar I, and stayed there, reported converged. Rare; only those components."""
    s_idx, k_idx = (info > 0).nonzero(as_tuple=True)
    d = xat.shape[1] - 1
    x = xat[s_idx, :d].double()  # [m, d, N]
    r = resp[s_idx, k_idx].double()  # [m, N]
    w = nk[s_idx, k_idx]
    mu = (x * r[:, None]).sum(-1) / w[:, None]
    c = x - mu[..., None]
    cov = (c * r[:, None]) @ c.mT / w[:, None, None]
    cov.diagonal(dim1=-2, dim2=-1).add_(reg)
    _, inv, ok = _factor(cov)
    means, covs, linv, info = means.clone(), covs.clone(), linv.clone(), info.clone()
    means[s_idx, k_idx], covs[s_idx, k_idx], linv[s_idx, k_idx], info[s_idx, k_idx] = mu, cov, inv, ok
    return means, covs, linv, info


def _exp_resp(logp: Tensor) -> tuple[Tensor, Tensor]:
    """Responsibilities [b, K, N] and log-sum-exp [b, N] over the K components (stable, clamped exp; loops over K
    because reductions over a short non-inner dim are slow)."""
    top = logp[:, 0]
    for j in range(1, logp.shape[1]):
        top = torch.maximum(top, logp[:, j])
    e = (logp - top[:, None]).clamp_min_(_EXP_FLOOR).exp_()
    s = e[:, 0]
    for j in range(1, logp.shape[1]):
        s = s + e[:, j]
    return e.div_(s[:, None]), top + s.log()


@torch.no_grad()
def fit_gmm(actions: Tensor, n_components: int = 3, max_iter: int = 100, tol: float = 1e-3,
            reg_covar: float = 1e-6, init: str = "kmeans++", n_init: int = 1,
            generator: Optional[torch.Generator] = None, kmeans_iter: int = 5,
            workspace: Optional[GMMWorkspace] = None) -> GMMParams:
    """Fit a K-component full-covariance GMM to each state's samples [B, N, d] by batched EM.

    init: "kmeans++" (sklearn's greedy seeding + up to `kmeans_iter` Lloyd steps, where sklearn's "kmeans" runs
    KMeans to convergence: no systematic difference in the fitted lower bound was measured) or "random" (random
    soft responsibilities). n_init runs are stacked along the batch; the best lower bound per state is kept.
    workspace: a GMMWorkspace whose scratch memory the fit reuses (see there); None allocates afresh.
    generator None means a fixed seed 0, so that the estimate is deterministic and leaves the global RNG alone.
    The per-sample products run in float32 (float64 for float64 actions; see the module's "Precision") on samples
    centred per state and per component (see `_m_step`; float32 moment features, x_i x_j, were tried and moved
    entropies by nats on clipped actions); the parameters are float64. Returns float64 parameters.
    """
    _check(actions, n_components, max_iter, reg_covar, n_init, kmeans_iter, tol)
    if init not in ("kmeans++", "random"):
        raise ValueError(f"init must be 'kmeans++' or 'random', got {init!r}")
    b0, n, d = actions.shape
    dev, f64 = actions.device, torch.float64
    if b0 == 0:  # an empty batch has nothing to fit
        e = functools.partial(torch.zeros, dtype=f64, device=dev)
        return GMMParams(e(0, n_components), e(0, n_components, d), e(0, n_components, d, d), e(0),
                         e(0, dtype=torch.long), e(0, dtype=torch.bool), e(0, n_components))
    # The entropy is shift-invariant; centring keeps the moments accurate. Centred in the input's precision (at
    # least float32), then float32 for the per-sample work of float32 and narrower input (see above: a float64
    # copy of the samples cost 9 ms of page faults at 256 x 200 x 17, docs/benchmarks.md); float64 input is
    # worked on in float64, as sklearn does (float32 products round by about 1e-7 of the variance, which passes
    # reg_covar for samples near a subspace at scales above about 3)
    shift = actions.detach().mean(1, keepdim=True, dtype=f64)
    if not bool(torch.isfinite(shift).all()):  # finite samples whose sum overflows float64
        raise ValueError(f"actions up to {float(actions.detach().abs().amax()):.3g} in magnitude: their per-state "
                         "mean overflows float64; allowed: magnitudes below 1e300")
    work = f64 if actions.dtype == f64 else torch.float32
    wide = torch.promote_types(actions.dtype, torch.float32)
    xw = (actions.detach().to(wide) - shift.to(wide)).to(work)  # the working samples
    spread = float(xw.abs().amax()) if xw.numel() else 0.0
    limit = 1e15 if work == torch.float32 else 1e150
    if not spread < limit:  # squared distances overflow: k-means++ failed in torch.multinomial, random: NaN
        raise ValueError(f"actions lie up to {spread:.3g} from their state's mean; allowed: below {limit:.0e} "
                         f"(their squared distances overflow {str(work).replace('torch.', '')})")
    if n_init > 1:
        xw = xw.repeat(n_init, 1, 1)
    gen = generator if generator is not None else torch.Generator(device=dev).manual_seed(0)
    b, k = xw.shape[0], n_components
    if init == "kmeans++":
        resp = _kmeans_resp(xw, k, gen, kmeans_iter)
    else:
        resp = torch.rand((b, k, n), generator=gen, device=dev, dtype=f64)
        resp = (resp / resp.sum(1, keepdim=True)).to(work)
    xat = _augment(xw)
    numel = b * k * d * n
    buf = xat.new_empty(numel) if workspace is None else workspace.buffer(numel, xat)
    eye = torch.eye(d, dtype=f64, device=dev).expand(b, k, d, d)
    start = (torch.zeros(b, k, dtype=f64, device=dev), torch.zeros(b, k, d, dtype=f64, device=dev),
             reg_covar * eye, reg_covar ** -0.5 * eye)  # the fallback: a component empty at the start gets
    cur = _m_step(xat, resp, reg_covar, start, buf)  # mean 0 and reg_covar I
    out = [t.clone() for t in cur[:3]] + [_log_det(cur[3])]
    lower = torch.full((b,), -math.inf, dtype=f64, device=dev)
    n_iter = torch.zeros(b, dtype=torch.long, device=dev)
    converged = torch.zeros(b, dtype=torch.bool, device=dev)
    act, prev_lb = torch.arange(b, device=dev), lower.clone()  # act: global index of each working row
    for it in range(1, max_iter + 1):
        scratch = buf[:act.numel() * k * d * n]  # the working rows' share of the buffer
        resp, lse = _exp_resp(_log_prob(xat, cur, scratch))
        lb = lse.double().mean(1)
        cur = _m_step(xat, resp, reg_covar, cur, scratch)
        done = (lb - prev_lb).abs() < tol
        fin = torch.ones_like(done) if it == max_iter else done
        if bool(fin.any()):  # finished states are written out and leave the working set
            idx = act[fin]
            for o, t in zip(out, (*cur[:3], _log_det(cur[3]))):
                o[idx] = t[fin]
            lower[idx], n_iter[idx], converged[idx] = lb[fin], it, done[fin]
            run = ~fin
            if not bool(run.any()):
                break
            act, lb, xat = act[run], lb[run], xat[run]
            cur = tuple(t[run] for t in cur)  # type: ignore[assignment]
        prev_lb = lb
    weights, means, covs, log_det = out
    covs = 0.5 * (covs + covs.mT)
    if n_init > 1:  # keep, per state, the run with the highest lower bound (sklearn's rule)
        pick = lower.view(n_init, b0).argmax(0) * b0 + torch.arange(b0, device=dev)
        weights, means, covs, lower, n_iter, converged, log_det = (
            t[pick] for t in (weights, means, covs, lower, n_iter, converged, log_det))
    return GMMParams(weights, means + shift, covs, lower, n_iter, converged, log_det)


def mixture_entropy_formula(weights: Tensor, covs: Tensor, log_det: Optional[Tensor] = None) -> Tensor:
    """The paper's H = -sum_k w_k log w_k + sum_k w_k 0.5 log((2 pi e)^d |Sigma_k|), an upper bound of the mixture
    entropy (exact when the components do not overlap). weights [B, K], covs [B, K, d, d] -> [B] (float64).
    log_det [B, K]: log |Sigma_k| where known (GMMParams.log_det), else computed from covs."""
    w = weights.to(torch.float64)
    d = covs.shape[-1]
    logdet = torch.linalg.slogdet(covs.to(torch.float64))[1] if log_det is None else log_det.to(torch.float64)
    return -torch.special.xlogy(w, w).sum(-1) + (w * 0.5 * (d * (_LOG_2PI + 1.0) + logdet)).sum(-1)


def _mc_entropy(p: GMMParams, n: int, gen: torch.Generator) -> Tensor:
    """-E[log f(a)] over n draws a ~ f of each fitted mixture f (unbiased for its true entropy), in float64, in
    chunks of draws so that the intermediates stay small."""
    w, means, covs = p.weights, p.means, p.covariances
    b, k, d = means.shape
    (chol, linv, _), rows = _factor(covs), torch.arange(b, device=means.device)[:, None]
    total = torch.zeros(b, dtype=means.dtype, device=means.device)
    chunk = max(16, 2 ** 21 // (max(b, 1) * k * d))
    for m in [chunk] * (n // chunk) + ([n % chunk] if n % chunk else []):
        comp = torch.multinomial(w, m, replacement=True, generator=gen)  # [b, m]
        z = torch.randn(b, m, d, 1, generator=gen, device=means.device, dtype=means.dtype)
        a = means[rows, comp] + (chol[rows, comp] @ z)[..., 0]
        total -= torch.logsumexp(_log_prob(_augment(a), (w, means, covs, linv), a.new_empty(b * k * d * m)),
                                 1).sum(-1)
    return total / n


@torch.no_grad()
def gmm_entropy(actions: Tensor, n_components: int = 3, max_iter: int = 100, tol: float = 1e-3,
                reg_covar: float = 1e-6, init: str = "kmeans++", n_init: int = 1,
                generator: Optional[torch.Generator] = None, return_params: bool = False,
                method: str = "formula", mc_samples: int = 4096,
                kmeans_iter: int = 5,
                workspace: Optional[GMMWorkspace] = None) -> Tensor | tuple[Tensor, GMMParams]:
    """Per-state entropy estimate [B] (float32, on the input's device) of the actions [B, N, d] sampled per state.

    method "formula": the paper's upper bound at the fitted GMM; "monte_carlo": -E[log f(a)] of the fitted GMM with
    `mc_samples` draws per state. return_params=True returns (entropy, GMMParams) with float64 parameters.
    workspace: memory reused by the fit (GMMWorkspace; see there), for callers that estimate repeatedly.
    Not differentiable: the fit runs on detached samples (the entropy regulator only reads the estimate). Samples
    spread less than about sqrt(reg_covar) per direction meet its floor, as sklearn's do.
    """
    if method not in ("formula", "monte_carlo"):
        raise ValueError(f"method must be 'formula' or 'monte_carlo', got {method!r}")
    if method == "monte_carlo" and (isinstance(mc_samples, bool) or not isinstance(mc_samples, numbers.Integral)
                                    or mc_samples < 1):  # 0 returned NaN silently, 100.0 failed deep inside
        raise ValueError(f"mc_samples={mc_samples!r}; allowed: an integer >= 1")
    gen = generator if generator is not None else torch.Generator(device=actions.device).manual_seed(0)
    p = fit_gmm(actions, n_components, max_iter, tol, reg_covar, init, n_init, gen, kmeans_iter, workspace)
    if method == "formula":
        h = mixture_entropy_formula(p.weights, p.covariances, p.log_det)
    else:
        h = _mc_entropy(p, mc_samples, gen)
    h = h.to(torch.float32)
    return (h, p) if return_params else h
