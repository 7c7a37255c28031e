"""One column of the training logs (train_log.csv) of several runs against iteration, in one figure.

    python example_run/plot_train_logs.py results/a results/b --column q_mean --label "scale 40" --label "scale 10" \
        --reward_units --smooth 5 --hline 0 --out q_mean.png

--reward_units divides each run's values by its reward_scale (config.json): TD3's, SAC's and DSAC-T's critics learn
scaled returns; a DVN's q_mean is in the env's (scaled) reward units too. It applies to the critic-value columns
only (REWARD_UNIT_COLUMNS: q_mean, q_std, target_q_mean, target_q_std, z_mean, z_std, mean_std1, mean_std2);
train_return is in reward units already and the others are no returns. Prints the last value of each run.
"""
from __future__ import annotations

import argparse
import json
import os

import numpy as np

from gops_dsacd.utils.cli import HelpWithDefaults, check_out, run_cli
from gops_dsacd.utils.plot import plot_curves, read_csv


# the train_log.csv columns that hold critic values in the training envs' scaled reward units
REWARD_UNIT_COLUMNS = ("q_mean", "q_std", "target_q_mean", "target_q_std", "z_mean", "z_std", "mean_std1",
                       "mean_std2")


def log_column(folder: str, column: str, reward_units: bool = False,
               smooth: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(iterations, values) of `column` in folder/train_log.csv, rows without it skipped; `smooth` > 1 takes a
    trailing mean over that many logged rows."""
    path = os.path.join(folder, "train_log.csv")
    if not os.path.isfile(path):
        config = os.path.join(folder, "config.json")
        if os.path.isfile(config):  # a training run that has not reached its first row
            with open(config) as f:
                every = json.load(f).get("log_save_interval")
            raise FileNotFoundError(f"{path} does not exist: the run has logged no row yet (one every "
                                    f"log_save_interval = {every} iterations; the last, partial window is kept in "
                                    "the checkpoint for the next row)")
        raise FileNotFoundError(f"{path} does not exist: give results folders of training runs")
    rows = read_csv(path)
    names = sorted({k for r in rows for k in r})
    if column not in names:
        raise ValueError(f"column {column!r} is not in {path}; its columns: {', '.join(names)}")
    if smooth < 1:
        raise ValueError(f"smooth={smooth}; allowed: an integer >= 1")
    if reward_units and column not in REWARD_UNIT_COLUMNS:  # train_return is unscaled already: it was divided again
        raise ValueError(f"--reward_units with column {column!r}: it holds no critic value in scaled reward units; "
                         f"allowed: {', '.join(REWARD_UNIT_COLUMNS)}")
    xs = np.array([r["iteration"] for r in rows if column in r])
    ys = np.array([r[column] for r in rows if column in r])
    if reward_units:
        with open(os.path.join(folder, "config.json")) as f:
            ys = ys / float(json.load(f).get("reward_scale", 1.0))
    if smooth > 1:
        ys = np.array([ys[max(0, i + 1 - smooth):i + 1].mean() for i in range(len(ys))])
    return xs, ys


def default_labels(folders: list[str]) -> list[str]:
    """Each folder's name, with as many parent folders as it takes to tell the folders apart (s1/run, s2/run)."""
    parts = [os.path.normpath(os.path.abspath(f)).split(os.sep) for f in folders]
    for depth in range(1, max(len(p) for p in parts) + 1):
        labels = ["/".join(p[-depth:]) for p in parts]
        if len(set(labels)) == len(labels):
            return labels
    return labels  # the same folder given twice: refused by the caller


def main(argv: list[str] | None = None) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=HelpWithDefaults)
    p.add_argument("folders", nargs="+", help="results folders with train_log.csv")
    p.add_argument("--column", default="q_mean", help="train_log.csv column to plot")
    p.add_argument("--label", action="append", default=None,
                   help="one per folder, in order (repeat the option; default: the folder names)")
    p.add_argument("--reward_units", action="store_true", help="divide by each run's reward_scale")
    p.add_argument("--smooth", type=int, default=1, help="trailing mean over this many logged rows")
    p.add_argument("--hline", type=float, default=None, help="a reference level to draw")
    p.add_argument("--title", default="", help="figure title")
    p.add_argument("--out", default=None, help="the figure (default: train_log_<column>.png in the first folder)")
    a = p.parse_args(argv)
    check_out(p, a.out, "file")
    paths = [os.path.normpath(os.path.abspath(f)) for f in a.folders]
    if len(set(paths)) < len(paths):
        raise ValueError(f"a folder is given twice: {' '.join(a.folders)}")
    labels = a.label or default_labels(a.folders)
    if len(labels) != len(a.folders):
        raise ValueError(f"--label given {len(labels)} times for {len(a.folders)} folders")
    twice = sorted({label for label in labels if labels.count(label) > 1})
    if twice:  # the curves are kept by label: a repeated one would silently drop a run
        raise ValueError(f"--label {', '.join(map(repr, twice))} given for more than one folder; allowed: one "
                         f"label per folder")
    curves = {label: log_column(folder, a.column, a.reward_units, a.smooth) for label, folder in zip(labels, a.folders)}
    a.out = a.out or os.path.join(a.folders[0], f"train_log_{a.column}.png")
    plot_curves([(label, xs, ys) for label, (xs, ys) in curves.items()], a.out, "iteration",
                a.column + (" (reward units)" if a.reward_units else ""), a.title, a.hline)
    for label, (xs, ys) in curves.items():
        print(f"{label}: {a.column} {ys[-1]:.3f} at iteration {xs[-1]:.0f}" if len(ys) else f"{label}: no rows")
    print(f"figure: {a.out}")
    return curves


if __name__ == "__main__":
    run_cli(main)
