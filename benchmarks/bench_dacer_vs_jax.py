"""Our DACER update against a JAX DACER update (benchmarks/jax_dacer_peer.py), timed in the same run.

The DACER issue's goal is an update at least 3 times faster than the official JAX DACER's at HalfCheetah sizes
(obs 17, act 6, batch 256, 3 x 256, T = 20). The official figure (120 to 150 ms) was timed on another run of the VM;
this script times the peer and ours in one invocation, so the goal is read as a ratio. Each configuration lives in
its own worker process (one thread pool per process: torch's OpenMP threads and XLA's would otherwise compete),
built and warmed up (jit or torch.compile) first; then, for --repeats rounds, each worker in turn runs --iterations
updates on random batches already in memory while the others wait. Reported: the median time per update of each,
and per round the peer's time divided by ours (a round takes seconds, so the VM's drift cancels in it).

Configurations (--rows): jax (the peer), eager / compiled (our DACER, eager or with compiled chains, its default
delay_update 2: the policy's chain and backward pass every second update), compiled_delay1 (delay_update 1: the
policy's gradient every update, as the peer computes it every update and applies it every second one),
dsacd_compiled (our DSAC-D at the same sizes, compiled chains and DVN loss: the DSAC-D issue asks for an update
faster than the JAX DACER's, though it does more work).

    pip install "jax[cpu]"   # the peer's only need, not a dependency of the package
    python benchmarks/bench_dacer_vs_jax.py [--repeats 7 --iterations 10 --threads 2 --rows jax,compiled,...]
"""
from __future__ import annotations

import argparse
import datetime
import multiprocessing as mp
import os
import platform
import statistics
import sys
import time
from typing import Any

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from gops_dsacd.utils.cli import layer_widths  # noqa: E402

ROWS = ("jax", "eager", "compiled", "compiled_delay1", "dsacd_compiled")
LABELS = {"jax": "JAX DACER peer (jit, policy gradient every update)", "eager": "ours, eager",
          "compiled": "ours, compiled chains", "compiled_delay1": "ours, compiled chains, delay_update 1",
          "dsacd_compiled": "our DSAC-D, compiled chains and DVN loss"}


def _jax_worker(conn: Any, a: argparse.Namespace) -> None:
    _pin(a.threads)
    import jax
    import jax.numpy as jnp
    import numpy as np

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    import jax_dacer_peer as peer

    rng = np.random.default_rng(0)
    B, O, A = a.batch, a.obs, a.act
    batches = [{k: jnp.asarray(v, jnp.float32) for k, v in {
        "obs": rng.standard_normal((B, O)), "act": rng.uniform(-1, 1, (B, A)), "rew": rng.standard_normal(B),
        "obs2": rng.standard_normal((B, O)), "done": (rng.random(B) < 0.05) * 1.0}.items()} for _ in range(4)]
    state = [peer.init_state(jax.random.PRNGKey(0), O, A, [int(h) for h in a.hidden.split(",")])]
    update, key = peer.make_update(A, a.steps), jax.random.PRNGKey(1)
    count = [0]

    def run(n: int) -> None:
        for _ in range(n):
            state[0], losses = update(key, state[0], batches[count[0] % 4])
            count[0] += 1
        losses.block_until_ready()

    _serve(conn, run, f"jax {jax.__version__}")


def _torch_worker(conn: Any, a: argparse.Namespace, row: str) -> None:
    _pin(a.threads)
    import torch

    torch.set_num_threads(a.threads)
    from bench_dsac_d import alg_kwargs, random_batches, whole_update

    from gops_dsacd.create_pkg.create_alg import create_alg

    kw = alg_kwargs("DSACD" if row.startswith("dsacd") else "DACER", a, compiled=row != "eager")
    if row == "compiled_delay1":
        kw["delay_update"] = 1
    alg = create_alg(**kw)
    step = whole_update(alg, random_batches(a), start=1)  # from update 1: update 0 estimates the entropy

    def run(n: int) -> None:
        for _ in range(n):
            step()

    _serve(conn, run, f"torch {torch.__version__}")


def _pin(threads: int) -> None:
    """Fewer threads than cores: the process runs on the first `threads` cores. XLA's CPU runtime keeps its own
    thread pool whatever XLA_FLAGS say (--xla_cpu_multi_thread_eigen=false left it at 1.8 cores busy here), so
    the core count is what limits both sides alike."""
    cores = sorted(os.sched_getaffinity(0))
    if threads < len(cores):
        os.sched_setaffinity(0, cores[:threads])


def _serve(conn: Any, run: Any, version: str) -> None:
    t0 = time.perf_counter()
    run(2)  # compiles (jit / torch.compile) and warms up
    conn.send((version, time.perf_counter() - t0))
    while True:
        n = conn.recv()
        if n is None:
            return
        t0 = time.perf_counter()
        run(n)
        conn.send((time.perf_counter() - t0) / n)


