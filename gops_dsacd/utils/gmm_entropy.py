"""Per-state entropy of a sampled action distribution via a Gaussian mixture (spec section 2, the paper's GMM part).

DACER fits scikit-learn's GaussianMixture state by state (seconds per estimate). Here one EM runs over all states at
once in torch, following sklearn's algorithm (k-means init, full covariances with reg_covar on the diagonal, stop on
the change of the mean log-likelihood), so that sklearn stays the reference in tests.

Speed: each EM step is one batched matrix product against per-sample features phi(x) = [x_i x_j (i <= j), x, 1],
built once and stored [F, N] per state: E-step theta(w, mu, Sigma) @ phi^T gives all log-densities, M-step
resp @ phi all sufficient statistics.
No [batch, N, K, d] tensor is formed in the loop, and converged states leave the working set. All float64.
"""
from __future__ import annotations

import math
from typing import NamedTuple, Optional

import torch
from torch import Tensor

_LOG_2PI = math.log(2.0 * math.pi)
_EXP_FLOOR = -50.0  # lower log-responsibilities are clamped: denormals make exp and gemm ~100x slower
_BLOCK_BYTES = 16 * 2 ** 20  # features per tensor: bigger ones are mmapped afresh each call (costly page faults)
_COMPACT_AT = 0.9  # compact the working set once this share of its rows or fewer is still running
_Params = tuple[Tensor, Tensor, Tensor, Tensor]  # weights [b,K], means [b,K,d], covs [b,K,d,d], chol(covs)


class GMMParams(NamedTuple):
    weights: Tensor  # [B, K]
    means: Tensor  # [B, K, d]
    covariances: Tensor  # [B, K, d, d]
    lower_bound: Tensor  # [B] mean log-likelihood at the last E-step (sklearn's lower_bound_)
    n_iter: Tensor  # [B] EM iterations run per state
    converged: Tensor  # [B] bool


