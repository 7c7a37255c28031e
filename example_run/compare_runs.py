"""Learning curves and the paper's metric of several runs side by side, seeds of one setting averaged.

    python example_run/compare_runs.py results/gym_hopper/*             # grouped by algorithm (config.json)
    python example_run/compare_runs.py runs/a_s0 runs/a_s1 runs/b_s0 --label A --label A --label B --x samples

Runs with the same label are the seeds of one setting: its curve is their mean evaluation return with the min-max
band, drawn at the evaluations all of them made. The table gives, per label, the paper's metric (the best
evaluation return in the final 10 % of each run's evaluated iterations, mean and std over the runs), the last
return and the last value bias (estimate minus Monte-Carlo return, docs/algorithms.md). Returns are unscaled env
rewards. Runs of different envs are refused: their returns do not compare.
"""
from __future__ import annotations

import argparse
import csv
import math
import os
import statistics

from gops_dsacd.utils.cli import HelpWithDefaults, run_cli
from gops_dsacd.utils.init_args import load_config
from gops_dsacd.utils.plot import plot_grouped_returns
from gops_dsacd.utils.run_results import final_metric

X_AXES = {"iteration": ("iteration", "iteration (one update each)"),
          "samples": ("collected_samples", "env steps collected (warm-up included)"),
          "time": ("total_time_s", "training time (s)")}


def run_info(folder: str, x_column: str = "iteration") -> tuple[dict, str]:
    """(config.json, evaluation.csv path) of a results folder, or a clear error naming what is missing."""
    cfg = load_config(folder)  # FileNotFoundError: not a results folder
    evaluation = os.path.join(folder, "evaluation.csv")
    if not os.path.isfile(evaluation):
        raise FileNotFoundError(f"{folder}: no evaluation.csv yet (the run has not finished its first evaluation)")
    with open(evaluation) as f:
        reader = csv.DictReader(f)
        if next(reader, None) is None:
            raise ValueError(f"{evaluation} holds no evaluation yet")
    missing = [c for c in ("iteration", "TAR", x_column) if c not in (reader.fieldnames or [])]
    if missing:
        raise ValueError(f"{evaluation} has no {', '.join(missing)} column; it is not a training run's evaluation "
                         "log")
    return cfg, evaluation


def summary(groups: dict[str, list[str]]) -> list[dict[str, object]]:
    """Per label: runs, the paper's metric (mean, std over runs), last TAR and last value bias (means)."""
    rows = []
    for label, files in groups.items():
        metrics = [final_metric(path) for path in files]  # each run's own final 10 %
        best = [m["best_final_tar"] for m in metrics]
        bias = [m["value_bias"] for m in metrics if not math.isnan(m["value_bias"])]
        rows.append({"label": label, "runs": len(files), "best_final_tar": statistics.mean(best),
                     "std": statistics.pstdev(best), "last_tar": statistics.mean(m["last_tar"] for m in metrics),
                     "value_bias": statistics.mean(bias) if bias else float("nan")})
    return rows


def main(argv: list[str] | None = None) -> list[dict[str, object]]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=HelpWithDefaults)
    p.add_argument("folders", nargs="+", help="results folders of training runs")
    p.add_argument("--label", action="append", default=None,
                   help="one per folder, in order (repeat the option); the same label for the seeds of one "
                        "setting (default: each run's algorithm)")
    p.add_argument("--x", choices=sorted(X_AXES), default="iteration", help="the curves' horizontal axis")
    p.add_argument("--title", default=None, help="figure title (default: the env)")
    p.add_argument("--out", default="compare_runs.png", help="the figure")
    a = p.parse_args(argv)
    paths = [os.path.normpath(os.path.abspath(f)) for f in a.folders]
    if len(set(paths)) < len(paths):
        raise ValueError(f"a folder is given twice: {' '.join(a.folders)}")
    if a.label is not None and len(a.label) != len(a.folders):
        raise ValueError(f"--label given {len(a.label)} times for {len(a.folders)} folders; allowed: one per folder")
    column, xlabel = X_AXES[a.x]
    runs = [run_info(f, column) for f in a.folders]
    envs = sorted({cfg.get("env_id", "?") for cfg, _ in runs})
    if len(envs) > 1:
        raise ValueError(f"runs of different envs ({', '.join(envs)}): their returns do not compare; give runs of "
                         "one env")
    labels = a.label or [str(cfg.get("algorithm", "?")) for cfg, _ in runs]
    groups: dict[str, list[str]] = {}
    for label, (_, evaluation) in zip(labels, runs):
        groups.setdefault(label, []).append(evaluation)
    plot_grouped_returns(list(groups.items()), a.out, envs[0] if a.title is None else a.title, column, xlabel,
                         "runs")
    rows = summary(groups)
    print(f"| setting | runs | best return in the final 10 % (mean +- std over runs) | last return | "
          f"value bias |\n| --- | --- | --- | --- | --- |")
    for r in rows:
        print(f"| {r['label']} | {r['runs']} | {r['best_final_tar']:.1f} +- {r['std']:.1f} | {r['last_tar']:.1f} | "
              f"{r['value_bias']:.2f} |")
    print(f"figure: {a.out}")
    return rows


if __name__ == "__main__":
    run_cli(main)
