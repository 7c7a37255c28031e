"""Iterations per second of the Ray trainers against the serial trainer: DSAC-D on a MuJoCo task (issue 6).

Every configuration trains the same DSAC-D (3 x 256 mish networks, T = 20 for the policy and the value chains,
batch 256) on --env at the same samples-per-update ratio: 20 env steps per iteration from 4 envs in all (serial:
one sampler, 4 envs, sample_batch_size 20; Ray: --num-samplers sampler actors sharing the 4 envs and the 20 steps).
Timed: the wall clock from iteration --skip to --skip + --iterations, hooked into the trainer's `_finish_iteration`
(start-up, warm-up and the first evaluation are left out; no evaluation or checkpoint falls inside). All
configurations run in one invocation, one after another, so their rows compare as ratios. The last two columns,
averaged over the timed iterations from train_log.csv, say where the time goes: the driver's time per update (with
num_algs 2: applying a learner actor's gradients) and a sampler's time per batch.

Configurations (--configs, each NAME:THREADS, THREADS = torch threads of the driver): serial (off_serial_trainer);
async (off_async_trainer, the driver learns); async2 (off_async_trainer, num_algs 2 learner actors compute gradients,
the driver applies them); sync2 (off_sync_trainer, num_algs 2, gradients averaged). Actors run one thread each. The
Ray runs share one local cluster of all cores; their actors reserve the cores in fractions. The speed-up column is
against the fastest serial row, so give serial at every thread count worth trying (serial:1,serial:2).

    python benchmarks/bench_ray_trainers.py [--env gym_hopper] [--iterations 60] [--skip 20] [--repeats 1]
        [--configs serial:1,serial:2,async:1,async2:1] [--num-samplers 1] [--max-load 1.5] [--out FILE]
"""
from __future__ import annotations

import argparse
import csv
import datetime
import math
import os
import platform
import shutil
import statistics
import sys
import tempfile
import time
from typing import Any, Sequence

import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from gops_dsacd.train import train  # noqa: E402
from gops_dsacd.trainer.off_serial_trainer import OffSerialTrainer  # noqa: E402
from gops_dsacd.utils.cli import positive_int  # noqa: E402
from gops_dsacd.utils.machine import cpu_name, wait_for_quiet  # noqa: E402

TOTAL_ENVS, STEPS_PER_ITERATION = 4, 20  # the paper's sampling: 20 env steps per iteration from 4 envs
CONFIGS = {"serial": ("off_serial_trainer", 1), "async": ("off_async_trainer", 1),
           "async2": ("off_async_trainer", 2), "sync2": ("off_sync_trainer", 2)}


def dsacd_kwargs(env_id: str, folder: str, max_iteration: int, hidden: list[int], steps: int,
                 log_interval: int | None = None) -> dict[str, Any]:
    net = dict(hidden_sizes=hidden, hidden_activation="mish", num_steps=steps)
    return dict(env_id=env_id, algorithm="DSACD", seed=0, reward_scale=0.2,
                value_func_type="DIFFUSION", value_func_name="DiffusionValueNet",
                policy_func_type="DIFFUSION", policy_func_name="DiffusionNet",
                **{f"value_{k}": v for k, v in net.items()}, **{f"policy_{k}": v for k, v in net.items()},
                value_learning_rate=1e-4, policy_learning_rate=1e-4, alpha_learning_rate=3e-2,
                # the mixture-entropy estimate runs at iteration 0 and then every 10 000 updates: with the paper's
                # 200 samples per state it takes ~15 s, which with num_algs 2 keeps one learner actor busy through the
                # whole timed window; 8 samples keep it out of the window and change nothing inside it
                delay_alpha_update=10_000, entropy_num_samples=8, max_iteration=max_iteration, buffer_warm_size=2000,
                buffer_max_size=100_000, replay_batch_size=256, sample_interval=1, num_eval_episode=1,
                eval_interval=10 * max_iteration, log_save_interval=log_interval or max_iteration,
                apprfunc_save_interval=10 * max_iteration,  # networks and checkpoint only after the timed loop
                save_folder=folder, progress_bar=False)


