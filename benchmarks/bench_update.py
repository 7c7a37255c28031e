"""Speed of the framework core: gradient updates per second and sampler env steps per second.

(a) `alg.local_update` of every algorithm named by --algorithms (any name in ALG_REGISTRY) at batch 256 on random
    batches already on the device, with Hopper-sized (obs 11, act 3) and Humanoid-sized (obs 348, act 17) networks,
    3x256 hidden, gelu; warm-up first, then --repeats timings of --iterations updates each; the median is reported.
(b) `OffSampler.sample` on gym_hopper with vector_env_num 1 and 20 (sample_batch_size = vector_env_num * k), with
    uniform random actions and with a DSAC-T policy acting (networks.act).
Everything is measured in one invocation, so rows compare as ratios. Works unchanged on CUDA (--device cuda).

    python benchmarks/bench_update.py [--algorithms SAC,TD3,DSACT] [--device cpu|cuda] [--threads N] [--out FILE]
"""
from __future__ import annotations

import argparse
import datetime
import os
import platform
import statistics
import sys
import time
from typing import Any, Callable, Sequence

import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from gops_dsacd.create_pkg.create_alg import ALG_REGISTRY, create_alg  # noqa: E402
from gops_dsacd.create_pkg.registry import UnknownNameError  # noqa: E402
from gops_dsacd.trainer.sampler.off_sampler import OffSampler  # noqa: E402
from gops_dsacd.utils.cli import positive_int  # noqa: E402
from gops_dsacd.utils.machine import cpu_name  # noqa: E402

BATCH = 256
HIDDEN = [256, 256, 256]
NETWORKS = {"Hopper": (11, 3), "HalfCheetah": (17, 6), "Humanoid": (348, 17)}  # name -> (obs_dim, action_dim)
DIFFUSION_POLICY_ALGS = ("DACER", "DSACD")
SAMPLER_K = 10  # env steps per env per sample() call
SAMPLER_VECTOR_NUMS = (1, 20)


def alg_kwargs(name: str, obs_dim: int, act_dim: int, device: str) -> dict[str, Any]:
    """Generic kwargs: env sizes, networks and learning rates; func names and the rest default in each algorithm."""
    net = {f"{k}_{key}": v for k in ("value", "policy")
           for key, v in (("hidden_sizes", HIDDEN), ("hidden_activation", "gelu"), ("output_activation", "linear"))}
    if name in DIFFUSION_POLICY_ALGS:  # their policy is a DiffusionNet: the spec's mish body, T = 20
        net["policy_hidden_activation"] = "mish"
        del net["policy_output_activation"]
        # the mixture entropy at update 0 only (in the warm-up): at its default 10 000 it fell silently inside a
        # timed repeat of a long enough call; it is timed on its own (bench_gmm_entropy.py)
        net["delay_alpha_update"] = 10 ** 9
    return dict(algorithm=name, obsv_dim=obs_dim, action_dim=act_dim, action_type="continu",
                action_high_limit=[1.0] * act_dim, action_low_limit=[-1.0] * act_dim, enable_cuda=device == "cuda",
                value_learning_rate=1e-4, policy_learning_rate=1e-4, alpha_learning_rate=3e-4, **net)


def random_batches(obs_dim: int, act_dim: int, device: str, n: int = 8) -> list[dict[str, torch.Tensor]]:
    """A few random replay batches on the device, cycled through (generating them is not timed)."""
    g = torch.Generator().manual_seed(0)
    return [{k: v.to(device) for k, v in {
        "obs": torch.randn(BATCH, obs_dim, generator=g), "act": torch.rand(BATCH, act_dim, generator=g) * 2 - 1,
        "rew": torch.randn(BATCH, generator=g), "obs2": torch.randn(BATCH, obs_dim, generator=g),
        "done": (torch.rand(BATCH, generator=g) < 0.05).float()}.items()} for _ in range(n)]


def timed(fn: Callable[[], None], count: int, device: str) -> float:
    """Seconds for `count` calls of fn (CUDA is synchronised before each timer read)."""
    sync = torch.cuda.synchronize if device == "cuda" else (lambda: None)
    sync()
    t0 = time.perf_counter()
    for _ in range(count):
        fn()
    sync()
    return time.perf_counter() - t0


def bench_updates(name: str, obs_dim: int, act_dim: int, device: str, warmup: int, iterations: int,
                  repeats: int) -> list[float]:
    """Seconds per update, one value per repeat."""
    torch.manual_seed(0)
    alg = create_alg(**alg_kwargs(name, obs_dim, act_dim, device))
    batches = random_batches(obs_dim, act_dim, device)
    it = [0]  # running iteration, so delayed policy steps (TD3, DSAC-T) keep their schedule

    def step() -> None:
        alg.local_update(batches[it[0] % len(batches)], it[0])
        it[0] += 1

    timed(step, warmup, device)
    return [timed(step, iterations, device) / iterations for _ in range(repeats)]


