"""Learning benchmark: algorithms x tasks x seeds at a fixed update budget, with the paper's metric.

Each run takes the KWARGS of the algorithm's example_train script for the task (the paper's settings), then the
mode's overrides (budget, network sizes, chain length, warm-up), and trains with the serial trainer. Written to
--out (default results/learning_benchmark/<mode>/):
  runs/<task>/<alg>_seed<k>/     every run's own results folder (config.json, evaluation.csv, networks, ...)
  runs/<task>/<alg>_seed<k>.overrides.json   the --set overrides of the call that started it (checked on reuse)
  learning_runs.csv              one row per run: best evaluation return in the final 10 % of iterations, the last
                                 value bias and relative bias, the mean value bias over the second half's
                                 evaluations (value_bias_second_half), wall time, and its settings (the mode and
                                 the --set overrides)
  learning_summary.csv / .md     per task, algorithm, budget and settings: mean and std over seeds of that metric
                                 (the paper's Table: "the mean of the highest return values observed in the final
                                 10 % of iteration steps per run"), mean value bias, and the paper's number
  curves_<task>_<N>it.png        evaluation return against iterations, mean over seeds with min-max band: every run
                                 of the tables at this call's budget N, earlier calls' included

Modes (every number is also a command-line key):
  cpu: 64 x 64 networks, T = 10 for both chains, 4 envs x 1 step and one update of batch 128 per iteration,
       --iterations 3000 by default, 1 000 warm-up samples, alpha every 250 updates, evaluation every
       iterations / 20 with 3 episodes. Sized for this 2-core CPU (see docs/results.md for the time it took).
  gpu: the scripts' own networks (3 x 256, 3 x 512 for Humanoid; T = 20), 4 envs x 5 steps and one update of
       batch 256 per iteration, eager chains (--compile for compiled ones: minutes of compiling per algorithm),
       --iterations 5000 and a grid of Hopper x DSACD, DACER, DSACT, SAC x seed 0 by default, sized for about 10
       minutes on one H100; run with --device cuda. The size is an estimate, not a measurement (no GPU was lent to
       this project's sessions): 5 000 updates at an estimated 20 ms are under 2 minutes per DSAC-D run, with
       acting (batch-4 chains, 5 per iteration) and 20 evaluations of 5 episodes on top. Give --tasks, --seeds,
       --algorithms and --iterations for a larger grid.
A second call with the same --out continues the first: finished runs are reused (with the wall time of the call that
trained them), interrupted ones resume from their checkpoints (their wall time is then the trainer's training time
over all the calls, the last evaluation's total_time_s, start-up left out), and the tables keep the rows of earlier
calls for other runs (calls side by side, one per task, merge theirs under a lock; learning_commands.txt lists the
commands; a call that would train a run another call is training stops before any training). A run folder trained
with other settings (another budget, mode or --set) stops the call before any training, naming the keys: give such a
call its own --out. The "compiled" column says whether the compiled chains ran compiled or fell back.

    python benchmarks/learning.py --mode cpu --algorithms DSACD,DACER,DSACT,SAC \\
        --tasks inverteddoublependulum,hopper --seeds 0,1,2 [--iterations N] [--out DIR] [--set KEY=VALUE ...]
"""
from __future__ import annotations

import argparse
import contextlib
import csv
import datetime
import fcntl
import json
import os
import runpy
import shutil
import statistics
import sys
import time
import warnings
from typing import Any, Sequence

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from gops_dsacd.utils.cli import parse_set_overrides, positive_int  # noqa: E402
from gops_dsacd.utils.common import write_text_atomic  # noqa: E402
from gops_dsacd.utils.config import ConfigError  # noqa: E402
from gops_dsacd.utils.machine import cpu_name  # noqa: E402
from gops_dsacd.utils.run_results import final_metric  # noqa: E402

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
    "gpu": dict(iterations=5000, hidden=None, steps=20, vector_env_num=4, sample_batch_size=20,
                replay_batch_size=256, buffer_warm_size=10000, delay_alpha_update=2000, num_eval_episode=5,
                compile=False),
}  # compile: compiled diffusion chains (docs/benchmarks.md), worth their minutes of compiling only on long runs


