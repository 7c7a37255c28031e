"""The paper's summary of a run's evaluations (evaluation.csv), shared by benchmarks/learning.py and
example_run/compare_runs.py."""
from __future__ import annotations

import csv
import statistics


def final_metric(eval_csv: str, iterations: int | None = None) -> dict[str, float]:
    """Best TAR among evaluations in the final 10 % of iterations (the paper's metric, per run; None: of the run's
    own evaluated iterations); the last value bias (NaN if not recorded) and the mean value bias over the
    evaluations of the second half (one evaluation's bias swings by tens between neighbours, docs/results.md)."""
    with open(eval_csv) as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{eval_csv} holds no evaluation yet")
    if iterations is None:
        iterations = int(rows[-1]["iteration"])
    final = [r for r in rows if int(r["iteration"]) >= 0.9 * iterations] or rows[-1:]
    late = [float(r["value_bias"]) for r in rows if int(r["iteration"]) >= 0.5 * iterations and r.get("value_bias")]
    last = rows[-1]
    nan = float("nan")
    return {"best_final_tar": max(float(r["TAR"]) for r in final), "last_tar": float(last["TAR"]),
            "first_tar": float(rows[0]["TAR"]), "value_bias": float(last.get("value_bias") or nan),
            "value_relative_bias": float(last.get("value_relative_bias") or nan),
            "value_bias_second_half": statistics.mean(late) if late else nan}
