"""Figures written into a results folder (matplotlib's Agg backend: no window ever opens)."""
from __future__ import annotations

import csv
import math
import os
from typing import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402


def read_csv(path: str) -> list[dict[str, float]]:
    with open(path) as f:
        return [{k: float(v) for k, v in row.items() if v not in ("", None)} for row in csv.DictReader(f)]


def plot_learning_curve(eval_csv: str, png: str, title: str = "") -> str | None:
    """Evaluation return (mean with min-max band) against iteration, and where the run counts them
    (eval_failure_keys) the failed episodes per evaluation as bars on a second axis."""
    if not os.path.isfile(eval_csv):
        return None
    rows = read_csv(eval_csv)
    if not rows:
        return None
    it = [r["iteration"] for r in rows]
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(it, [r["TAR"] for r in rows], marker="o", ms=3, label="mean evaluation return")
    if "TAR_min" in rows[0]:
        ax.fill_between(it, [r["TAR_min"] for r in rows], [r["TAR_max"] for r in rows], alpha=0.25, label="min-max")
    ax.set_xlabel("iteration")
    ax.set_ylabel("total average return")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    handles, labels = ax.get_legend_handles_labels()
    failed = [(r["iteration"], r["failed_episodes"]) for r in rows if "failed_episodes" in r]
    if failed:
        twin = ax.twinx()
        width = 0.4 * (min(np.diff(it)) if len(it) > 1 else 1)
        bars = twin.bar([i for i, _ in failed], [f for _, f in failed], width=width, color="tab:red", alpha=0.35)
        twin.set_ylabel("failed evaluation episodes")
        twin.yaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_zorder(twin.get_zorder() + 1)  # the return line over the bars
        ax.patch.set_visible(False)
        handles, labels = handles + [bars], labels + ["failed episodes"]
    ax.legend(handles, labels)
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    plt.close(fig)
    return png


def plot_series(series: Sequence[Sequence[float]], labels: Sequence[str], png: str, xlabel: str, ylabel: str,
                title: str = "") -> str:
    """One line per series against its index (e.g. each state or action dimension over an episode)."""
    return plot_curves([(label, range(len(ys)), ys) for ys, label in zip(series, labels)], png, xlabel, ylabel, title)


def plot_episode_returns(returns: Sequence[float], png: str, title: str = "") -> str:
    """One bar per episode (episodes are not a continuum: no line between them), integer ticks."""
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.bar(range(len(returns)), returns, color="tab:blue")
    ax.axhline(float(np.mean(returns)), color="k", lw=0.8, ls="--", label=f"mean {np.mean(returns):.2f}")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("episode")
    ax.set_ylabel("return")
    ax.set_title(title)
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return png


def plot_curves(curves: Sequence[tuple[str, Sequence[float], Sequence[float]]], png: str, xlabel: str, ylabel: str,
                title: str = "", hline: float | None = None) -> str:
    """One line per (label, xs, ys), e.g. a training-log column of several runs; `hline` draws a reference level
    (e.g. 0, the highest possible return of a task whose rewards are all negative). No legend past 12 lines."""
    fig, ax = plt.subplots(figsize=(7, 4))
    for label, xs, ys in curves:
        ax.plot(xs, ys, label=label, lw=1)
    if hline is not None:
        ax.axhline(hline, color="k", lw=0.8, ls="--")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    if len(curves) <= 12:
        ax.legend(fontsize=7, ncol=2 if len(curves) > 6 else 1)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return png


def plot_grouped_returns(groups: Sequence[tuple[str, Sequence[str]]], png: str, title: str = "",
                         x_column: str = "iteration", xlabel: str = "iteration (one update each)",
                         runs_word: str = "seeds") -> str:
    """Evaluation return of groups of runs (label, evaluation.csv paths), each the mean over its runs with their
    min-max band, at the iterations every run of the group evaluated (a longer run does not stretch the others'
    curves), placed at the runs' mean `x_column` there (iteration, collected_samples or total_time_s)."""
    fig, ax = plt.subplots(figsize=(6.5, 4))
    for label, files in groups:
        runs = [{r["iteration"]: (r.get(x_column, math.nan), r["TAR"]) for r in read_csv(path)} for path in files]
        common = sorted(set.intersection(*(set(run) for run in runs)))
        if not common:  # an empty line and a legend entry were drawn without a word
            raise ValueError(f"the runs of {label!r} share no evaluated iteration (their eval_interval differs?); "
                             "give each its own label")
        x = np.array([[run[i][0] for i in common] for run in runs]).reshape(len(runs), len(common)).mean(0)
        y = np.array([[run[i][1] for i in common] for run in runs]).reshape(len(runs), len(common))
        ax.plot(x, y.mean(0), label=f"{label} ({len(runs)} {runs_word})")
        ax.fill_between(x, y.min(0), y.max(0), alpha=0.2)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("evaluation return")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    plt.close(fig)
    return png