CONTROLLED = {"seed": "--seeds", "max_iteration": "--iterations", "save_folder": "--out",
              "resume_from": "--out (a second call continues the runs there)"}  # keys --set may not touch


def known_tasks(algs: Sequence[str]) -> list[str]:
    """Tasks with an example script for every one of the algorithms."""
    import glob

    found = None
    for alg in algs:
        head, tail = SCRIPTS[alg].split("{task}")
        names = {os.path.basename(f)[len(os.path.basename(head)):-len(tail)]
                 for f in glob.glob(os.path.join(ROOT, "example_train", head + "*" + tail))}
        found = names if found is None else found & names
    return sorted(found or ())


def script_path(alg: str, task: str) -> str:
    return os.path.join(ROOT, "example_train", SCRIPTS[alg].format(task=task))


def run_kwargs(alg: str, task: str, seed: int, a: argparse.Namespace, folder: str) -> dict[str, Any]:
    script = script_path(alg, task)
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


BOOKKEEPING_KEYS = ("save_folder", "resume_from", "progress_bar")  # may differ between calls; all else may not


def overrides_path(folder: str) -> str:
    """The --set overrides of the call that started the run in `folder`, beside it (a new run's folder must be
    empty when training starts)."""
    return folder.rstrip(os.sep) + ".overrides.json"


def _holds(recorded: Any, wanted: Any, key: str) -> bool:
    """Whether config.json's value is the one asked for. env_kwargs (and the mappings in it) may hold more: the
    env's own defaults, and its tables merged with what was given (docs/environments.md), so every entry asked for
    must be there with its value, and the rest is not compared (every reuse of a vehicle or toy env's run was
    refused as "other settings")."""
    if key == "env_kwargs":
        recorded, wanted = recorded or {}, wanted or {}  # None: no keyword given
    if isinstance(recorded, dict) and isinstance(wanted, dict):
        return all(k in recorded and _holds(recorded[k], v, k) for k, v in wanted.items())
    return recorded == wanted


def run_status(folder: str, kwargs: dict[str, Any]) -> str:
    """"new" (no run in the folder), "finished" (its evaluations reach max_iteration: reused as it is),
    "unfinished" (it has a checkpoint: resumed) or "stopped before its first checkpoint" (started again).

    A run in the folder must have been trained with these kwargs (its config.json): a reused or resumed run with
    other settings would report, or continue with, numbers the table does not describe. SystemExit names the keys.
    """
    from gops_dsacd.trainer.checkpoint import checkpoint_path

    if not os.path.isdir(folder) or not os.listdir(folder):
        return "new"
    eval_csv, config_json = os.path.join(folder, "evaluation.csv"), os.path.join(folder, "config.json")
    done: list[int] = []
    if os.path.isfile(eval_csv):
        with open(eval_csv) as f:
            done = [int(r["iteration"]) for r in csv.DictReader(f)]
    if os.path.isfile(config_json):
        with open(config_json) as f:
            run = json.load(f)
        wanted = json.loads(json.dumps(kwargs))  # as config.json stores them (lists, not tuples)
        changed = [k for k in wanted if k not in BOOKKEEPING_KEYS and not _holds(run.get(k), wanted[k], k)]
        # and a --set of the call that trained it, dropped in this call (the keys it left to defaults are not in
        # kwargs, so the comparison above cannot see it): each call records its overrides in the run folder
        overrides = overrides_path(folder)
        if os.path.isfile(overrides):
            with open(overrides) as f:
                earlier = json.load(f)
            changed += [k for k in earlier if k not in wanted and k not in changed]
        if changed:
            pairs = ", ".join(f"{k}={wanted.get(k, '<its default>')!r} (the run has {run.get(k)!r})"
                              for k in changed[:6])
            raise SystemExit(f"learning.py: {folder} holds a run with other settings: {pairs}"
                             f"{' ...' if len(changed) > 6 else ''}; give this call its own --out")
    if done and max(done) >= kwargs["max_iteration"]:
        return "finished"
    if os.path.isfile(checkpoint_path(folder)):
        return "unfinished"
    if done and max(done) >= kwargs["checkpoint_interval"]:  # trained past a checkpoint that is gone: keep it
        raise SystemExit(f"learning.py: {folder} has evaluations up to iteration {max(done)} but no checkpoint to "
                         "resume from; move it away (it is not deleted) or give this call its own --out")
    return "stopped before its first checkpoint"