class IterationClock:
    """Wall-clock times at the iterations of interest, taken after each iteration's update and bookkeeping."""

    def __init__(self, marks: tuple[int, int]):
        self.marks, self.times = marks, {}
        original = OffSerialTrainer._finish_iteration
        clock = self

        def timed(trainer: OffSerialTrainer, info: dict[str, float], start: float) -> None:
            original(trainer, info, start)
            if trainer.iteration in clock.marks:
                clock.times[trainer.iteration] = time.perf_counter()

        self.original = original
        OffSerialTrainer._finish_iteration = timed

    def rate(self) -> float:
        a, b = self.marks
        return (b - a) / (self.times[b] - self.times[a])

    def close(self) -> None:
        OffSerialTrainer._finish_iteration = self.original


def run_config(config: str, a: argparse.Namespace, folder: str) -> dict[str, Any]:
    name, threads = split(config)
    trainer, num_algs = CONFIGS[name]
    total = a.skip + a.iterations
    # one log row per --skip iterations: the rows after the first cover the timed iterations only
    kw = dsacd_kwargs(a.env, folder, total, [int(h) for h in a.hidden.split(",")], a.steps, log_interval=a.skip)
    kw["trainer"] = trainer
    if trainer == "off_serial_trainer":
        kw.update(vector_env_num=TOTAL_ENVS, sample_batch_size=STEPS_PER_ITERATION)
    else:
        n = a.num_samplers
        actors = n + (num_algs if num_algs > 1 else 0)
        share = min(1.0, math.floor(1000 * os.cpu_count() / actors) / 1000)  # a fair share, never above the cores
        kw.update(num_samplers=n, num_algs=num_algs, vector_env_num=TOTAL_ENVS // n,
                  sample_batch_size=STEPS_PER_ITERATION // n, sampler_sync_interval=a.sync_interval,
                  sampler_num_cpus=share, learner_num_cpus=share)
    clock = IterationClock((a.skip, total))
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        train(kw)
    finally:
        clock.close()
        torch.set_num_threads(before)
    with open(os.path.join(folder, "train_log.csv")) as f:
        timed_rows = [r for r in csv.DictReader(f) if float(r["iteration"]) > a.skip]
    last = timed_rows[-1]
    batches = float(last.get("batches_per_iteration", 1.0))
    per_batch = kw["sample_batch_size"]

    def mean(key: str) -> float:  # rows are windows of equal length
        return statistics.fmean(float(r[key]) for r in timed_rows if r.get(key))

    # the learner's time per update in the driver (a whole update, or applying a learner actor's gradients) and a
    # sampler's time per batch: where an iteration's time goes
    return {"rate": clock.rate(), "env_steps_per_iteration": batches * per_batch,
            "alg_ms": mean("alg_time_ms"), "sampler_ms": mean("sampler_time_ms")}


def machine_info(argv: Sequence[str]) -> list[str]:
    import ray

    return [f"- command: `python {' '.join(['benchmarks/bench_ray_trainers.py', *argv])}`",
            f"- date: {datetime.datetime.now().astimezone().strftime('%Y-%m-%d %H:%M:%S %Z')}",
            f"- CPU: {cpu_name()}, {os.cpu_count()} cores ({len(os.sched_getaffinity(0))} usable); GPU: none used",
            f"- torch {torch.__version__} (driver threads per row), ray {ray.__version__}, "
            f"Python {platform.python_version()}",
            "- load average (1/5/15 min) at start: " + "/".join(f"{x:.2f}" for x in os.getloadavg())]


def split(config: str) -> tuple[str, int]:
    name, _, threads = config.partition(":")
    return name, int(threads or torch.get_num_threads())


def describe(config: str, a: argparse.Namespace) -> str:
    trainer, num_algs = CONFIGS[split(config)[0]]
    if trainer == "off_serial_trainer":
        return f"{trainer}: 1 sampler x {TOTAL_ENVS} envs x {STEPS_PER_ITERATION} steps"
    n = a.num_samplers
    samplers = f"{n} sampler{'s' if n > 1 else ''}"
    return f"{trainer}: {samplers} x {TOTAL_ENVS // n} envs x {STEPS_PER_ITERATION // n} steps, num_algs {num_algs}"


