"""A DSAC-D update taken apart, beside DACER and DSAC-T, with its arithmetic throughput.

At HalfCheetah sizes by default (obs 17, act 6, batch 256, 3 x 256 hidden, T = 20 for both chains), on random
batches already on the device, all in one invocation so that rows compare as ratios:
(a) the parts of a DSAC-D update, each timed alone (median of --repeats x --iterations): the target (target policy
    chain at s', one target-DVN chain per twin, the mean estimates; inference mode), the DVN loss (forward and
    backward of both twins), the actor (policy chain, mean Q through the DVN, backward), the mixture entropy
    (entropy_num_samples actions per state and the batched EM; runs every delay_alpha_update updates);
(b) whole `local_update`s per second of DSACD, DACER and DSACT (DSAC-D and DACER amortise the entropy as they
    train: every delay_alpha_update updates; the column "entropy" says what one estimate costs);
(c) floating-point operations of one DSAC-D update (torch.utils.flop_counter: matrix products, forward and
    backward) divided by its time, as a fraction of this machine's matrix-product throughput measured in the same
    run, both for a large square product (the peak) and at the update's own shapes (batch x 256 x 256);
(d) memory of DSAC-D, measured first: its networks and optimizers once built, and the peak one update adds (CUDA
    memory_allocated / max_memory_allocated, or on CPU growths of the peak resident set, VmHWM); then the whole
    process's growth over all of it.
With --compile, DSAC-D and DACER also run with policy_compile_chain = value_compile_chain = value_compile_loss =
True (each diffusion chain, and the DVN loss, one torch.compile graph) beside the eager ones, interleaved in the
same repeats; the first calls, which compile, are timed apart: "first 2 updates" (update 0 estimates the entropy;
a cold inductor cache, e.g. TORCHINDUCTOR_CACHE_DIR set to an empty folder, shows the one-off compilation cost).

    python benchmarks/bench_dsac_d.py [--obs 17 --act 6 --batch 256 --hidden 256,256,256 --steps 20]
        [--iterations 20 --repeats 3] [--threads N] [--device cpu|cuda] [--compile] [--out FILE]
"""
from __future__ import annotations

import argparse
import datetime
import os
import platform
import signal
import statistics
import sys
import threading
import time
from typing import Any, Callable, Sequence

import torch
from torch.utils.flop_counter import FlopCounterMode

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from gops_dsacd.create_pkg.create_alg import create_alg  # noqa: E402
from gops_dsacd.utils.cli import layer_widths, positive_int  # noqa: E402
from gops_dsacd.utils.machine import cpu_name  # noqa: E402


def alg_kwargs(name: str, a: argparse.Namespace, compiled: bool = False,
               policy_dtype: str = "float32") -> dict[str, Any]:
    hidden = [int(h) for h in a.hidden.split(",")]
    kw = dict(algorithm=name, obsv_dim=a.obs, action_dim=a.act, action_type="continu",
              action_high_limit=[1.0] * a.act, action_low_limit=[-1.0] * a.act, enable_cuda=a.device == "cuda",
              value_learning_rate=1e-4, policy_learning_rate=1e-4, alpha_learning_rate=3e-2,
              value_hidden_sizes=hidden, policy_hidden_sizes=hidden, policy_num_steps=a.steps,
              delay_alpha_update=a.alpha_interval)
    if name == "DSACD":
        kw.update(value_num_steps=a.steps, value_hidden_activation="mish", policy_hidden_activation="mish")
    elif name == "DACER":
        kw.update(value_hidden_activation="gelu", policy_hidden_activation="mish")
    else:
        kw.update(value_hidden_activation="gelu", policy_hidden_activation="gelu")
    if compiled:
        kw.update(policy_compile_chain=True, value_compile_chain=name == "DSACD", value_compile_loss=name == "DSACD")
    if name != "DSACT":
        kw.update(policy_matmul_dtype=policy_dtype)
    return kw


def random_batches(a: argparse.Namespace, n: int = 4) -> list[dict[str, torch.Tensor]]:
    g = torch.Generator().manual_seed(0)
    B = a.batch
    return [{k: v.to(a.device) for k, v in {
        "obs": torch.randn(B, a.obs, generator=g), "act": torch.rand(B, a.act, generator=g) * 2 - 1,
        "rew": torch.randn(B, generator=g), "obs2": torch.randn(B, a.obs, generator=g),
        "done": (torch.rand(B, generator=g) < 0.05).float()}.items()} for _ in range(n)]


def sync(device: str) -> None:
    if device == "cuda":
        torch.cuda.synchronize()


