"""DSAC-D variants on Pendulum with the DACER Pendulum test's settings (docs/diffusion.md, "Making DSAC-D learn").

    python benchmarks/dsacd_pendulum_ablation.py NAME '{"value_mean_head_body": "shared"}' [--out DIR]

Trains DSACD (64 x 64 networks, T = 10 for both chains, seed 0, 1 torch thread; overrides as JSON) and prints the
evaluation returns (every 500 iterations) and the wall time. Any key of the flat kwargs dict can be overridden,
e.g. '{"max_iteration": 8000, "value_mean_estimator": "sample_mean", "value_mean_samples": 4}'.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time

import torch

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from gops_dsacd.train import train  # noqa: E402
from tests.conftest import pendulum_kwargs  # noqa: E402
from tests.test_dacer import PENDULUM  # noqa: E402


def main(argv: list[str] | None = None) -> list[float]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("name")
    p.add_argument("overrides", nargs="?", default="{}")
    p.add_argument("--out", default=os.path.join(ROOT, "results", "dsacd_pendulum_ablation"))
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    over = json.loads(a.overrides)
    kw = pendulum_kwargs("DSACD", os.path.join(a.out, a.name), **PENDULUM, policy_func_type="DIFFUSION",
                         policy_func_name="DiffusionNet", policy_num_steps=10, policy_hidden_activation="mish",
                         delay_alpha_update=500, value_func_type="DIFFUSION", value_func_name="DiffusionValueNet",
                         value_num_steps=10, value_hidden_activation="mish")
    kw.update(over)
    t0 = time.time()
    folder = train(kw)["save_folder"]
    with open(os.path.join(folder, "evaluation.csv")) as f:
        evals = [round(float(r["TAR"])) for r in csv.DictReader(f)]
    print(a.name, over, "evals", evals, "time", round(time.time() - t0), flush=True)
    return evals


if __name__ == "__main__":
    main()