def bench_sampler(vector_env_num: int, policy: Any, device: str, steps: int, repeats: int) -> list[float]:
    """Seconds per env step (all envs counted), one value per repeat; `steps` env steps per repeat."""
    sampler = OffSampler(sample_batch_size=vector_env_num * SAMPLER_K, vector_env_num=vector_env_num, seed=0,
                         env_id="gym_hopper")
    calls = max(1, steps // (vector_env_num * SAMPLER_K))
    run = (lambda: sampler.sample(random_action=True)) if policy is None else \
        (lambda: sampler.sample(policy, device=device))
    try:
        timed(run, max(1, calls // 10), device)  # warm-up
        return [timed(run, calls, device) / (calls * vector_env_num * SAMPLER_K) for _ in range(repeats)]
    finally:
        sampler.close()


def machine_info(device: str, argv: Sequence[str]) -> list[str]:
    cpu = cpu_name()
    gpu = torch.cuda.get_device_name() if device == "cuda" else "none used"
    return [f"- command: `python {' '.join(['benchmarks/bench_update.py', *argv])}`",
            f"- date: {datetime.datetime.now().astimezone().strftime('%Y-%m-%d %H:%M:%S %Z')}",
            f"- CPU: {cpu}, {os.cpu_count()} cores ({len(os.sched_getaffinity(0))} usable); GPU: {gpu}",
            f"- torch {torch.__version__}, threads {torch.get_num_threads()} "
            f"(interop {torch.get_num_interop_threads()}), device {device}, Python {platform.python_version()}",
            "- load average (1/5/15 min) at start: " + "/".join(f"{x:.2f}" for x in os.getloadavg())]


def table(header: Sequence[str], rows: list[Sequence[Any]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|",
            *["| " + " | ".join(str(c) for c in r) + " |" for r in rows]]


QUICK = dict(iterations=2, warmup=1, repeats=1, sampler_steps=40)
FULL = dict(iterations=200, warmup=20, repeats=5, sampler_steps=4000)


def parse(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    n = positive_int
    p.add_argument("--algorithms", default="SAC,TD3,DSACT", help="comma-separated names in ALG_REGISTRY")
    p.add_argument("--iterations", type=n, default=None, help=f"updates per timed repeat ({FULL['iterations']})")
    p.add_argument("--warmup", type=n, default=None, help=f"untimed updates before the repeats ({FULL['warmup']})")
    p.add_argument("--repeats", type=n, default=None, help=f"timed repeats; the median is reported ({FULL['repeats']})")
    p.add_argument("--sampler-steps", type=n, default=None,
                   help=f"env steps per sampler repeat ({FULL['sampler_steps']})")
    p.add_argument("--threads", type=n, default=None, help="torch.set_num_threads (default: torch's default)")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    p.add_argument("--out", default=None, help="write the markdown here (default: stdout)")
    p.add_argument("--quick", action="store_true", help="tiny counts (for tests); options given explicitly keep "
                   "their values")
    args = p.parse_args(argv)
    for key, value in (QUICK if args.quick else FULL).items():
        if getattr(args, key) is None:
            setattr(args, key, value)
    return args


def main(argv: Sequence[str] | None = None) -> str:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parse(argv)
    names = [n.strip() for n in args.algorithms.split(",") if n.strip()]
    try:
        for n in names:
            ALG_REGISTRY.check(n)
    except UnknownNameError as exc:
        raise SystemExit(f"bench_update: {exc}") from None
    if args.device == "cuda" and not torch.cuda.is_available():
        raise SystemExit("bench_update: --device cuda but torch.cuda.is_available() is False")
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    lines = ["### Machine", "", *machine_info(args.device, argv), ""]

    rows: list[list[Any]] = []
    for net, (obs_dim, act_dim) in NETWORKS.items():
        for name in names:
            sec = bench_updates(name, obs_dim, act_dim, args.device, args.warmup, args.iterations, args.repeats)
            med = statistics.median(sec)
            rows.append([name, f"{net} ({obs_dim}/{act_dim})", f"{1e3 * med:.2f}",
                         f"{1e3 * min(sec):.2f}-{1e3 * max(sec):.2f}", f"{1 / med:.1f}"])
            print(f"update {name} {net}: {1e3 * med:.2f} ms", file=sys.stderr)
    lines += [f"### Updates (batch {BATCH}, 3x256 gelu, {args.iterations} updates x {args.repeats} repeats, "
              f"median; {args.warmup} warm-up)", "",
              *table(["algorithm", "network (obs/act)", "ms/update", "min-max ms", "updates/s"], rows), ""]

    torch.manual_seed(0)
    obs_dim, act_dim = NETWORKS["Hopper"]
    policy = create_alg(**alg_kwargs("DSACT", obs_dim, act_dim, args.device)).networks  # DSAC-T acting
    rows = []
    for vec in SAMPLER_VECTOR_NUMS:
        for label, pol in (("random", None), ("DSAC-T policy", policy)):
            sec = bench_sampler(vec, pol, args.device, args.sampler_steps, args.repeats)
            med = statistics.median(sec)
            rows.append([vec, vec * SAMPLER_K, label, f"{1e6 * med:.1f}", f"{1 / med:.0f}"])
            print(f"sampler {vec} {label}: {1 / med:.0f} steps/s", file=sys.stderr)
    lines += [f"### Sampler (gym_hopper, OffSampler, sync vector env, {args.sampler_steps} env steps (at least one "
              f"sample() call, vector_env_num x {SAMPLER_K}) x {args.repeats} repeats, median)", "",
              *table(["vector_env_num", "sample_batch_size", "actions", "us/env step", "env steps/s"], rows), ""]

    lines.append("Load average (1/5/15 min) at end: " + "/".join(f"{x:.2f}" for x in os.getloadavg()))
    text = "\n".join(lines) + "\n"
    if args.out:
        with open(args.out, "w") as f:
            f.write(text)
    else:
        print(text)
    return text


if __name__ == "__main__":
    main()
