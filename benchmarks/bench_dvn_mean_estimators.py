"""Mean-Q estimators of DiffusionValueNet: error against the true conditional mean, and cost at batch 256.

    python benchmarks/bench_dvn_mean_estimators.py [--steps 3000] [--hidden 256] [--threads 1] [--max-wait 10]

Synthetic law (HalfCheetah-sized input, obs 17 / act 6, s and a uniform on [-1, 1]), in reward units:
    Z | s, a = 800 s_0 + (2000 with probability p(a_0), else 5000) + N(0, 100^2),  p(a_0) = 0.5 + 0.3 tanh(2 a_0)
so E[Z | s, a] = 5000 + 800 s_0 - 3000 p(a_0) and dE/da_0 = -1800 / cosh(2 a_0)^2 (what the actor follows).
Two DVNs (T = 20, VP, mish body of 3 x hidden, running normalisation) are trained with Adam on fresh batches of 256:
one plain, one with the auxiliary mean head (mean_estimator="mean_head"; the other estimators are timed on both).

Columns: bias and RMSE of the estimate against the true conditional mean over P random (s, a) pairs; RMSE against
the model's own mean (sample_mean with M = --ref-samples, whose own Monte-Carlo error is listed in the header); RMSE
of dQ/da_0 against the true derivative; median wall ms of the estimate at batch 256 (forward under no_grad, and
forward + backward w.r.t. the action with parameters frozen, as in an actor step). One thread by default.
"""
from __future__ import annotations

import argparse
import datetime
import math
import os
import platform
import statistics
import sys
import time
from typing import Callable

import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from gops_dsacd.apprfunc.diffusion_value_net import DiffusionValueNet  # noqa: E402
from gops_dsacd.utils.machine import cpu_name, wait_for_quiet  # noqa: E402

OBS, ACT, BATCH = 17, 6, 256




def p_low(a0: torch.Tensor) -> torch.Tensor:
    return 0.5 + 0.3 * torch.tanh(2 * a0)


