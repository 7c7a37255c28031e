"""Learning benchmark: algorithms x tasks x seeds at a fixed update budget, with the paper's metric.

Each run takes the KWARGS of the algorithm's example_train script for the task (the paper's settings), then the
mode's overrides (budget, network sizes, chain length, warm-up), and trains with the serial trainer. Written to
--out (default results/learning_benchmark/<mode>/):
  runs/<task>/<alg>_seed<k>/     every run's own results folder (config.json, evaluation.csv, networks, ...)
  learning_runs.csv              one row per run: best evaluation return in the final 10 % of iterations, the last
                                 value bias and relative bias, the mean value bias over the second half's
                                 evaluations (value_bias_second_half), wall time
  learning_summary.csv / .md     per algorithm and task: mean and std over seeds of that metric (the paper's Table:
                                 "the mean of the highest return values observed in the final 10 % of iteration
                                 steps per run"), mean value bias, and the paper's number for comparison
  curves_<task>.png              evaluation return against iterations, mean over seeds with min-max band

Modes (every number is also a command-line key):
  cpu: 64 x 64 networks, T = 10 for both chains, 4 envs x 1 step and one update of batch 128 per iteration,
       --iterations 3000 by default, 1 000 warm-up samples, alpha every 250 updates, evaluation every
       iterations / 20 with 3 episodes. Sized for this 2-core CPU (see docs/results.md for the time it took).
  gpu: the scripts' own networks (3 x 256, T = 20), 4 envs x 5 steps and one update of batch 256 per iteration,
       compiled diffusion chains (--no-compile to switch off; cpu mode: off, --compile to switch on),
       --iterations 30000 by default, meant for one H100 (about 10 minutes per DSAC-D run at an estimated
       20 ms per update; not measured: no GPU was lent to this task); run with --device cuda.
A second call with the same --out continues the first: finished runs are reused (wall_s blank), interrupted ones
resume from their checkpoints. The "compiled" column says whether the compiled chains ran compiled or fell back.

    python benchmarks/learning.py --mode cpu --algorithms DSACD,DACER,DSACT,SAC \\
        --tasks inverteddoublependulum,hopper --seeds 0,1,2 [--iterations N] [--out DIR] [--set KEY=VALUE ...]
"""
from __future__ import annotations

import argparse
import csv
import datetime
import os
import runpy
import shutil
import statistics
import sys
import time
import warnings
from typing import Any, Sequence

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from gops_dsacd.utils.cli import parse_value  # noqa: E402
from gops_dsacd.utils.config import KEYS, ConfigError, unknown_key_message  # noqa: E402
from gops_dsacd.utils.machine import cpu_name  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCRIPTS = {"DSACD": "dsac_d/dsac_d_diffusion_{task}_offserial.py", "DACER": "dacer/dacer_diffusion_{task}_offserial.py",
           "DSACT": "dsact/dsact_mlp_{task}_offserial.py", "SAC": "sac/sac_mlp_{task}_offserial.py",
           "TD3": "td3/td3_mlp_{task}_offserial.py"}
# reference_results.md: the paper's Table (mean of the best returns in the final 10 %, 1.5 M iterations)
PAPER = {("DSACD", "hopper"): 4573, ("DACER", "hopper"): 4104, ("DSACT", "hopper"): 3660, ("SAC", "hopper"): 2483,
         ("TD3", "hopper"): 3569,
         ("DSACD", "inverteddoublependulum"): 9360, ("DACER", "inverteddoublependulum"): 9360,
         ("DSACT", "inverteddoublependulum"): 9360, ("SAC", "inverteddoublependulum"): 9360,
         ("TD3", "inverteddoublependulum"): 9347}
MODES: dict[str, dict[str, Any]] = {
    "cpu": dict(iterations=3000, hidden=[64, 64], steps=10, vector_env_num=4, sample_batch_size=4,
                replay_batch_size=128, buffer_warm_size=1000, delay_alpha_update=250, num_eval_episode=3,
                compile=False),
    "gpu": dict(iterations=30000, hidden=None, steps=20, vector_env_num=4, sample_batch_size=20,
                replay_batch_size=256, buffer_warm_size=10000, delay_alpha_update=2000, num_eval_episode=5,
                compile=True),
}  # compile: compiled diffusion chains (docs/benchmarks.md), worth their minutes of compiling only on long runs