def compile_status(kwargs: dict[str, Any]) -> str:
    """Whether the compiled parts this run asked for ran compiled: "off", "yes", or "fell back" with the error
    (torch.compile failures fall back to eager mode for the rest of the process; say so in the table)."""
    from gops_dsacd.apprfunc.diffusion_net import COMPILED_CHAIN
    from gops_dsacd.apprfunc.diffusion_value_net import COMPILED_DVN_LOSS

    asked = [(k, f) for k, f in (("policy_compile_chain", COMPILED_CHAIN), ("value_compile_chain", COMPILED_CHAIN),
                                 ("value_compile_loss", COMPILED_DVN_LOSS)) if kwargs.get(k)]
    if not asked:
        return "off"
    errors = sorted({f.error for _, f in asked if f.error})
    if errors:
        return "fell back: " + "; ".join(e[:120] for e in errors)
    # a chain of fewer than COMPILE_MIN_ROWS rows stays eager, so a run can ask and never compile
    return "yes" if all(f.compiled is not None for _, f in asked) else "not reached"


def _mean_or_blank(values: list[float], digits: int, count_missing: bool = False) -> float | str:
    """The mean of the values that are not NaN, rounded; "" when there are none. count_missing: where some are NaN,
    "mean (k of n)", so that a mean over fewer runs than the row's seeds says so."""
    finite = [v for v in values if v == v]
    if not finite:
        return ""
    mean = round(statistics.mean(finite), digits)
    return f"{mean} ({len(finite)} of {len(values)})" if count_missing and len(finite) < len(values) else mean


def training_time(eval_csv: str) -> float | str:
    """A resumed run's wall time: the trainer's training time summed over the calls that ran it (total_time_s of
    its last evaluation; start-up left out), since this call saw only its own part. Blank without one."""
    with open(eval_csv) as f:
        rows = list(csv.DictReader(f))
    last = rows[-1].get("total_time_s", "") if rows else ""
    return round(float(last), 1) if last not in ("", None) else ""


def curves(eval_csvs: list[tuple[str, list[str]]], png: str, title: str) -> None:
    from gops_dsacd.utils.plot import plot_grouped_returns  # lazy: matplotlib

    plot_grouped_returns(eval_csvs, png, title)


RUN_KEY = ("task", "algorithm", "seed", "iterations")
GROUP_KEY = ("task", "algorithm", "iterations", "settings")  # runs averaged together in the summary


def refuse_unread_overrides(plan: list[tuple], overrides: dict[str, Any]) -> None:
    """SystemExit, before any run trains, where an algorithm of the grid does not read a --set key: its rows would
    carry the key in their settings label as ordinary runs (train's UnreadKeyWarning is muted here, for the scripts'
    own keys that a mode leaves unread)."""
    if not overrides:
        return
    from gops_dsacd.train import build_algorithm
    from gops_dsacd.utils.config import unread_algorithm_keys

    seen: set[tuple[str, str]] = set()
    for _, task, alg, _, kwargs, _ in plan:
        if (task, alg) in seen:
            continue
        seen.add((task, alg))
        unread = unread_algorithm_keys(overrides, getattr(build_algorithm(kwargs), "keys_read", None))
        if unread:
            raise SystemExit(f"learning.py: --set {', '.join(unread)}: {alg} does not read "
                             f"{'it' if len(unread) == 1 else 'them'} (its rows would be ordinary runs labelled "
                             "with it); run that algorithm in a call without it")


def settings_label(a: argparse.Namespace, alg: str | None = None) -> str:
    """What, besides the budget, sets a run's numbers: the mode, the device, compiled chains (DSAC-D's and DACER's
    only: the other algorithms have none) and the --set overrides. Runs of one algorithm and task with other
    settings (earlier calls into the same --out) form their own rows in the summary."""
    overrides = getattr(a, "overrides", {})
    compiled = (MODES[a.mode]["compile"] if a.compile is None else a.compile) and alg in (None, "DSACD", "DACER")
    return "; ".join([f"{a.mode} mode"] + ([f"device {a.device}"] if a.device != "cpu" else [])
                     + (["compiled chains"] if compiled else []) + [f"{k}={overrides[k]!r}" for k in sorted(overrides)])


