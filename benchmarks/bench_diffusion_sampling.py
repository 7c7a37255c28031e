"""Time DiffusionNet acting (T=20, 3 x 256 mish, obs 17, act 6) at batch 1 and 256, eager mode.

    python benchmarks/bench_diffusion_sampling.py [--threads 1] [--max-wait 10] [--repeats 500]

Rows: "naive" is the textbook chain (cat(obs, a_t, emb) and the nn.Sequential with PyTorch's mish at every step);
"DiffusionNet" is the shipped path (first layer split with the obs and time parts hoisted out of the loop,
functional layers, vectorised mish for large tensors, per-step scalars precomputed). "train" rows time one
reparameterised sample plus backward, the policy's share of an actor update. Medians of many repeats.
torch.compile (inductor, CPU) was tried for acting and was slower than this eager path at both batch sizes, so it is
not timed here (training chains of >= 64 rows compile with compile_chain: bench_dsac_d.py --compile).
"""
from __future__ import annotations

import argparse
import datetime
import os
import platform
import statistics
import sys
import time
from typing import Callable

import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from gops_dsacd.apprfunc.diffusion_net import DiffusionNet  # noqa: E402
from gops_dsacd.utils.machine import cpu_name, wait_for_quiet  # noqa: E402

OBS, ACT, HIDDEN, T = 17, 6, (256, 256, 256), 20




def timeit(fn: Callable[[], object], repeats: int, warmup: int = 10) -> tuple[float, float, float, float]:
    """(median, p10, p90 of wall time, median of process CPU time) in milliseconds. CPU time is the steadier
    figure when others load the machine (one thread: it equals wall time on an idle machine)."""
    for _ in range(warmup):
        fn()
    ts, cs = [], []
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        fn()
        ts.append((time.perf_counter() - t0) * 1e3)
        cs.append((time.process_time() - c0) * 1e3)
    q = statistics.quantiles(ts, n=10)
    return statistics.median(ts), q[0], q[-1], statistics.median(cs)


def naive_sample(net: DiffusionNet, obs: torch.Tensor) -> torch.Tensor:
    """The reference chain: the per-sample eps (cat + modules + nn.Mish) at every step, same schedule."""
    e = net.eps_net

    def eps_fn(a_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        emb = e.time_emb(t).expand(a_t.shape[0], -1)
        return e.rest(e.first_act(e.first(torch.cat((obs, a_t, emb), dim=-1))))

    return net.schedule.p_sample_loop(eps_fn, (obs.shape[0], ACT), clip=(-1.0, 1.0))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--max-wait", type=int, default=10, help="minutes to wait for load <= 1.5")
    ap.add_argument("--repeats", type=int, default=500)
    args = ap.parse_args()
    if args.repeats < 2:  # the quantiles need two
        ap.error(f"--repeats {args.repeats}: allowed: an integer >= 2")
    torch.set_num_threads(args.threads)
    print(f"# {datetime.datetime.now().isoformat(timespec='seconds')}  {platform.node()}  {cpu_name()}  "
          f"{os.cpu_count()} cores  python {platform.python_version()}  torch {torch.__version__}  "
          f"threads {torch.get_num_threads()}")
    wait_for_quiet(1.5, args.max_wait)
    print(f"# load at start {os.getloadavg()[0]:.2f}")
    torch.manual_seed(0)
    net = DiffusionNet(OBS, ACT, HIDDEN, "mish", num_steps=T)
    rows = []
    for B in (1, 256):
        obs = torch.randn(B, OBS)
        reps = args.repeats if B == 1 else max(args.repeats // 10, 20)
        with torch.inference_mode():
            rows.append((f"naive act B={B}", timeit(lambda: naive_sample(net, obs), reps)))
        rows.append((f"DiffusionNet.act B={B}", timeit(lambda: net.act(obs), reps)))
        rows.append((f"DiffusionNet.act B={B} deterministic", timeit(lambda: net.act(obs, deterministic=True), reps)))
    obs = torch.randn(256, OBS)
    rows.append(("naive train B=256 (sample+backward)", timeit(lambda: naive_sample(net, obs).sum().backward(), 20)))
    rows.append(("DiffusionNet train B=256 (sample+backward)", timeit(lambda: net.sample(obs).sum().backward(), 20)))
    print(f"{'':44s} {'wall median':>12s} {'p10':>8s} {'p90':>8s} {'CPU median':>11s}  (ms)")
    for name, (med, p10, p90, cpu) in rows:
        print(f"{name:44s} {med:12.3f} {p10:8.3f} {p90:8.3f} {cpu:11.3f}")
    print(f"# load at end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