def main(argv: list[str] | None = None) -> str:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--obs", type=int, default=17)
    p.add_argument("--act", type=int, default=6)
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--hidden", type=layer_widths, default="256,256,256")
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--iterations", type=int, default=10, help="updates per timed block (even: both delays align)")
    p.add_argument("--repeats", type=int, default=7)
    p.add_argument("--threads", type=int, default=2, help="torch threads, and the cores both sides may use "
                   "(fewer than the machine's: each worker is pinned to the first ones)")
    p.add_argument("--rows", default="jax,compiled,compiled_delay1",
                   help=f"comma-separated, from {', '.join(ROWS)}; jax first")
    p.add_argument("--out", default=None, help="also append the report to this file")
    a = p.parse_args(argv)
    rows = [r.strip() for r in a.rows.split(",") if r.strip()]
    bad = [r for r in rows if r not in ROWS]
    if bad or "jax" not in rows or len(rows) < 2:
        p.error(f"--rows {a.rows!r}: allowed: 'jax' and at least one of {', '.join(ROWS[1:])}"
                + (f" (unknown: {', '.join(bad)})" if bad else ""))
    if a.iterations % 2:
        p.error(f"--iterations {a.iterations}: allowed: an even number (delay_update 2 steps the policy every "
                "second update)")
    try:
        import jax

        del jax  # only its presence is checked here: the peer's worker imports it
    except ImportError:
        sys.exit('bench_dacer_vs_jax: the peer needs jax: pip install "jax[cpu]"')
    a.device, a.alpha_interval = "cpu", 10 ** 9  # the entropy estimate stays out of the timed updates
    ctx = mp.get_context("spawn")
    workers: dict[str, tuple[Any, Any]] = {}
    try:
        return _run(a, rows, ctx, workers)
    finally:  # a worker that failed ends the run: the others must not stay behind (daemons live until exit)
        for proc, _ in workers.values():
            if proc.is_alive():
                proc.terminate()


def _run(a: argparse.Namespace, rows: list[str], ctx: Any, workers: dict[str, tuple[Any, Any]]) -> str:
    setup = {}
    for row in rows:  # built one after the other, so that no compile competes with another
        parent, child = ctx.Pipe()
        target, args = (_jax_worker, (child, a)) if row == "jax" else (_torch_worker, (child, a, row))
        proc = ctx.Process(target=target, args=args, daemon=True)
        proc.start()
        child.close()  # the worker's end only: a worker that dies then ends the parent's recv (EOFError)
        workers[row] = (proc, parent)
        setup[row] = _receive(workers[row], row)
    times: dict[str, list[float]] = {r: [] for r in rows}
    for _ in range(a.repeats):
        for row in rows:
            workers[row][1].send(a.iterations)
            times[row].append(_receive(workers[row], row))
    for proc, conn in workers.values():
        conn.send(None)
        proc.join(30)
    report = _report(a, rows, times, setup)
    print(report)
    if a.out:
        with open(a.out, "a") as f:
            f.write(report + "\n")
    return report


def _receive(worker: tuple[Any, Any], row: str) -> Any:
    proc, conn = worker
    try:
        return conn.recv()
    except (EOFError, ConnectionResetError):  # its traceback is on stderr above
        proc.join(5)
        sys.exit(f"bench_dacer_vs_jax: the {row!r} worker stopped (exit code {proc.exitcode}); see its error above")


def _report(a: argparse.Namespace, rows: list[str], times: dict[str, list[float]],
            setup: dict[str, tuple[str, float]]) -> str:
    from gops_dsacd.utils.machine import cpu_name

    lines = [f"# bench_dacer_vs_jax, {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC",
             f"machine: {cpu_name()}, {os.cpu_count()} cores, {platform.python_version()}; "
             f"{setup['jax'][0]}, {next(v for r, (v, _) in setup.items() if r != 'jax')}; load at end "
             f"{os.getloadavg()[0]:.2f}",
             f"sizes: obs {a.obs}, act {a.act}, batch {a.batch}, hidden {a.hidden}, T = {a.steps}; threads "
             f"{a.threads}; {a.repeats} rounds of {a.iterations} updates per configuration",
             "", "| configuration | ms / update (median) | min - max | peer / this, median of rounds | "
             "first 2 updates (compile), s |", "| --- | --- | --- | --- | --- |"]
    jax_t = times["jax"]
    for row in rows:
        t = times[row]
        ratio = "" if row == "jax" else f"{statistics.median(j / x for j, x in zip(jax_t, t)):.2f}x"
        lines.append(f"| {LABELS[row]} | {1e3 * statistics.median(t):.1f} | {1e3 * min(t):.1f} - "
                     f"{1e3 * max(t):.1f} | {ratio} | {setup[row][1]:.1f} |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