@contextlib.contextmanager
def out_lock(out: str):
    """Calls that share --out (one per task, side by side) merge their rows one at a time."""
    with open(os.path.join(out, ".learning.lock"), "w") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def run_lock(folder: str) -> Any:
    """An exclusive lock on a run this call will train, held until the call ends (the returned open file): a second
    call that would train the same run at the same time stops before any training, naming it."""
    os.makedirs(os.path.dirname(folder), exist_ok=True)
    f = open(folder.rstrip(os.sep) + ".lock", "w")
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.close()
        raise SystemExit(f"learning.py: another call is training {folder} now; give this call other seeds, tasks "
                         "or algorithms, or its own --out") from None
    return f


def _csv_text(rows: list[dict[str, Any]]) -> str:
    import io

    buf = io.StringIO()
    fields = list(dict.fromkeys(k for r in rows for k in r))  # rows of earlier versions may lack a column
    writer = csv.DictWriter(buf, fieldnames=fields, restval="")
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()


def merged_rows(out: str, rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """This call's rows after the rows of earlier calls with the same --out for other runs (learning_runs.csv)."""
    path = os.path.join(out, "learning_runs.csv")
    if not os.path.isfile(path):
        return list(rows)
    mine = {tuple(str(r[k]) for k in RUN_KEY) for r in rows}
    with open(path) as f:
        earlier = list(csv.DictReader(f))
    by_run = {tuple(r[k] for k in RUN_KEY): r for r in earlier}
    for r in rows:  # a run this call reused keeps the wall time and compile status of the call that trained it
        trained = by_run.get(tuple(str(r[k]) for k in RUN_KEY), {})
        if r["wall_s"] == "" and trained.get("wall_s", "") != "":
            r["wall_s"] = float(trained["wall_s"])
        if r["compiled"] == "n/a (reused)" and trained.get("compiled", "") not in ("", "n/a (reused)"):
            r["compiled"] = trained["compiled"]
    old = [r for r in earlier if tuple(r[k] for k in RUN_KEY) not in mine]
    for r in old:  # back to numbers, as this call's rows
        r["settings"] = r.get("settings") or ""  # "": a row written before the column existed
        for k, v in r.items():
            if k not in ("task", "algorithm", "run", "compiled", "settings") and v not in ("", None):
                r[k] = float(v) if k not in ("seed", "iterations") else int(v)
    return old + list(rows)


def write_outputs(rows: list[dict[str, Any]], a: argparse.Namespace, argv: Sequence[str],
                  curve_tasks: Sequence[str] = ()) -> list[dict[str, Any]]:
    """learning_runs.csv (this call's runs and those of earlier calls with the same --out), and
    learning_summary.csv / .md over all of them, per task, algorithm, budget and settings; curves_<task>.png for
    each of curve_tasks, from the same rows at this call's budget."""
    with out_lock(a.out):
        rows = merged_rows(a.out, rows)
        write_text_atomic(os.path.join(a.out, "learning_runs.csv"), _csv_text(rows))
        commands = os.path.join(a.out, "learning_commands.txt")
        seen = open(commands).read().splitlines() if os.path.isfile(commands) else []
        command = f"python benchmarks/learning.py {' '.join(argv)}".rstrip()
        if command not in seen:
            seen.append(command)
            write_text_atomic(commands, "\n".join(seen) + "\n")
        summary = []
        groups = dict.fromkeys(tuple(r[k] for k in GROUP_KEY) for r in rows)
        for task, alg, iterations, settings in groups:
            mine = [r for r in rows if tuple(r[k] for k in GROUP_KEY) == (task, alg, iterations, settings)]
            tars = [r["best_final_tar"] for r in mine]
            summary.append({"task": task, "algorithm": alg, "seeds": len(mine), "iterations": iterations,
                            "settings": settings,
                            "mean_best_final_tar": round(statistics.mean(tars), 1),
                            "std": round(statistics.pstdev(tars), 1),
                            "mean_relative_value_bias": _mean_or_blank([r["value_relative_bias"] for r in mine], 3,
                                                                       count_missing=True),
                            "mean_value_bias_second_half": _mean_or_blank([r["value_bias_second_half"] for r in mine],
                                                                          1),
                            "paper_1.5M": PAPER.get((alg, task), ""),
                            "wall_s_per_run": _mean_or_blank([r["wall_s"] for r in mine if r["wall_s"] != ""], 1),
                            "compiled": "; ".join(sorted({r["compiled"] for r in mine}))})
        write_text_atomic(os.path.join(a.out, "learning_summary.csv"), _csv_text(summary))
        head = list(summary[0])
        budgets = sorted({r["iterations"] for r in summary})
        md = ["Commands: " + "; ".join(f"`{c}`" for c in seen) + f". {datetime.date.today()}; {cpu_name()}, "
              f"{os.cpu_count()} cores; the last call: device {a.device}, {a.threads} torch thread(s). Budget: "
              f"{' / '.join(map(str, budgets))} iterations per run (the iterations column), not the paper's 1.5 M. "
              "mean_relative_value_bias: each run's last evaluation (\"(k of n)\": over the k runs that have one; the "
              "evaluator omits it where mean |G| < 1e-3 mean |Q|: returns near zero, or a critic a thousand times "
              "the returns, which the value bias itself shows); mean_value_bias_second_half: the mean over "
              "the second half's evaluations.", "",
              "| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|",
              *["| " + " | ".join(str(r[k]) for k in head) + " |" for r in summary]]
        write_text_atomic(os.path.join(a.out, "learning_summary.md"), "\n".join(md) + "\n")
        for task in curve_tasks:
            runs = [r for r in rows if r["task"] == task and r["iterations"] == a.iterations]
            several = len({r["settings"] for r in runs}) > 1
            files: dict[str, list[str]] = {}
            for r in runs:
                label = r["algorithm"] + (f" ({r['settings'] or 'settings not recorded'})" if several else "")
                files.setdefault(label, []).append(
                    os.path.join(a.out, "runs", task, f"{r['algorithm']}_seed{r['seed']}", "evaluation.csv"))
            curves(list(files.items()), os.path.join(a.out, f"curves_{task}_{a.iterations}it.png"),
                   f"{task}, {a.iterations} iterations, {len({r['seed'] for r in runs})} seed(s)")
    return summary


def parse(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--mode", choices=tuple(MODES), default="cpu")
    p.add_argument("--algorithms", default="DSACD,DACER,DSACT,SAC")
    p.add_argument("--tasks", default=None, help="default: inverteddoublependulum,hopper (gpu mode: hopper)")
    p.add_argument("--seeds", default=None, help="default: 0,1,2 (gpu mode: 0)")
    p.add_argument("--iterations", type=positive_int, default=None,
                   help="update budget per run (default: the mode's)")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    p.add_argument("--threads", type=positive_int, default=1)
    p.add_argument("--compile", action=argparse.BooleanOptionalAction, default=None,
                   help="compiled diffusion chains (default: off)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a key in every run, after the mode's (repeatable; an ablation: "
                        "--set value_mean_head_target=sample); parsed and checked like the train scripts' flags")
    p.add_argument("--out", default=None, help="a folder of an earlier call with the same arguments continues it: "
                   "finished runs are reused, interrupted ones resumed from their checkpoints")
    a = p.parse_args(argv)
    try:
        a.overrides = parse_set_overrides(a.set, CONTROLLED)
    except ConfigError as e:
        p.error(str(e))
    if a.iterations is None:
        a.iterations = MODES[a.mode]["iterations"]
    if a.tasks is None:  # the gpu mode's grid fits about 10 minutes on one H100 (an estimate)
        a.tasks = "hopper" if a.mode == "gpu" else "inverteddoublependulum,hopper"
    if a.seeds is None:
        a.seeds = "0" if a.mode == "gpu" else "0,1,2"
    if a.mode == "gpu" and a.device == "cpu":
        print("learning.py: --mode gpu sizes the runs for a GPU but --device is cpu: add --device cuda to train on "
              "the GPU", file=sys.stderr)
    for alg in a.algorithms.split(","):
        if alg not in SCRIPTS:
            p.error(f"--algorithms: {alg!r}; allowed: {', '.join(SCRIPTS)}")
    for option in ("algorithms", "tasks", "seeds"):
        items = getattr(a, option).split(",")
        if len(set(items)) != len(items) or "" in items:
            p.error(f"--{option} {getattr(a, option)!r}: allowed: distinct comma-separated names or numbers")
    if not all(s.isdigit() for s in a.seeds.split(",")):
        p.error(f"--seeds {a.seeds!r}: allowed: comma-separated non-negative integers, e.g. 0,1,2")
    seeds = [int(s) for s in a.seeds.split(",")]
    if len(set(seeds)) != len(seeds):  # 0 and 00 name one run folder
        p.error(f"--seeds {a.seeds!r}: allowed: distinct integers (a seed is given twice)")
    if a.device == "cuda":
        import torch

        if not torch.cuda.is_available():  # before any folder is made
            p.error("--device cuda: this torch sees no CUDA device (torch.cuda.is_available() is False)")
    missing = [f"{alg} on {task}" for task in a.tasks.split(",") for alg in a.algorithms.split(",")
               if not os.path.isfile(script_path(alg, task))]
    if missing:  # before any run starts, not when the grid reaches it
        p.error(f"--tasks {a.tasks!r}: no example script for {', '.join(missing)}; allowed tasks: "
                f"{', '.join(known_tasks(a.algorithms.split(',')))}")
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
    plan = []  # every run's kwargs and status first: a folder with other settings stops the call before training
    for seed in seeds:  # seed-major: an interrupted benchmark still holds complete comparisons
        for task in tasks:
            for alg in algs:
                folder = os.path.join(a.out, "runs", task, f"{alg}_seed{seed}")
                kwargs = run_kwargs(alg, task, seed, a, folder)
                plan.append((seed, task, alg, folder, kwargs, run_status(folder, kwargs)))
    refuse_unread_overrides(plan, getattr(a, "overrides", {}))
    # locks on the runs this call trains, held while their open files live: until this call ends
    locks = [run_lock(folder) for _, _, _, folder, _, status in plan if status != "finished"]
    rows: list[dict[str, Any]] = []
    for seed, task, alg, folder, kwargs, status in plan:
        t0 = time.time()
        if status == "unfinished":  # an interrupted benchmark (a device's time limit): continue that run
            kwargs["resume_from"] = folder
        elif status == "stopped before its first checkpoint":  # nothing to continue from: start again
            shutil.rmtree(folder)
            status = "new"
        if status == "new":  # written first: a time limit may stop the training
            os.makedirs(os.path.dirname(folder), exist_ok=True)
            write_text_atomic(overrides_path(folder), json.dumps(getattr(a, "overrides", {}), sort_keys=True))
        if status != "finished":
            with warnings.catch_warnings():  # the scripts' keys another mode leaves unread; not the
                warnings.simplefilter("ignore", UserWarning)  # compile fallback's RuntimeWarning
                train(kwargs)
        row = {"task": task, "algorithm": alg, "seed": seed, "iterations": a.iterations,
               **final_metric(os.path.join(folder, "evaluation.csv"), a.iterations),
               "wall_s": (round(time.time() - t0, 1) if status == "new" else
                          training_time(os.path.join(folder, "evaluation.csv")) if status == "unfinished" else ""),
               "run": {"new": "trained", "unfinished": "resumed", "finished": "reused"}[status],
               "compiled": compile_status(kwargs) if status != "finished" else "n/a (reused)",
               "settings": settings_label(a, alg)}
        rows.append(row)
        print(f"{task} {alg} seed {seed}: best final TAR {row['best_final_tar']:.1f}, "
              f"bias {row['value_bias']:.2f}, {row['wall_s']} s", flush=True)
        write_outputs(rows, a, argv, curve_tasks=[task])  # a call cut off by a time limit still leaves them
    summary = write_outputs(rows, a, argv)
    for lock in locks:
        lock.close()
    print(open(os.path.join(a.out, "learning_summary.md")).read())
    return summary


if __name__ == "__main__":
    main()