def parse(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="gym_hopper")
    p.add_argument("--configs", default="serial:1,serial:2,async:1,async2:1",
                   help=f"comma-separated NAME:THREADS, NAME of {', '.join(CONFIGS)}")
    p.add_argument("--iterations", type=positive_int, default=60, help="timed iterations per run")
    p.add_argument("--skip", type=positive_int, default=20, help="untimed iterations first")
    p.add_argument("--repeats", type=positive_int, default=1, help="runs of every configuration, interleaved; median")
    p.add_argument("--num-samplers", type=positive_int, default=1,
                   help="samplers sharing the 4 envs: 1 does the serial sampler's work on its own core; more split it "
                        "into more, smaller policy calls (more work in all)")
    p.add_argument("--sync-interval", type=positive_int, default=10, help="sampler_sync_interval")
    p.add_argument("--hidden", default="256,256,256")
    p.add_argument("--steps", type=positive_int, default=20, help="diffusion steps T of both chains")
    p.add_argument("--max-load", type=float, default=None, help="wait (up to 10 min) for a 1-min load below this")
    p.add_argument("--out", default=None, help="write the markdown here (default: stdout)")
    args = p.parse_args(argv)
    unknown = [c for c in args.configs.split(",") if c.partition(":")[0] not in CONFIGS
               or not (c.partition(":")[2] or "1").isdigit()]
    if unknown or STEPS_PER_ITERATION % args.num_samplers or TOTAL_ENVS % args.num_samplers:
        p.error(f"unknown configs {unknown}" if unknown else "--num-samplers must divide 4 (envs) and 20 (steps)")
    if args.skip < 1 or args.iterations % args.skip:
        p.error("--iterations must be a multiple of --skip (one log row per --skip iterations)")
    return args


def main(argv: Sequence[str] | None = None) -> str:
    argv = list(sys.argv[1:] if argv is None else argv)
    a = parse(argv)
    import ray

    if a.max_load is not None:
        wait_for_quiet(a.max_load, 10)
    lines = ["#### Machine", "", *machine_info(argv), ""]
    names = a.configs.split(",")
    rates: dict[str, list[float]] = {n: [] for n in names}
    steps: dict[str, list[float]] = {n: [] for n in names}
    times: dict[str, list[tuple[float, float]]] = {n: [] for n in names}  # medians below, as the rates
    root = tempfile.mkdtemp(prefix="bench_ray_")
    started = not ray.is_initialized()
    if started:
        ray.init(address="local", num_cpus=os.cpu_count(), include_dashboard=False, log_to_driver=False)
    try:
        for r in range(a.repeats):
            for name in names:
                out = run_config(name, a, os.path.join(root, f"{name}_{r}"))
                rates[name].append(out["rate"])
                steps[name].append(out["env_steps_per_iteration"])
                times[name].append((out["alg_ms"], out["sampler_ms"]))
                print(f"# {name} repeat {r}: {out['rate']:.3f} iterations/s", flush=True)
    finally:
        if started:
            ray.shutdown()
        shutil.rmtree(root, ignore_errors=True)
    serial = [statistics.median(v) for k, v in rates.items() if split(k)[0] == "serial"]
    base = max(serial) if serial else None
    lines += [f"#### DSAC-D on {a.env}: {a.iterations} timed iterations after {a.skip}, "
              f"{a.repeats} run(s) each (median)", "",
              "| config | trainer and sampling | driver threads | iterations/s | ms/iteration | vs best serial "
              "| env steps/iteration | driver learner ms/update | sampler ms/batch |",
              "|---|---|---|---|---|---|---|---|---|"]
    for name in names:
        rate = statistics.median(rates[name])
        ratio = f"{rate / base:.2f}x" if base else "-"
        alg_ms, sampler_ms = (statistics.median(t[i] for t in times[name]) for i in (0, 1))
        lines.append(f"| {split(name)[0]} | {describe(name, a)} | {split(name)[1]} | {rate:.2f} | "
                     f"{1000 / rate:.0f} | {ratio} | {statistics.median(steps[name]):.1f} | {alg_ms:.0f} | "
                     f"{sampler_ms:.0f} |")
    lines += ["", "Load average (1/5/15 min) at end: " + "/".join(f"{x:.2f}" for x in os.getloadavg())]
    text = "\n".join(lines) + "\n"
    if a.out:
        with open(a.out, "w") as f:
            f.write(text)
    print(text)
    return text


if __name__ == "__main__":
    main()