def run_kwargs(alg: str, task: str, seed: int, a: argparse.Namespace, folder: str) -> dict[str, Any]:
    script = os.path.join(ROOT, "example_train", SCRIPTS[alg].format(task=task))
    if not os.path.isfile(script):
        raise SystemExit(f"learning.py: no example script {os.path.relpath(script, ROOT)} for {alg} on {task}")
    kw = dict(runpy.run_path(script)["KWARGS"])
    m = MODES[a.mode]
    kw.update(seed=seed, max_iteration=a.iterations, save_folder=folder, progress_bar=False,
              vector_env_num=m["vector_env_num"], sample_batch_size=m["sample_batch_size"],
              replay_batch_size=m["replay_batch_size"], buffer_warm_size=m["buffer_warm_size"],
              eval_interval=max(1, a.iterations // 20), num_eval_episode=m["num_eval_episode"],
              apprfunc_save_interval=a.iterations, log_save_interval=max(1, a.iterations // 20),
              checkpoint_interval=max(1, a.iterations // 10),  # an interrupted benchmark resumes from the last one
              enable_cuda=a.device == "cuda")
    if m["hidden"] is not None:
        kw.update(value_hidden_sizes=m["hidden"], policy_hidden_sizes=m["hidden"])
    compiled = m["compile"] if a.compile is None else a.compile
    if alg in ("DSACD", "DACER"):
        kw.update(policy_num_steps=m["steps"], delay_alpha_update=m["delay_alpha_update"],
                  policy_compile_chain=compiled)
    if alg == "DSACD":
        kw.update(value_num_steps=m["steps"], value_compile_chain=compiled, value_compile_loss=compiled)
    kw.update(getattr(a, "overrides", {}))
    return kw


def run_status(folder: str, iterations: int) -> str:
    """"new" (no run in the folder), "finished" (its evaluations reach `iterations`: reused as it is),
    "unfinished" (it has a checkpoint: resumed) or "stopped before its first checkpoint" (started again)."""
    from gops_dsacd.trainer.checkpoint import checkpoint_path

    eval_csv = os.path.join(folder, "evaluation.csv")
    if not os.path.isdir(folder) or not os.listdir(folder):
        return "new"
    if os.path.isfile(eval_csv):
        with open(eval_csv) as f:
            done = [int(r["iteration"]) for r in csv.DictReader(f)]
        if done and max(done) >= iterations:
            return "finished"
    if os.path.isfile(checkpoint_path(folder)):
        return "unfinished"
    return "stopped before its first checkpoint"


def compile_status(kwargs: dict[str, Any]) -> str:
    """Whether the compiled parts this run asked for ran compiled: "off", "yes", or "fell back" with the error
    (torch.compile failures fall back to eager mode for the rest of the process; say so in the table)."""
    from gops_dsacd.apprfunc.diffusion_net import COMPILED_CHAIN, COMPILED_DVN_LOSS

    asked = [(k, f) for k, f in (("policy_compile_chain", COMPILED_CHAIN), ("value_compile_chain", COMPILED_CHAIN),
                                 ("value_compile_loss", COMPILED_DVN_LOSS)) if kwargs.get(k)]
    if not asked:
        return "off"
    errors = sorted({f.error for _, f in asked if f.error})
    if errors:
        return "fell back: " + "; ".join(e[:120] for e in errors)
    # a chain of fewer than COMPILE_MIN_ROWS rows stays eager, so a run can ask and never compile
    return "yes" if all(f.compiled is not None for _, f in asked) else "not reached"


def _mean_or_blank(values: list[float], digits: int) -> float | str:
    """The mean of the values that are not NaN, rounded; "" when there are none."""
    finite = [v for v in values if v == v]
    return round(statistics.mean(finite), digits) if finite else ""


def final_metric(eval_csv: str, iterations: int) -> dict[str, float]:
    """Best TAR among evaluations in the final 10 % of iterations; the last value bias (NaN if not recorded) and the
    mean value bias over the evaluations of the second half (one evaluation's bias swings by tens between
    neighbours, docs/results.md)."""
    with open(eval_csv) as f:
        rows = list(csv.DictReader(f))
    final = [r for r in rows if int(r["iteration"]) >= 0.9 * iterations] or rows[-1:]
    late = [float(r["value_bias"]) for r in rows if int(r["iteration"]) >= 0.5 * iterations and r.get("value_bias")]
    last = rows[-1]
    nan = float("nan")
    return {"best_final_tar": max(float(r["TAR"]) for r in final), "last_tar": float(last["TAR"]),
            "first_tar": float(rows[0]["TAR"]), "value_bias": float(last.get("value_bias") or nan),
            "value_relative_bias": float(last.get("value_relative_bias") or nan),
            "value_bias_second_half": statistics.mean(late) if late else nan}


def curves(eval_csvs: list[tuple[str, list[str]]], png: str, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(6.5, 4))
    for alg, files in eval_csvs:
        runs = []
        for path in files:
            with open(path) as f:
                rows = list(csv.DictReader(f))
            runs.append(([int(r["iteration"]) for r in rows], [float(r["TAR"]) for r in rows]))
        n = min(len(r[0]) for r in runs)
        x = np.array(runs[0][0][:n])
        y = np.array([r[1][:n] for r in runs])
        ax.plot(x, y.mean(0), label=f"{alg} ({len(runs)} seeds)")
        ax.fill_between(x, y.min(0), y.max(0), alpha=0.2)
    ax.set_xlabel("iteration (one update each)")
    ax.set_ylabel("evaluation return")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    plt.close(fig)


def write_outputs(rows: list[dict[str, Any]], a: argparse.Namespace, argv: Sequence[str]) -> list[dict[str, Any]]:
    """learning_runs.csv, and learning_summary.csv / .md over the runs finished so far."""
    with open(os.path.join(a.out, "learning_runs.csv"), "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    summary = []
    for task in dict.fromkeys(r["task"] for r in rows):
        for alg in dict.fromkeys(r["algorithm"] for r in rows):
            mine = [r for r in rows if r["task"] == task and r["algorithm"] == alg]
            if not mine:
                continue
            tars = [r["best_final_tar"] for r in mine]
            summary.append({"task": task, "algorithm": alg, "seeds": len(mine), "iterations": a.iterations,
                            "mean_best_final_tar": round(statistics.mean(tars), 1),
                            "std": round(statistics.pstdev(tars), 1),
                            "mean_relative_value_bias": _mean_or_blank([r["value_relative_bias"] for r in mine], 3),
                            "mean_value_bias_second_half": _mean_or_blank([r["value_bias_second_half"] for r in mine],
                                                                          1),
                            "paper_1.5M": PAPER.get((alg, task), ""),
                            "wall_s_per_run": _mean_or_blank([r["wall_s"] for r in mine if r["wall_s"] != ""], 1),
                            "compiled": "; ".join(sorted({r["compiled"] for r in mine}))})
    with open(os.path.join(a.out, "learning_summary.csv"), "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(summary[0]))
        writer.writeheader()
        writer.writerows(summary)
    head = list(summary[0])
    md = [f"Command: `python benchmarks/learning.py {' '.join(argv)}`; {datetime.date.today()}; {cpu_name()}, "
          f"{os.cpu_count()} cores, device {a.device}, {a.threads} torch thread(s). Budget: {a.iterations} "
          f"iterations per run ({a.mode} mode), not the paper's 1.5 M.", "",
          "| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|",
          *["| " + " | ".join(str(r[k]) for k in head) + " |" for r in summary]]
    with open(os.path.join(a.out, "learning_summary.md"), "w") as f:
        f.write("\n".join(md) + "\n")
    return summary


def parse(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--mode", choices=tuple(MODES), default="cpu")
    p.add_argument("--algorithms", default="DSACD,DACER,DSACT,SAC")
    p.add_argument("--tasks", default="inverteddoublependulum,hopper")
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--iterations", type=int, default=None, help="update budget per run (default: the mode's)")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--compile", action=argparse.BooleanOptionalAction, default=None,
                   help="compiled diffusion chains (default: off in cpu mode, on in gpu mode)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a key in every run, after the mode's (repeatable; an ablation: "
                        "--set value_mean_head_target=sample); parsed and checked like the train scripts' flags")
    p.add_argument("--out", default=None, help="a folder of an earlier call with the same arguments continues it: "
                   "finished runs are reused, interrupted ones resumed from their checkpoints")
    a = p.parse_args(argv)
    a.overrides = {}
    for item in a.set:
        key, sep, text = item.partition("=")
        if not sep or key not in KEYS:
            p.error(f"--set {item!r}: " + ("expected KEY=VALUE" if not sep else unknown_key_message(key)))
        try:
            a.overrides[key] = parse_value(key, text)
        except ConfigError as e:
            p.error(f"--set {item!r}: {e}")
    a.iterations = a.iterations or MODES[a.mode]["iterations"]
    if a.mode == "gpu" and a.device == "cpu":
        print("learning.py: --mode gpu sizes the runs for a GPU but --device is cpu: add --device cuda to train on "
              "the GPU", file=sys.stderr)
    for alg in a.algorithms.split(","):
        if alg not in SCRIPTS:
            p.error(f"--algorithms: {alg!r}; allowed: {', '.join(SCRIPTS)}")
    a.out = a.out or os.path.join(ROOT, "results", "learning_benchmark", a.mode)
    return a


def main(argv: Sequence[str] | None = None) -> list[dict[str, Any]]:
    argv = sys.argv[1:] if argv is None else list(argv)
    a = parse(argv)
    import torch

    from gops_dsacd.train import train

    torch.set_num_threads(a.threads)
    algs, tasks = a.algorithms.split(","), a.tasks.split(",")
    seeds = [int(s) for s in a.seeds.split(",")]
    os.makedirs(a.out, exist_ok=True)
    rows: list[dict[str, Any]] = []
    for seed in seeds:  # seed-major: an interrupted benchmark still holds complete comparisons
        for task in tasks:
            for alg in algs:
                folder = os.path.join(a.out, "runs", task, f"{alg}_seed{seed}")
                t0 = time.time()
                kwargs = run_kwargs(alg, task, seed, a, folder)
                status = run_status(folder, a.iterations)
                if status == "unfinished":  # an interrupted benchmark (a device's time limit): continue that run
                    kwargs["resume_from"] = folder
                elif status == "stopped before its first checkpoint":  # nothing to continue from: start again
                    shutil.rmtree(folder)
                    status = "new"
                if status != "finished":
                    with warnings.catch_warnings():  # the scripts' keys another mode leaves unread; not the
                        warnings.simplefilter("ignore", UserWarning)  # compile fallback's RuntimeWarning
                        train(kwargs)
                row = {"task": task, "algorithm": alg, "seed": seed, "iterations": a.iterations,
                       **final_metric(os.path.join(folder, "evaluation.csv"), a.iterations),
                       "wall_s": round(time.time() - t0, 1) if status == "new" else "",
                       "run": {"new": "trained", "unfinished": "resumed", "finished": "reused"}[status],
                       "compiled": compile_status(kwargs) if status != "finished" else "n/a (reused)"}
                rows.append(row)
                print(f"{task} {alg} seed {seed}: best final TAR {row['best_final_tar']:.1f}, "
                      f"bias {row['value_bias']:.2f}, {row['wall_s']} s", flush=True)
                write_outputs(rows, a, argv)
    for task in tasks:
        curves([(alg, [os.path.join(a.out, "runs", task, f"{alg}_seed{s}", "evaluation.csv") for s in seeds])
                for alg in algs], os.path.join(a.out, f"curves_{task}.png"),
               f"{task}, {a.iterations} iterations ({a.mode} mode), {len(seeds)} seeds")
    summary = write_outputs(rows, a, argv)
    print(open(os.path.join(a.out, "learning_summary.md")).read())
    return summary


if __name__ == "__main__":
    main()