def time_it(fn: Callable[[], Any], a: argparse.Namespace, iterations: int | None = None) -> list[float]:
    """Seconds per call, one value per repeat, after one untimed call."""
    n = a.iterations if iterations is None else iterations
    fn()
    out = []
    for _ in range(a.repeats):
        sync(a.device)
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        sync(a.device)
        out.append((time.perf_counter() - t0) / n)
    return out


def part_fns(alg: Any, batch: dict[str, torch.Tensor]) -> dict[str, Callable[[], Any]]:
    """The update's parts as the algorithm runs them (same calls, same order of tensors)."""
    n = alg.networks
    obs, act, rew, obs2, done = alg.batch(batch)
    alpha = n.log_alpha.detach().exp()

    def target() -> Any:
        return alg.compute_target(obs, act, rew, obs2, done, alpha)

    z0, y_mean, _ = target()

    def dvn_loss() -> None:
        n.zero_grad(set_to_none=True)
        alg.critic_loss(obs, act, z0, y_mean).backward()

    def actor() -> None:
        n.zero_grad(set_to_none=True)
        with n.critics_frozen():
            alg.reparameterised_actor_loss(obs)[0].backward()

    def entropy() -> Any:
        with torch.no_grad():
            return n.regulator.estimate_entropy(n.policy, obs, alpha)

    return {"target (inference)": target, "DVN loss, fwd + bwd": dvn_loss, "actor chain, fwd + bwd": actor,
            "mixture entropy (one estimate)": entropy}


def whole_update(alg: Any, batches: list[dict[str, torch.Tensor]], start: int = 1) -> Callable[[], None]:
    it = [start]

    def step() -> None:
        alg.local_update(batches[it[0] % len(batches)], it[0])
        it[0] += 1

    return step


def matmul_throughput(m: int, k: int, n: int, a: argparse.Namespace, seconds: float = 0.5,
                      dtype: torch.dtype = torch.float32) -> float:
    """FLOP/s of an [m, k] x [k, n] product in dtype on the device (2 m k n per product). On a CPU the clock is read
    after every product, so a slow dtype costs one product past `seconds`, not ten: bfloat16 without AVX-512 BF16
    ran at 0.3 GFLOP/s on an AVX2 VM, 59 s for one 2048^3 product."""
    x = torch.randn(m, k, device=a.device, dtype=dtype)
    w = torch.randn(k, n, device=a.device, dtype=dtype)
    torch.mm(x, w)
    per_check = 1
    if a.device == "cuda":  # a GPU syncs per check: enough products per check for about 2 ms of work (a 256^3
        sync(a.device)  # product takes microseconds there, and ten of them were mostly synchronisation)
        while True:
            t = time.perf_counter()
            for _ in range(per_check):
                torch.mm(x, w)
            sync(a.device)
            if time.perf_counter() - t >= 2e-3 or per_check >= 1 << 16:
                break
            per_check *= 2
    sync(a.device)  # before the clock: the untimed first product must not count
    count, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for _ in range(per_check):
            torch.mm(x, w)
        count += per_check
        sync(a.device)
    return 2.0 * m * k * n * count / (time.perf_counter() - t0)


def update_flops(alg: Any, batch: dict[str, torch.Tensor], iteration: int) -> int:
    with FlopCounterMode(display=False) as counter:
        alg.local_update(batch, iteration)
    return int(counter.get_total_flops())


def peak_rss_kib() -> int:
    try:
        with open("/proc/self/status") as f:
            return next(int(line.split()[1]) for line in f if line.startswith("VmHWM"))
    except (OSError, StopIteration):
        return 0


def dsacd_memory_mib(a: argparse.Namespace, batches: list[dict[str, torch.Tensor]]) -> tuple[float, float]:
    """(networks, update) in MiB: what a DSAC-D instance at these sizes holds once built (networks, targets,
    optimizers before their first step), and the peak one update adds on top (updates 1 to 4: two policy steps,
    Adam's state created, no entropy estimate). On a CPU, growths of the peak resident set, which only grows: so this
    runs first in the process, after a tiny instance has paid the libraries' one-off allocations. On CUDA,
    memory_allocated and max_memory_allocated over the same steps."""
    cuda = a.device == "cuda"
    tiny = argparse.Namespace(**{**vars(a), "hidden": "8,8", "batch": 8, "steps": 2})
    warm = create_alg(**alg_kwargs("DSACD", tiny))
    for it, batch in enumerate(random_batches(tiny), 1):
        warm.local_update(batch, it)
    del warm
    sync(a.device)
    used = torch.cuda.memory_allocated if cuda else lambda: peak_rss_kib() * 1024
    m0 = used()
    alg = create_alg(**alg_kwargs("DSACD", a))
    sync(a.device)
    m1 = used()
    if cuda:
        torch.cuda.reset_peak_memory_stats()
    for it in range(1, 5):
        alg.local_update(batches[it % len(batches)], it)
    sync(a.device)
    m2 = torch.cuda.max_memory_allocated() if cuda else used()
    return (m1 - m0) / 2 ** 20, (m2 - m1) / 2 ** 20


