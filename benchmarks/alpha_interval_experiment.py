"""What the entropy-estimate interval does to alpha: DACER on Pendulum with delay_alpha_update in {10000, 500, 100}.

    python benchmarks/alpha_interval_experiment.py --iterations 4000 --out docs/figures/alpha_interval.png

Each run logs alpha and the mixture entropy (train_log.csv, every log interval) and the evaluation return; the figure
shows alpha and the entropy estimate against iteration for each interval, and the table the last evaluation.
"""
from __future__ import annotations

import argparse
import csv
import os
import tempfile
import time

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402

from gops_dsacd.train import train  # noqa: E402


def run(interval: int, iterations: int, folder: str, seed: int) -> dict:
    kw = dict(env_id="gym_pendulum", algorithm="DACER", seed=seed, reward_scale=0.1,
              value_hidden_sizes=[64, 64], policy_hidden_sizes=[64, 64], policy_num_steps=10,
              value_learning_rate=1e-3, policy_learning_rate=1e-3, delay_alpha_update=interval,
              max_iteration=iterations, buffer_warm_size=500, replay_batch_size=128, sample_batch_size=1,
              eval_interval=500, num_eval_episode=5, log_save_interval=50, apprfunc_save_interval=iterations,
              save_folder=folder, progress_bar=False)
    t0 = time.perf_counter()
    train(kw)
    seconds = time.perf_counter() - t0
    with open(os.path.join(folder, "train_log.csv")) as f:
        rows = list(csv.DictReader(f))
    with open(os.path.join(folder, "evaluation.csv")) as f:
        evals = [float(r["TAR"]) for r in csv.DictReader(f)]
    return {"interval": interval, "it": [float(r["iteration"]) for r in rows],
            "alpha": [float(r["alpha"]) for r in rows],
            "entropy": [(float(r["iteration"]), float(r["policy_entropy"])) for r in rows if r.get("policy_entropy")],
            "evals": evals, "seconds": seconds}


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--iterations", type=int, default=4000)
    p.add_argument("--intervals", default="10000,500,100")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="alpha_interval.png")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for interval in (int(x) for x in a.intervals.split(",")):
            results.append(run(interval, a.iterations, os.path.join(tmp, str(interval)), a.seed))
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.6))
    for r in results:
        ax1.plot(r["it"], r["alpha"], label=f"every {r['interval']}")
        if r["entropy"]:
            ax2.plot(*zip(*r["entropy"]), marker=".", label=f"every {r['interval']}")
    ax1.set(xlabel="iteration", ylabel="alpha", title="alpha (noise std = 0.1 alpha)")
    ax2.set(xlabel="iteration", ylabel="mixture entropy estimate", title="H_hat at the estimates (target -0.9)")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    fig.savefig(a.out, dpi=120)
    print("| delay_alpha_update | estimates | alpha at end | last 3 evaluations | wall time |")
    print("| --- | --- | --- | --- | --- |")
    for r in results:
        n_est = len(range(0, a.iterations, r["interval"]))
        print(f"| {r['interval']} | {n_est} | {r['alpha'][-1]:.3f} | "
              f"{', '.join(f'{e:.0f}' for e in r['evals'][-3:])} | {r['seconds']:.0f} s |")
    return results


if __name__ == "__main__":
    main()