def _check(actions: Tensor, n_components: int) -> None:
    if actions.dim() != 3:
        raise ValueError(f"actions must be [batch, n_samples, dim], got shape {tuple(actions.shape)}")
    b, n, _ = actions.shape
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
    """Memory for the per-sample features of `fit_gmm`, kept from one fit to the next.

    Features written to fresh memory are page-faulted in on every fit: at d = 17 that was about a sixth of a fit's
    time. A caller that estimates entropies again and again (the entropy regulator) keeps one workspace and passes
    it. It holds the largest feature set seen so far (about 70 MB for 256 states x 200 samples at d = 17) until it
    is dropped. One fit at a time: not for two threads at once.
    """

    def __init__(self) -> None:
        self._blocks: list[Tensor] = []

    def block(self, i: int, numel: int, like: Tensor) -> Tensor:
        """Flat storage of at least `numel` elements of like's dtype and device for block i."""
        while len(self._blocks) <= i:
            self._blocks.append(like.new_empty(0))
        blk = self._blocks[i]
        if blk.numel() < numel or blk.dtype != like.dtype or blk.device != like.device:
            blk = self._blocks[i] = like.new_empty(max(numel, _BLOCK_BYTES // like.element_size()))
        return blk[:numel]

    @property
    def nbytes(self) -> int:
        return sum(b.numel() * b.element_size() for b in self._blocks)


class _Features:
    """phi(x) = [x_i x_j for i <= j (row-major), x, 1] for each state, stored as [F, N] per state in blocks of
    whole states, with in-place compaction (no reallocation) when states converge."""

    def __init__(self, x: Tensor, workspace: Optional[GMMWorkspace] = None) -> None:
        b, n, d = x.shape
        iu = torch.triu_indices(d, d, device=x.device)
        self.d, self.m, self.f = d, iu.shape[1], iu.shape[1] + d + 1
        self.coef = torch.where(iu[0] == iu[1], 1.0, 2.0).to(device=x.device, dtype=torch.float64)
        full = torch.empty(d, d, dtype=torch.long, device=x.device)
        full[iu[0], iu[1]] = full[iu[1], iu[0]] = torch.arange(self.m, device=x.device)
        self.flat, self.full = iu[0] * d + iu[1], full.flatten()  # triangle <-> flat d*d
        self.eye = torch.eye(d, dtype=torch.float64, device=x.device)
        self.rows = max(1, _BLOCK_BYTES // (n * self.f * x.element_size()))
        starts = range(0, max(b, 1), self.rows)
        self.blocks = [self._build(x[a:a + self.rows], None if workspace is None else workspace.block(
            i, x[a:a + self.rows].shape[0] * n * self.f, x)) for i, a in enumerate(starts)]
        self.b = b

    def _build(self, x: Tensor, storage: Optional[Tensor]) -> Tensor:
        # stored transposed, [rows, F, N]: each feature is one contiguous run over the samples, so the products
        # below write whole rows (3 to 5 times faster to build than [rows, N, F], measured at d = 17)
        shape = (x.shape[0], self.f, x.shape[1])
        phi = torch.empty(shape, dtype=x.dtype, device=x.device) if storage is None else storage.view(shape)
        xt = x.mT
        j = 0
        for i in range(self.d):
            torch.mul(xt[:, i:i + 1], xt[:, i:], out=phi[:, j:j + self.d - i])
            j += self.d - i
        phi[:, j:j + self.d], phi[:, -1] = xt, 1.0
        return phi

    def _apply(self, a: Tensor, out: Tensor, transpose: bool) -> Tensor:
        """a @ phi^T per state ([b, K, F] -> [b, K, N]; transpose) or a @ phi ([b, K, N] -> [b, K, F])."""
        for c, blk in enumerate(self.blocks):
            lo, hi = c * self.rows, min((c + 1) * self.rows, self.b)
            if lo >= hi:
                break
            torch.bmm(a[lo:hi], blk[: hi - lo] if transpose else blk[: hi - lo].mT, out=out[lo:hi])
        return out

    def log_prob(self, p: _Params) -> Tensor:
        """log(w_k N(x_n | mu_k, Sigma_k)) as [b, K, N]: theta @ phi^T with the quadratic form's coefficients."""
        weights, means, _, chol = p
        linv = torch.linalg.solve_triangular(chol, self.eye.expand_as(chol), upper=False)
        prec = linv.mT @ linv
        pm = (prec @ means[..., None])[..., 0]
        quad = prec.flatten(-2)[..., self.flat] * self.coef  # coefficient of x_i x_j: off-diagonal pairs twice
        logdet = 2.0 * chol.diagonal(dim1=-2, dim2=-1).log().sum(-1)
        const = weights.log() - 0.5 * (self.d * _LOG_2PI + logdet + (pm * means).sum(-1))
        theta = torch.cat([-0.5 * quad, pm, const[..., None]], -1)  # [b, K, F]
        n = self.blocks[0].shape[2]
        return self._apply(theta, theta.new_empty(self.b, theta.shape[1], n), transpose=True)

    def m_step(self, resp: Tensor, reg: float, prev: _Params) -> _Params:
        """sklearn's M-step from the sufficient statistics resp @ phi (resp [b, K, N])."""
        b, k, n = resp.shape
        t = self._apply(resp, resp.new_empty(b, k, self.f), transpose=False)
        nk = t[..., -1] + 10.0 * torch.finfo(torch.float64).eps  # sklearn's floor: an empty component stays
        means = t[..., self.m:self.m + self.d] / nk[..., None]
        # moment form of the covariance: accurate in float64 because the data are centred per state
        covs = t[..., self.full].view(b, k, self.d, self.d) / nk[..., None, None] - means[..., :, None] * means[
            ..., None, :] + reg * self.eye
        chol, info = torch.linalg.cholesky_ex(covs)
        keep = (info > 0) | (nk < 1e-8)
        if bool(keep.any()):  # a component that emptied out or lost definiteness keeps its previous mean and cov
            means = torch.where(keep[..., None], prev[1], means)
            covs = torch.where(keep[..., None, None], prev[2], covs)
            chol = torch.where(keep[..., None, None], prev[3], chol)
        return nk / n, means, covs, chol

    def compact(self, live: Tensor) -> Tensor:
        """Drop the rows not in `live` by moving live rows from the tail into the holes; returns the new order."""
        order = torch.arange(self.b, device=live.device)
        m = int(live.sum())
        holes, tail = order[:m][~live[:m]].tolist(), order[m:][live[m:]].tolist()
        for dst, src in zip(holes, tail):
            self.blocks[dst // self.rows][dst % self.rows].copy_(self.blocks[src // self.rows][src % self.rows])
            order[dst] = src
        self.b = m
        return order[:m]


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

    init: "kmeans++" (seeding + up to `kmeans_iter` Lloyd steps, like sklearn's "kmeans") or "random" (random
    soft responsibilities). n_init runs are stacked along the batch; the best lower bound per state is kept.
    workspace: a GMMWorkspace whose memory the features reuse (see there); None allocates afresh.
    generator None means a fixed seed 0, so that the estimate is deterministic and leaves the global RNG alone.
    EM runs in float64 (float32 features were tried: with clipped actions many samples sit exactly on the bound,
    and the cancellation in the quadratic forms then moved entropies by nats); only the k-means labels use float32.
    Returns float64 parameters.
    """
    _check(actions, n_components)
    if init not in ("kmeans++", "random"):
        raise ValueError(f"init must be 'kmeans++' or 'random', got {init!r}")
    b0, _, d = actions.shape
    x = actions.detach().to(torch.float64)
    if b0 == 0:  # an empty batch has nothing to fit
        e = x.new_zeros
        return GMMParams(e(0, n_components), e(0, n_components, d), e(0, n_components, d, d), e(0),
                         e(0, dtype=torch.long), e(0, dtype=torch.bool))
    shift = x.mean(1, keepdim=True)
    x = (x - shift).repeat(n_init, 1, 1)  # the entropy is shift-invariant; centring keeps the moments accurate
    gen = generator if generator is not None else torch.Generator(device=x.device).manual_seed(0)
    if init == "kmeans++":
        # float32 is enough to pick initial labels and halves the cost of the Lloyd steps
        resp = _kmeans_resp(x.float(), n_components, gen, kmeans_iter).double()
    else:
        resp = torch.rand((x.shape[0], n_components, x.shape[1]), generator=gen, device=x.device, dtype=x.dtype)
        resp = resp / resp.sum(1, keepdim=True)
    phi = _Features(x, workspace)
    eye = phi.eye.expand(x.shape[0], n_components, d, d)  # fallback at the start: mean 0, covariance reg_covar * I
    cur = phi.m_step(resp, reg_covar, (x.new_zeros(eye.shape[:2]), x.new_zeros(eye.shape[:3]), reg_covar * eye,
                                       reg_covar ** 0.5 * eye))
    out, bt = [t.clone() for t in cur[:3]], x.shape[0]
    lower = torch.full((bt,), -math.inf, dtype=torch.float64, device=x.device)
    n_iter = torch.zeros(bt, dtype=torch.long, device=x.device)
    converged = torch.zeros(bt, dtype=torch.bool, device=x.device)
    act, prev_lb = torch.arange(bt, device=x.device), lower.clone()  # act: global index of each working row
    live = torch.ones(bt, dtype=torch.bool, device=x.device)  # working rows not finished yet
    for it in range(1, max_iter + 1):
        resp, lse = _exp_resp(phi.log_prob(cur))
        lb = lse.mean(1)
        cur = phi.m_step(resp, reg_covar, cur)
        done = (lb - prev_lb).abs() < tol
        fin = live if it == max_iter else live & done
        if bool(fin.any()):  # finished states are written out once and never read back from the working set
            idx = act[fin]
            for o, t in zip(out, cur):
                o[idx] = t[fin]
            lower[idx], n_iter[idx], converged[idx] = lb[fin], it, done[fin]
            live = live & ~fin
            n_live = int(live.sum())
            if n_live == 0:
                break
            if n_live <= _COMPACT_AT * live.numel():  # compaction: later iterations only touch the states still running
                order = phi.compact(live)
                act, lb, live = act[order], lb[order], live[order]
                cur = tuple(t[order] for t in cur)  # type: ignore[assignment]
        prev_lb = lb
    weights, means, covs = out
    if n_init > 1:  # keep, per state, the run with the highest lower bound (sklearn's rule)
        pick = lower.view(n_init, b0).argmax(0) * b0 + torch.arange(b0, device=x.device)
        weights, means, covs, lower, n_iter, converged = (t[pick] for t in
                                                          (weights, means, covs, lower, n_iter, converged))
    return GMMParams(weights, means + shift, covs, lower, n_iter, converged)


def mixture_entropy_formula(weights: Tensor, covs: Tensor) -> Tensor:
    """The paper's H = -sum_k w_k log w_k + sum_k w_k 0.5 log((2 pi e)^d |Sigma_k|), an upper bound of the mixture
    entropy (exact when the components do not overlap). weights [B, K], covs [B, K, d, d] -> [B] (float64)."""
    w = weights.to(torch.float64)
    d = covs.shape[-1]
    logdet = torch.linalg.slogdet(covs.to(torch.float64))[1]
    return -torch.special.xlogy(w, w).sum(-1) + (w * 0.5 * (d * (_LOG_2PI + 1.0) + logdet)).sum(-1)


def _mc_entropy(p: GMMParams, n: int, gen: torch.Generator) -> Tensor:
    """-E[log f(a)] over n draws a ~ f of each fitted mixture f (unbiased for its true entropy), in chunks of
    draws so that the features stay small."""
    w, means, covs = p.weights, p.means, p.covariances
    b, k, d = means.shape
    chol, rows = torch.linalg.cholesky(covs), torch.arange(b, device=means.device)[:, None]
    total = torch.zeros(b, dtype=means.dtype, device=means.device)
    chunk = max(16, 2 ** 21 // (max(b, 1) * (d * (d + 1) // 2 + d + 1)))
    for m in [chunk] * (n // chunk) + ([n % chunk] if n % chunk else []):
        comp = torch.multinomial(w, m, replacement=True, generator=gen)  # [b, m]
        z = torch.randn(b, m, d, 1, generator=gen, device=means.device, dtype=means.dtype)
        a = means[rows, comp] + (chol[rows, comp] @ z)[..., 0]
        total -= torch.logsumexp(_Features(a).log_prob((w, means, covs, chol)), 1).sum(-1)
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
    """
    if method not in ("formula", "monte_carlo"):
        raise ValueError(f"method must be 'formula' or 'monte_carlo', got {method!r}")
    gen = generator if generator is not None else torch.Generator(device=actions.device).manual_seed(0)
    p = fit_gmm(actions, n_components, max_iter, tol, reg_covar, init, n_init, gen, kmeans_iter, workspace)
    h = mixture_entropy_formula(p.weights, p.covariances) if method == "formula" else _mc_entropy(p, mc_samples, gen)
    h = h.to(torch.float32)
    return (h, p) if return_params else h
