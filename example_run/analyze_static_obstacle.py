"""Scenario 1 analysis: N stochastic rollouts of a trained policy from the symmetric start (obstacle exactly on the
centre line), each classified as a left pass, a right pass or a failure, all drawn over the road.

    python example_run/analyze_static_obstacle.py results/veh_meeting_static_obstacle/DSACT_<time> --runs 50
    python example_run/analyze_static_obstacle.py <folder> --iteration last --deterministic

Writes into <folder>/static_obstacle_<iteration>/ (or --out): runs.csv (class, return, steps, max/min y per run),
summary.csv (counts and mean return) and trajectories.png. A DSAC-D (diffusion) policy that keeps both modes shows
two families; a unimodal Gaussian policy (DSAC-T) one.
"""
from __future__ import annotations

import argparse
import os

from gops_dsacd.create_pkg.create_env import create_env
from gops_dsacd.env.env_vehicle import analysis
from gops_dsacd.utils.policy_runner import load_policy

ENV_ID = "veh_meeting_static_obstacle"


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("folder", help="results folder with config.json and apprfunc/")
    p.add_argument("--iteration", default="best", help='saved iteration, "best" (default) or "last"')
    p.add_argument("--runs", type=int, default=50, help="rollouts from the symmetric start")
    p.add_argument("--deterministic", action="store_true", help="the policy's mode instead of sampling")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None, help="output folder")
    a = p.parse_args(argv)
    if a.runs < 1:
        p.error(f"--runs {a.runs}: allowed: an integer >= 1")
    args, alg, path = load_policy(a.folder, a.iteration)
    if args["env_id"] != ENV_ID:
        raise SystemExit(f"{a.folder} was trained on env_id={args['env_id']!r}; this analysis needs {ENV_ID!r}")
    out = a.out or os.path.join(a.folder, "static_obstacle_" + os.path.splitext(os.path.basename(path))[0])
    os.makedirs(out, exist_ok=True)
    env = create_env(**{**args, "reward_scale": 1.0, "render_mode": None})
    result = analysis.static_obstacle_runs(env, analysis.network_policy(alg.networks, a.deterministic), a.runs, a.seed)
    env.close()
    mode = "deterministic" if a.deterministic else "stochastic"
    analysis.write_static_obstacle_csv(result, os.path.join(out, "runs.csv"))
    c = result["counts"]
    analysis.write_csv(os.path.join(out, "summary.csv"), ["left", "right", "failure", "mean_return", "policy"],
                       [(c["left"], c["right"], c["failure"], round(result["mean_return"], 4), mode)])
    analysis.plot_static_obstacle(result, os.path.join(out, "trajectories.png"),
                                  f"{args['algorithm']}: {a.runs} {mode} runs from the symmetric start "
                                  f"(left {c['left']}, right {c['right']}, failure {c['failure']})")
    print(f"{args['algorithm']} ({os.path.basename(path)}), {a.runs} {mode} runs: left {c['left']}, "
          f"right {c['right']}, failure {c['failure']}, mean return {result['mean_return']:.2f}")
    print(f"plots and CSV in {out}")
    return {**result, "out_dir": out}


if __name__ == "__main__":
    main()