def true_mean(s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    return 5000 + 800 * s[:, 0] - 3000 * p_low(a[:, 0])


def true_dmean_da0(a: torch.Tensor) -> torch.Tensor:
    return -1800 / torch.cosh(2 * a[:, 0]) ** 2


def draw(n: int, g: torch.Generator) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    s = torch.rand(n, OBS, generator=g) * 2 - 1
    a = torch.rand(n, ACT, generator=g) * 2 - 1
    low = torch.rand(n, generator=g) < p_low(a[:, 0])
    z = 800 * s[:, 0] + torch.where(low, 2000.0, 5000.0) + 100 * torch.randn(n, generator=g)
    return s, a, z


def train(net: DiffusionValueNet, steps: int, lr: float, g: torch.Generator) -> float:
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.MultiStepLR(opt, [int(0.7 * steps)], 0.1)
    t0 = time.perf_counter()
    for _ in range(steps):
        s, a, z = draw(BATCH, g)
        loss = net.loss(s, a, z, generator=g)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
    return time.perf_counter() - t0


def timeit(fn: Callable[[], object], repeats: int, warmup: int = 3) -> float:
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(ts)


def main(argv: list[str] | None = None) -> str:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=3000, help="Adam steps per DVN")
    ap.add_argument("--lr", type=float, default=1e-3, help="Adam rate (x0.1 after 70 %% of the steps)")
    ap.add_argument("--hidden", type=int, default=256)
    ap.add_argument("--pairs", type=int, default=512, help="(s, a) pairs for the errors")
    ap.add_argument("--ref-samples", type=int, default=256, help="samples per pair for the model-mean reference")
    ap.add_argument("--repeats", type=int, default=10, help="timing repeats (median)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--max-wait", type=int, default=10, help="minutes to wait for load <= 1.5")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    lines = [f"date: {datetime.datetime.now().isoformat(timespec='seconds')}; CPU: {cpu_name()}, "
             f"{os.cpu_count()} cores, {torch.get_num_threads()} thread(s); python {platform.python_version()}, "
             f"torch {torch.__version__}"]
    wait_for_quiet(1.5, args.max_wait)
    lines.append(f"load at start {os.getloadavg()[0]:.2f}")
    torch.manual_seed(args.seed)
    g = torch.Generator().manual_seed(args.seed)
    H = (args.hidden,) * 3
    nets = {"plain": DiffusionValueNet(OBS, ACT, H, mean_estimator="sample_mean"),
            "head": DiffusionValueNet(OBS, ACT, H, mean_estimator="mean_head")}
    for name, net in nets.items():
        secs = train(net, args.steps, args.lr, g)
        st = net.statistics()
        lines.append(f"DVN {name}: 3 x {args.hidden} mish, T = 20, {args.steps} Adam steps (lr {args.lr}) in "
                     f"{secs:.0f} s; running z_mean {st['z_mean']:.0f}, z_std {st['z_std']:.0f} "
                     f"(targets: 3500, {math.sqrt(0.5 * 0.5 * 3000 ** 2 + 0.0 + 100 ** 2 + 800 ** 2 / 3):.0f})")
        net.requires_grad_(False)

    s, a, _ = draw(args.pairs, g)
    truth, dtruth = true_mean(s, a), true_dmean_da0(a)
    ref = {}
    with torch.inference_mode():
        for name, net in nets.items():
            ref[name] = torch.cat([net.mean_q(s[i:i + 32], a[i:i + 32], "sample_mean", n=args.ref_samples)
                                   for i in range(0, args.pairs, 32)])
    spread = 1375.0  # std of Z | s, a at p = 0.5: sqrt(0.25 * 3000^2 + 100^2)
    lines.append(f"P = {args.pairs} pairs; model-mean reference = sample_mean with M = {args.ref_samples} "
                 f"(its own MC error ~ {spread / math.sqrt(args.ref_samples):.0f}); true-mean RMS spread over pairs "
                 f"{(truth - truth.mean()).pow(2).mean().sqrt():.0f}, RMS of dE/da_0 {dtruth.pow(2).mean().sqrt():.0f}")

    rows = [  # label, net, mean_q kwargs
        ("sample_mean M=1", "plain", dict(estimator="sample_mean", n=1)),
        ("sample_mean M=8", "plain", dict(estimator="sample_mean", n=8)),
        ("sample_mean M=16", "plain", dict(estimator="sample_mean", n=16)),
        ("x0_one_step (z_T = 0)", "plain", dict(estimator="x0_one_step")),
        ("x0_one_step, 8 quantile starts", "plain", dict(estimator="x0_one_step", n=8)),
        ("x0_one_step (z_T ~ N(0, 1))", "plain", None),
        ("ddim_few_step k=2 (z_T = 0)", "plain", dict(estimator="ddim_few_step", ddim_steps=2, n=1)),
        ("ddim_few_step k=4 (z_T = 0)", "plain", dict(estimator="ddim_few_step", ddim_steps=4, n=1)),
        ("ddim_few_step k=20 (z_T = 0)", "plain", dict(estimator="ddim_few_step", ddim_steps=20, n=1)),
        ("ddim_few_step k=4, 8 quantile starts", "plain", dict(estimator="ddim_few_step", ddim_steps=4, n=8)),
        ("sample_mean M=8 (head net)", "head", dict(estimator="sample_mean", n=8)),
        ("x0_one_step (head net)", "head", dict(estimator="x0_one_step")),
        ("ddim_few_step k=4, 8 starts (head net)", "head", dict(estimator="ddim_few_step", ddim_steps=4, n=8)),
        ("mean_head (head net)", "head", dict(estimator="mean_head")),
    ]
    out = ["| estimator | bias | RMSE vs truth | RMSE vs model mean | RMSE dQ/da_0 | ms fwd | ms fwd+bwd |",
           "|---|---|---|---|---|---|---|"]
    tb_s, tb_a, _ = draw(BATCH, g)
    for label, key, kw in rows:
        net = nets[key]

        def est(s_: torch.Tensor, a_: torch.Tensor) -> torch.Tensor:
            if kw is None:  # one eps call at t = T from a random z_T
                cond = torch.cat((s_, a_), -1)
                return net.denormalise(net._ddim(cond, torch.randn(cond.shape[0], 1, generator=g), 1))
            return net.mean_q(s_, a_, generator=g, **kw)

        a_req = a.clone().requires_grad_(True)
        q = torch.cat([est(s[i:i + 128], a_req[i:i + 128]) for i in range(0, args.pairs, 128)])
        (grad,) = torch.autograd.grad(q.sum(), a_req)
        q = q.detach()
        err = q - truth
        gerr = (grad[:, 0] - dtruth).pow(2).mean().sqrt()
        with torch.no_grad():
            fwd = timeit(lambda: est(tb_s, tb_a), args.repeats)
        a_t = tb_a.clone().requires_grad_(True)
        bwd = timeit(lambda: torch.autograd.grad(est(tb_s, a_t).sum(), a_t), args.repeats)
        out.append(f"| {label} | {err.mean():+.0f} | {err.pow(2).mean().sqrt():.0f} | "
                   f"{(q - ref[key]).pow(2).mean().sqrt():.0f} | {gerr:.0f} | {fwd:.2f} | {bwd:.2f} |")
        print(out[-1], flush=True)
    lines.append(f"load at end {os.getloadavg()[0]:.2f}")
    text = "\n".join([*(f"- {line}" for line in lines), "", *out]) + "\n"
    print(text)
    return text


if __name__ == "__main__":
    main()
