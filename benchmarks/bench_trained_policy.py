"""What TrainedPolicy (gops_dsacd/utils/controller.py) adds to a batch-1 action of a diffusion policy.

    python benchmarks/bench_trained_policy.py [--threads 1] [--repeats 500] [--quick] [--out FILE]

Builds a DACER run on gym_halfcheetah at the issue's sizes (obs 17, act 6, 3 x 256 mish, T = 20; one update, so the
networks are as good as untrained: acting costs the same) in a temporary folder, then times, interleaved, one
action at one observation: the networks' own `act` in inference mode (the framework's evaluator path, without
numpy) and TrainedPolicy's call (numpy in, the float32 check, its own random state swapped in, the action scaled to
the env's units). Medians of --repeats calls each.
"""
from __future__ import annotations

import argparse
import datetime
import os
import statistics
import sys
import tempfile
import time

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from gops_dsacd.train import train  # noqa: E402
from gops_dsacd.utils.cli import positive_int  # noqa: E402
from gops_dsacd.utils.controller import TrainedPolicy  # noqa: E402
from gops_dsacd.utils.machine import cpu_name  # noqa: E402


def run_folder(folder: str, quick: bool) -> str:
    hidden, steps = ([16], 3) if quick else ([256, 256, 256], 20)
    return train({"env_id": "gym_halfcheetah", "algorithm": "DACER", "seed": 0, "max_iteration": 1,
                  "buffer_warm_size": 256, "replay_batch_size": 256, "max_episode_steps": 5, "num_eval_episode": 1,
                  "eval_interval": 1, "bias_time_limit": "exclude", "policy_hidden_sizes": hidden,
                  "policy_num_steps": steps, "value_hidden_sizes": hidden, "entropy_num_samples": 8,
                  "progress_bar": False, "save_folder": folder})["save_folder"]


def main(argv: list[str] | None = None) -> str:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--threads", type=positive_int, default=1, help="torch threads")
    ap.add_argument("--repeats", type=positive_int, default=None, help="calls per path (500, or 20 with --quick)")
    ap.add_argument("--quick", action="store_true", help="tiny networks, 20 calls (a smoke run, not for the table)")
    ap.add_argument("--out", default=None, help="also write the report (markdown) to this file")
    a = ap.parse_args(argv)
    repeats = a.repeats or (20 if a.quick else 500)
    torch.set_num_threads(a.threads)
    with tempfile.TemporaryDirectory() as tmp:
        policy = TrainedPolicy(run_folder(os.path.join(tmp, "run"), a.quick), iteration="last")
    obs = np.random.default_rng(0).standard_normal(policy.obs_dim)
    obs_t = torch.as_tensor(obs, dtype=torch.float32)[None]

    def raw() -> object:
        with torch.inference_mode():
            return policy.networks.act(obs_t, deterministic=policy.deterministic)

    def wrapped() -> object:
        return policy(obs)

    times: dict[str, list[float]] = {"networks.act": [], "TrainedPolicy": []}
    for _ in range(10):  # warm-up
        raw(), wrapped()
    for r in range(repeats):  # interleaved, the order alternating, so that drifts of the machine hit both
        for name, fn in (("networks.act", raw), ("TrainedPolicy", wrapped))[::1 if r % 2 == 0 else -1]:
            t0 = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
    med = {k: statistics.median(v) * 1e3 for k, v in times.items()}
    lines = [f"# TrainedPolicy at batch 1, {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC",
             f"machine: {cpu_name()}, {os.cpu_count()} cores, torch {torch.__version__}, {a.threads} thread(s); "
             f"policy {'tiny (--quick)' if a.quick else '3 x 256 mish, T = 20'}, obs {policy.obs_dim}, act "
             f"{policy.act_dim}; medians of {repeats} interleaved calls", "",
             "| path | median | vs networks.act |", "| --- | --- | --- |"]
    for name, value in med.items():
        lines.append(f"| {name} | {value:.3f} ms | {value / med['networks.act']:.3f} |")
    lines.append(f"\nTrainedPolicy adds {med['TrainedPolicy'] - med['networks.act']:.3f} ms per action")
    report = "\n".join(lines)
    print(report)
    if a.out:
        with open(a.out, "w") as f:
            f.write(report + "\n")
    return report


if __name__ == "__main__":
    main()
