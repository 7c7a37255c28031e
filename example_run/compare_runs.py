"""Learning curves and the paper's metric of several runs side by side, seeds of one setting averaged.

    python example_run/compare_runs.py results/gym_hopper/*             # grouped by algorithm (config.json)
    python example_run/compare_runs.py runs/a_s0 runs/a_s1 runs/b_s0 --label A --label A --label B --x samples

Runs with the same label are the seeds of one setting: its curve is their mean evaluation return with the min-max
band, drawn at the evaluations all of them made. The table gives, per label, the paper's metric (the best
evaluation return in the final 10 % of each run's evaluated iterations, mean and std over the runs), the last
return and the last value bias (estimate minus Monte-Carlo return, docs/algorithms.md). Returns are unscaled env
rewards. Runs of different envs, env_kwargs or episode limits are refused: their returns do not compare (env_kwargs
with the package envs' defaults filled in; a key one run sets and another leaves to a Gymnasium env's default counts
as a difference, --allow_env_differences turns these into a note). Runs
that share a label but differ in another setting (a learning rate, the budget, network sizes; the seed and the
logging and checkpoint intervals do not count) are averaged all the same, with a note naming the keys: give
--label to keep them apart. A note also names a run that has not reached its max_iteration (still running, or
stopped) and a label whose curve stops early because one of its runs is shorter.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import statistics

from gops_dsacd.utils.cli import HelpWithDefaults, add_plugins_argument, check_out, run_cli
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


def last_iteration(evaluation: str) -> int:
    with open(evaluation) as f:
        return max(int(row["iteration"]) for row in csv.DictReader(f))


def print_if_unfinished(folder: str, cfg: dict, evaluation: str) -> None:
    """A note for a run that has not evaluated its max_iteration (running, stopped, or crashed): its metric is of
    the iterations it has."""
    planned, reached = cfg.get("max_iteration"), last_iteration(evaluation)
    if isinstance(planned, int) and reached < planned:
        print(f"note: {folder} has evaluated up to iteration {reached} of its max_iteration {planned} (still "
              "running, or stopped): its row counts the final 10 % of the iterations it has")


# config.json keys that do not change what a run learns or how it is evaluated
NOT_SETTINGS = frozenset({"seed", "save_folder", "progress_bar", "log_save_interval", "apprfunc_save_interval",
                          "checkpoint_interval", "save_buffer_in_checkpoint", "enable_cuda"})
ENV_SETTINGS = ("env_id", "env_kwargs", "max_episode_steps")


def _shown(value: object) -> str:
    text = json.dumps(value, sort_keys=True)
    return text if len(text) <= 40 else text[:37] + "..."


def differences(cfgs: list[dict], keys: list[str]) -> list[str]:
    """'key (value / value)' for each of `keys` on which the configs differ, one value per config in their order
    (so that two keys' values pair up by run: each key's sorted values did not); more than 8 configs give each
    distinct value once, in the order they first appear. A key some configs lack (recorded only by later
    versions) is not compared."""
    out = []
    for key in keys:
        if all(key in c for c in cfgs):
            values = [json.dumps(c[key], sort_keys=True) for c in cfgs]
            if len(set(values)) > 1:
                shown = values if len(values) <= 8 else list(dict.fromkeys(values))
                out.append(f"{key} ({' / '.join(_shown(json.loads(v)) for v in shown)})")
    return out


NOT_RECORDED = "not recorded"  # an env_kwargs key a run leaves to the env's default (Gymnasium's are not recorded)


def effective_env_settings(cfg: dict) -> dict:
    """env_id, the episode limit the env applies (max_episode_steps None: its own) and env_kwargs with the package
    envs' constructor defaults filled in, read off the env the run's config builds."""
    from gops_dsacd.create_pkg.create_env import create_env, env_defaults, episode_limit

    env = create_env(**{**cfg, "render_mode": None})
    try:
        steps = cfg.get("max_episode_steps")
        return {"env_id": cfg.get("env_id"), "max_episode_steps": episode_limit(env) if steps is None else steps,
                "env_kwargs": {**env_defaults(env), **(cfg.get("env_kwargs") or {})}}
    finally:
        env.close()


def env_differences(cfgs: list[dict]) -> list[str]:
    """The env settings on which the runs differ: env_id, the episode limit and each env_kwargs key (one a run
    does not record counts as "not recorded": a Gymnasium env's default, unknown here)."""
    found = differences(cfgs, ["env_id"])
    if found:  # other envs: their kwargs and limits do not compare either
        return found
    settings = [effective_env_settings(c) for c in cfgs]
    found = differences(settings, ["max_episode_steps"])
    env_kwargs = [s["env_kwargs"] for s in settings]
    keys = sorted(set().union(*env_kwargs))
    filled = [{k: kw.get(k, NOT_RECORDED) for k in keys} for kw in env_kwargs]
    return found + [f"env_kwargs.{d}" for d in differences(filled, keys)]


def setting_differences(cfgs: list[dict]) -> list[str]:
    """The other config.json keys on which the runs of one label differ."""
    keys = sorted(set().union(*cfgs) - NOT_SETTINGS - set(ENV_SETTINGS))
    return differences(cfgs, keys)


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
    add_plugins_argument(p)
    p.add_argument("--label", action="append", default=None,
                   help="one per folder, in order (repeat the option); the same label for the seeds of one "
                        "setting (default: each run's algorithm)")
    p.add_argument("--x", choices=sorted(X_AXES), default="iteration", help="the curves' horizontal axis")
    p.add_argument("--title", default=None, help="figure title (default: the env)")
    p.add_argument("--out", default=None, help="the figure (default: compare_runs.png in the folder that holds "
                   "the runs, their common parent: results/gym_hopper/ for results/gym_hopper/*)")
    p.add_argument("--allow_env_differences", action="store_true",
                   help="compare runs whose env_kwargs or episode limits differ (a note names them; other envs are "
                        "still refused)")
    a = p.parse_args(argv)
    check_out(p, a.out, "file")
    paths = [os.path.normpath(os.path.abspath(f)) for f in a.folders]
    if len(set(paths)) < len(paths):
        raise ValueError(f"a folder is given twice: {' '.join(a.folders)}")
    if a.label is not None and len(a.label) != len(a.folders):
        raise ValueError(f"--label given {len(a.label)} times for {len(a.folders)} folders; allowed: one per folder")
    column, xlabel = X_AXES[a.x]
    runs = [run_info(f, column) for f in a.folders]
    if a.out is None:  # it went into the current directory, wherever the command ran
        a.out = os.path.join(os.path.commonpath([os.path.dirname(f) for f in paths]), "compare_runs.png")
    envs = sorted({cfg.get("env_id", "?") for cfg, _ in runs})
    unlike = env_differences([cfg for cfg, _ in runs])
    if unlike and (not a.allow_env_differences or unlike[0].startswith("env_id")):
        raise ValueError(f"runs of different envs or env settings: {'; '.join(unlike)}; their returns do not "
                         "compare; give runs of one env and setting (or --allow_env_differences where a setting "
                         "is the same in fact, say one run records a default the other leaves out)")
    if unlike:
        print(f"note: the runs differ in {'; '.join(unlike)} (--allow_env_differences)")
    labels = a.label or [str(cfg.get("algorithm", "?")) for cfg, _ in runs]
    groups: dict[str, list[str]] = {}
    configs: dict[str, list[dict]] = {}
    for label, (cfg, evaluation) in zip(labels, runs):
        groups.setdefault(label, []).append(evaluation)
        configs.setdefault(label, []).append(cfg)
    for label, cfgs in configs.items():
        unlike = setting_differences(cfgs)
        if unlike:
            print(f"note: the {len(cfgs)} runs labelled {label!r} differ in {'; '.join(unlike)}; they are averaged as "
                  "seeds of one setting" + ("" if a.label else " (give --label per folder to keep them apart)"))
    for folder, (cfg, evaluation) in zip(a.folders, runs):
        print_if_unfinished(folder, cfg, evaluation)
    for label, files in groups.items():
        ends = {path: last_iteration(path) for path in files}
        if len(set(ends.values())) > 1:  # the band is drawn where every run has evaluated
            print(f"note: the curve of {label!r} stops at iteration {min(ends.values())}, where its shortest run "
                  f"({os.path.dirname(min(ends, key=ends.get))}) ends; its runs reach {max(ends.values())}")
    plot_grouped_returns(list(groups.items()), a.out, envs[0] if a.title is None else a.title, column, xlabel,
                         "runs")
    rows = summary(groups)
    print("| setting | runs | best return in the final 10 % (mean +- std over runs) | last return | "
          "value bias |\n| --- | --- | --- | --- | --- |")
    for r in rows:
        print(f"| {r['label']} | {r['runs']} | {r['best_final_tar']:.1f} +- {r['std']:.1f} | {r['last_tar']:.1f} | "
              f"{r['value_bias']:.2f} |")
    print(f"figure: {os.path.abspath(a.out)}")
    return rows


if __name__ == "__main__":
    run_cli(main)
