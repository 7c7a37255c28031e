"""Batched GMM entropy (gops_dsacd.utils.gmm_entropy) versus DACER's per-state sklearn loop.

256 states x 200 actions x K=3 full-covariance components, action dimensions 6 and 17, actions from a plausible
diffusion policy: per state a mixture of 1 to 3 clipped Gaussians in [-1, 1].
Run: python benchmarks/bench_gmm_entropy.py [--threads 1] [--repeats 5] [--quick] [--max-load 1.5] [--device cuda]
(the 2-core machine is shared: --max-load waits, a minute at a time, for a quiet moment before measuring; the
sklearn loop suffers far more than the batched fit from a loaded machine, which would flatter the ratio)
"""
from __future__ import annotations

import argparse
import datetime
import os
import statistics
import sys
import time
import warnings

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from gops_dsacd.utils.gmm_entropy import GMMWorkspace, gmm_entropy, mixture_entropy_formula  # noqa: E402
from gops_dsacd.utils.cli import positive_int  # noqa: E402
from gops_dsacd.utils.machine import cpu_name as cpu_model  # noqa: E402


def policy_actions(states: int, n: int, d: int, seed: int) -> np.ndarray:
    """Per state 1-3 modes, mean in [-0.7, 0.7], per-dim std in [0.05, 0.35], clipped to the action box."""
    rng = np.random.default_rng(seed)
    out = np.empty((states, n, d))
    for s in range(states):
        m = rng.integers(1, 4)
        mu, sd = rng.uniform(-0.7, 0.7, (m, d)), rng.uniform(0.05, 0.35, (m, d))
        c = rng.choice(m, n, p=rng.dirichlet(np.ones(m) * 2))
        out[s] = np.clip(mu[c] + sd[c] * rng.standard_normal((n, d)), -1.0, 1.0)
    return out.astype(np.float32)  # what a torch policy hands over


def sklearn_loop(x: np.ndarray, k: int) -> tuple[np.ndarray, float]:
    from sklearn.exceptions import ConvergenceWarning
    from sklearn.mixture import GaussianMixture
    h = np.empty(len(x))
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        for s, xs in enumerate(x):  # DACER's way: one fit per state (float64, as DACER passes numpy arrays)
            g = GaussianMixture(k, covariance_type="full", reg_covar=1e-6, random_state=s).fit(xs.astype(np.float64))
            h[s] = mixture_entropy_formula(torch.from_numpy(g.weights_[None]),
                                           torch.from_numpy(g.covariances_[None])).item()
    return h, time.perf_counter() - t0



def main(argv: list[str] | None = None) -> str:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--threads", type=positive_int, default=1, help="torch and BLAS threads for both sides")
    ap.add_argument("--repeats", type=positive_int, default=None,
                    help="repeats of the batched fit (median reported; 5, or 2 with --quick)")
    ap.add_argument("--states", type=positive_int, default=None, help="256, or 64 with --quick")
    ap.add_argument("--samples", type=positive_int, default=200)
    ap.add_argument("--dims", type=positive_int, nargs="+", default=[6, 17])
    ap.add_argument("--quick", action="store_true", help="64 states, 2 repeats (a smoke run, not for the table)")
    ap.add_argument("--max-load", type=float, default=None, help="wait until the 1-min load average is below this")
    ap.add_argument("--max-wait", type=positive_int, default=10, help="minutes to wait at most for --max-load")
    ap.add_argument("--out", default=None, help="also write the report (markdown) to this file")
    ap.add_argument("--device", choices=("cpu", "cuda"), default="cpu",
                    help="where the batched fit runs (the sklearn loop runs on the CPU either way)")
    a = ap.parse_args(argv)
    if a.device == "cuda" and not torch.cuda.is_available():
        raise SystemExit("bench_gmm_entropy: --device cuda but torch.cuda.is_available() is False")
    for _ in range(a.max_wait if a.max_load is not None else 0):
        if os.getloadavg()[0] <= a.max_load:
            break
        print(f"# load {os.getloadavg()[0]:.2f} > {a.max_load}: waiting a minute", flush=True)
        time.sleep(60)
    # --quick sets only what is not given explicitly, as the other benchmark scripts do
    a.states = a.states or (64 if a.quick else 256)
    a.repeats = a.repeats or (2 if a.quick else 5)
    old_threads, limiter = torch.get_num_threads(), None
    torch.set_num_threads(a.threads)
    try:  # the same thread budget for numpy's BLAS and sklearn's OpenMP in the sklearn loop
        from threadpoolctl import threadpool_limits
        limiter = threadpool_limits(a.threads)
    except ImportError:
        pass
    try:
        return _run(a)
    finally:  # leave the caller's thread settings as they were (the test suite imports this)
        torch.set_num_threads(old_threads)
        if limiter is not None:
            limiter.restore_original_limits()


def _run(a: argparse.Namespace) -> str:
    import sklearn
    lines = [f"# date: {datetime.datetime.now().isoformat(timespec='seconds')}; CPU: {cpu_model()}, "
             f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}; torch {torch.__version__}, "
             f"sklearn {sklearn.__version__}, numpy {np.__version__}; threads {a.threads}; batched fit on "
             f"{torch.cuda.get_device_name() if a.device == 'cuda' else 'the CPU'}",
             f"# {a.states} states x {a.samples} samples, K=3 full covariance, reg_covar 1e-6, tol 1e-3",
             "| d | gmm_entropy, fresh memory (ms, median) | with a workspace (ms, median) | sklearn loop (ms) "
             "| speed-up (workspace) | H mean torch | H mean sklearn | diff (rel.*) | EM iters mean/max (torch) |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    print("\n".join(lines), flush=True)
    for d in a.dims:
        x = policy_actions(a.states, a.samples, d, seed=d)
        xt = torch.from_numpy(x).to(a.device)
        sync = torch.cuda.synchronize if a.device == "cuda" else (lambda: None)
        workspace = GMMWorkspace()  # as the entropy regulator keeps one between estimates
        gmm_entropy(xt, workspace=workspace)  # warm-up (allocator, BLAS init, the workspace's memory)
        sync()  # its queued GPU work must not land in the first timed call
        fresh, reused = [], []
        for r in range(a.repeats):  # interleaved, first one then the other, so that machine speed hits both
            for use_workspace in ((False, True) if r % 2 == 0 else (True, False)):
                t0 = time.perf_counter()
                h, p = gmm_entropy(xt, n_components=3, return_params=True,
                                   workspace=workspace if use_workspace else None)
                sync()
                (reused if use_workspace else fresh).append(time.perf_counter() - t0)
        h_sk, t_sk = sklearn_loop(x, 3)
        t = statistics.median(reused)
        ht, hs = h.double().mean().item(), float(h_sk.mean())
        lines.append(f"| {d} | {statistics.median(fresh) * 1e3:.1f} | {t * 1e3:.1f} | {t_sk * 1e3:.0f} | "
                     f"{t_sk / t:.0f}x | {ht:.4f} | {hs:.4f} | "
                     f"{abs(ht - hs) / max(abs(hs), 0.5 * d) * 100:.2f} % | {p.n_iter.double().mean():.1f}/"
                     f"{int(p.n_iter.max())} |")
        print(lines[-1], flush=True)
    lines.append(f"# *relative to max(|H sklearn|, 0.5 d), as in tests/test_gmm_entropy.py; load average after: "
                 f"{os.getloadavg()[0]:.2f}")
    print(lines[-1])
    text = "\n".join(lines) + "\n"
    if a.out:
        with open(a.out, "w") as f:
            f.write(text)
    return text


if __name__ == "__main__":
    main()