def compile_report() -> list[str]:
    """Whether each compiled part ran compiled, or fell back to eager mode (with the error)."""
    from gops_dsacd.apprfunc.diffusion_net import COMPILED_CHAIN
    from gops_dsacd.apprfunc.diffusion_value_net import COMPILED_DVN_LOSS

    out = []
    for name, part in (("reverse chains", COMPILED_CHAIN), ("DVN loss", COMPILED_DVN_LOSS)):
        if part.error is not None:
            out.append(f"{name}: FELL BACK to eager ({part.error[:200]})")
        else:
            out.append(f"{name}: {'compiled' if part.compiled is not None else 'never reached'}")
    return out


def table(header: Sequence[str], rows: list[Sequence[Any]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|",
            *["| " + " | ".join(str(c) for c in r) + " |" for r in rows]]


QUICK = dict(obs=5, act=2, batch=16, hidden="16,16", steps=4, iterations=2, repeats=1, peak_size=256)
FULL = dict(obs=17, act=6, batch=256, hidden="256,256,256", steps=20, iterations=20, repeats=3, peak_size=2048)


def parse(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    n = positive_int
    p.add_argument("--obs", type=n, default=None, help=f"default {FULL['obs']}")
    p.add_argument("--act", type=n, default=None, help=f"default {FULL['act']}")
    p.add_argument("--batch", type=n, default=None, help=f"default {FULL['batch']}")
    p.add_argument("--hidden", type=layer_widths, default=None, help=f"default {FULL['hidden']}")
    p.add_argument("--steps", type=n, default=None, help=f"T of both chains (default {FULL['steps']})")
    p.add_argument("--alpha-interval", type=n, default=10_000,
                   help="delay_alpha_update; larger than the timed updates, so that no entropy estimate falls in "
                        "the timed window or the counted FLOPs")
    p.add_argument("--iterations", type=n, default=None, help=f"default {FULL['iterations']}")
    p.add_argument("--repeats", type=n, default=None, help=f"default {FULL['repeats']}")
    p.add_argument("--threads", type=n, default=None)
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    p.add_argument("--compile", action="store_true", help="also time DSAC-D and DACER with compiled chains")
    p.add_argument("--bf16", action="store_true", help="also time DSAC-D and DACER with policy_matmul_dtype "
                   "bfloat16 (compiled chains with --compile); the DVN stays float32")
    p.add_argument("--out", default=None)
    p.add_argument("--peak-size", "--peak_size", dest="peak_size", type=n, default=None,
                   help=f"side of the square product that measures the peak (default {FULL['peak_size']})")
    p.add_argument("--quick", action="store_true",
                   help="tiny sizes and counts (for tests); options given explicitly keep their values")
    a = p.parse_args(argv)
    for key, value in (QUICK if a.quick else FULL).items():
        if getattr(a, key) is None:
            setattr(a, key, value)
    if a.iterations % 2:  # each timed window starts one past an untimed update: an odd count starts every window on
        # an odd iteration and times fewer policy steps (every 2nd update) than the FLOPs, half of each, assume
        p.error(f"--iterations {a.iterations}: allowed: an even number (policy steps come every 2nd update)")
    last_timed = a.repeats * (a.iterations + 1) + 1  # whole_update runs iterations 1 .. this one
    if a.alpha_interval <= max(last_timed, 3):
        p.error(f"--alpha-interval {a.alpha_interval}: allowed: more than {max(last_timed, 3)}, the last update "
                "iteration that is timed or FLOP-counted here, so that no entropy estimate falls among them")
    return a


def main(argv: Sequence[str] | None = None) -> str:
    argv = sys.argv[1:] if argv is None else list(argv)
    a = parse(argv)
    if a.device == "cuda" and not torch.cuda.is_available():
        raise SystemExit("bench_dsac_d: --device cuda but torch.cuda.is_available() is False")
    if a.threads is not None:
        torch.set_num_threads(a.threads)
    gpu = torch.cuda.get_device_name() if a.device == "cuda" else "none used"
    lines = ["### Machine", "",
             f"- command: `python {' '.join(['benchmarks/bench_dsac_d.py', *argv])}`",
             f"- date: {datetime.datetime.now().astimezone().strftime('%Y-%m-%d %H:%M:%S %Z')}",
             f"- CPU: {cpu_name()}, {os.cpu_count()} cores; GPU: {gpu}; torch {torch.__version__}, threads "
             f"{torch.get_num_threads()}, Python {platform.python_version()}",
             "- load average (1/5/15 min) at start: " + "/".join(f"{x:.2f}" for x in os.getloadavg()),
             f"- sizes: obs {a.obs}, act {a.act}, batch {a.batch}, hidden {a.hidden}, T = {a.steps} (policy and "
             f"DVN), delay_alpha_update {a.alpha_interval}", ""]
    progress: dict[str, Any] = {"stage": "measuring memory", "first_updates": {}}
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _raise_time_limit) if main_thread else None
    try:
        _measure(a, lines, progress)
    except _TimeLimit:  # a device run's time limit: what was measured comes back (compile times above all)
        lines += ["### Incomplete: stopped by SIGTERM (a time limit)", "", f"It stopped while {progress['stage']}.",
                  "First two updates so far (s; the entropy estimate, the compilations): " + (
                      "; ".join(f"{k} {v:.1f}" for k, v in progress["first_updates"].items()) or "none")]
        _emit("\n".join(lines) + "\n", a.out)
        raise SystemExit(124) from None
    finally:
        if main_thread:  # None: a handler set from C, whose default is the closest Python can put back
            signal.signal(signal.SIGTERM, signal.SIG_DFL if previous is None else previous)
    text = "\n".join(lines) + "\n"
    _emit(text, a.out)
    return text


class _TimeLimit(BaseException):  # not an Exception: the compiled chain's fallback catches those (and goes eager)
    pass


def _raise_time_limit(signum: int, frame: Any) -> None:
    raise _TimeLimit()


def _emit(text: str, out: str | None) -> None:
    if out:
        with open(out, "w") as f:
            f.write(text)
    else:
        print(text)


def _measure(a: argparse.Namespace, lines: list[str], progress: dict[str, Any]) -> None:
    """The measurements, appended to `lines`; `progress` says how far they got (for a run a time limit stops)."""
    batches = random_batches(a)
    net_mib, update_mib = dsacd_memory_mib(a, batches)  # first: the CPU's measure only grows
    rss0 = peak_rss_kib()
    if a.device == "cuda":
        torch.cuda.reset_peak_memory_stats()
    variants = [("", False, "float32")] + ([(" (compiled chains)", True, "float32")] if a.compile else [])
    if a.bf16:
        variants.append((" (compiled, bf16 policy)" if a.compile else " (bf16 policy)", a.compile, "bfloat16"))
    algs: dict[str, Any] = {}
    first_updates: dict[str, float] = progress["first_updates"]  # updates 0 (with the entropy estimate) and 1:
    # where compiled chains compile
    fns: dict[str, Callable[[], Any]] = {}
    for suffix, compiled, policy_dtype in variants:
        for name in ("DSACD", "DACER", "DSACT"):
            if name == "DSACT" and suffix:
                continue  # no diffusion chain to compile or to run in bfloat16
            progress["stage"] = f"building {name}{suffix} and running its first two updates"
            torch.manual_seed(0)
            alg = algs[name + suffix] = create_alg(**alg_kwargs(name, a, compiled, policy_dtype))
            sync(a.device)  # create_alg's queued GPU work is not an update's
            t0 = time.perf_counter()
            for iteration in (0, 1):
                alg.local_update(batches[iteration], iteration)
            sync(a.device)  # the clock reads the GPU's work too
            first_updates[name + suffix] = time.perf_counter() - t0
            if name == "DSACD":
                fns.update({label + suffix: fn for label, fn in part_fns(alg, batches[0]).items()})
    hidden = [int(h) for h in a.hidden.split(",")]
    # Interleaved: every repeat times every part, every whole update and the matrix products once, so that a load
    # change on a shared machine moves all of them alike (the medians then compare as ratios)
    timers: dict[str, Callable[[], Any]] = {**fns, **{name: whole_update(alg, batches) for name, alg in algs.items()}}
    counts = {label: (1 if label.startswith("mixture") else a.iterations) for label in timers}
    progress["stage"] = "timing the parts and whole updates"
    for fn in timers.values():  # one untimed call each
        fn()
    sec: dict[str, list[float]] = {label: [] for label in timers}
    flops_s: dict[str, list[float]] = {"peak": [], "at_size": [], "peak_bf16": []}
    for _ in range(a.repeats):
        for label, fn in timers.items():
            sec[label] += time_it(fn, argparse.Namespace(**{**vars(a), "repeats": 1}), counts[label])
        flops_s["peak"].append(matmul_throughput(a.peak_size, a.peak_size, a.peak_size, a, 0.3))
        flops_s["at_size"].append(matmul_throughput(a.batch, hidden[0], hidden[-1], a, 0.3))
        if a.bf16:
            flops_s["peak_bf16"].append(matmul_throughput(a.peak_size, a.peak_size, a.peak_size, a, 0.3,
                                                          torch.bfloat16))
    med = {label: 1e3 * statistics.median(v) for label, v in sec.items()}
    rows = [[label, f"{med[label]:.1f}", f"{1e3 * min(sec[label]):.1f}-{1e3 * max(sec[label]):.1f}"] for label in fns]
    lines += [f"### Parts of one DSAC-D update (ms, median of {a.repeats} interleaved repeats; min-max)", "",
              *table(["part", "ms", "min-max"], rows), ""]
    whole_ms = {name: med[name] for name in algs}
    rows = [[name, f"{whole_ms[name]:.1f}", f"{1e3 / whole_ms[name]:.1f}", f"{whole_ms[name] / whole_ms['DSACD']:.2f}",
             f"{first_updates[name]:.1f}"] for name in algs]
    lines += ["### Whole updates (policy step every 2nd update, entropy every delay_alpha_update, not in the timed "
              "window)", "", *table(["algorithm", "ms/update", "updates/s", "time / eager DSAC-D's",
                                     "first 2 updates, s (entropy estimate; compilations)"], rows), ""]
    flops_policy = update_flops(dsacd := algs["DSACD"], batches[0], 2)  # an update with the policy step
    flops_critic = update_flops(dsacd, batches[1], 3)  # critic only
    flops_mean = 0.5 * (flops_policy + flops_critic)
    peak, at_size = statistics.median(flops_s["peak"]), statistics.median(flops_s["at_size"])
    quantities = [["matrix-product FLOPs, update with policy step", f"{flops_policy / 1e6:.2f} M"],
                  ["matrix-product FLOPs, critic-only update", f"{flops_critic / 1e6:.2f} M"],
                  [f"matmul {a.peak_size} x {a.peak_size} x {a.peak_size} (peak)", f"{peak / 1e9:.1f} GFLOP/s"],
                  [f"matmul {a.batch} x {hidden[0]} x {hidden[-1]} (the update's shape)",
                   f"{at_size / 1e9:.1f} GFLOP/s"]]
    if a.bf16:
        quantities.append([f"matmul {a.peak_size} x {a.peak_size} x {a.peak_size}, bfloat16 (peak)",
                           f"{statistics.median(flops_s['peak_bf16']) / 1e9:.1f} GFLOP/s"])
    for name in algs:
        if name.startswith("DSACD") and "bf16" not in name:  # a bf16 update has no single-dtype peak to divide by
            achieved = flops_mean / (whole_ms[name] / 1e3)
            quantities += [[f"{name}: achieved (mean FLOPs / median update time)", f"{achieved / 1e9:.1f} GFLOP/s"],
                           [f"{name}: fraction of peak", f"{achieved / peak:.3g}"],
                           [f"{name}: fraction of the at-shape throughput", f"{achieved / at_size:.3g}"]]
    lines += ["### Arithmetic throughput of the DSAC-D update", "", *table(["quantity", "value"], quantities), ""]
    how = "CUDA memory_allocated" if a.device == "cuda" else "growth of the peak resident set"
    if a.device == "cuda":
        mem = f"{torch.cuda.max_memory_allocated() / 2 ** 20:.0f} MiB (CUDA max_memory_allocated)"
    else:
        mem = f"{(peak_rss_kib() - rss0) / 1024:.0f} MiB (growth of the process's peak resident set)"
    lines += [f"Memory of DSAC-D at these sizes ({how}): networks, targets and optimizers {net_mib:.0f} MiB; the "
              f"peak of an update (updates 1 to 4, no entropy estimate) {update_mib:.0f} MiB on top of them.", "",
              f"The whole benchmark after that (every instance above, the entropy estimates, the reference "
              f"products): {mem}.", "",
              "Load average (1/5/15 min) at end: " + "/".join(f"{x:.2f}" for x in os.getloadavg())]
    if a.compile:  # a failed torch.compile falls back to eager: the "compiled" rows would then be eager ones
        lines += ["", "Compiled parts: " + "; ".join(compile_report())]


if __name__ == "__main__":
    main()
