"""Scenario 1 analysis: N stochastic rollouts of a trained policy from the symmetric start (obstacle exactly on the
centre line), each classified as a left pass, a right pass or a failure, all drawn over the road.

    python example_run/analyze_static_obstacle.py results/veh_meeting_static_obstacle/DSACT_<time>_s<seed> --runs 50
    python example_run/analyze_static_obstacle.py <folder> --iteration last --deterministic
    python example_run/analyze_static_obstacle.py <folder> --iteration all --runs 50

Writes into <folder>/static_obstacle_<network>/ (static_obstacle_<network>_deterministic/ with
--deterministic, and _seed<N> after it with a --seed other than 0; or --out): runs.csv (class, return, steps,
max/min y per run), summary.csv (counts, mean return, runs, seed and the policy mode) and trajectories.png. A
DSAC-D (diffusion) policy that keeps both modes shows two families; a unimodal Gaussian policy (DSAC-T) one.
`--iteration all` runs every saved network (the numbered apprfunc_<it>.pkl, and a best network saved between
two save intervals, apprfunc_<it>_opt.pkl) with the same seeds and writes
<folder>/static_obstacle_all/ (the same suffixes; or --out): families.csv (one row per network: counts, mean return, the evaluation return
logged at that iteration) and families.png, so that one can see whether a split holds from network to network.
<network> is the loaded .pkl's name: apprfunc_<iteration>, or apprfunc_<iteration>_opt for the best one.

`--starts drawn` rolls out from the env's drawn starts instead (the obstacle's distance and lateral offset, the
ego's offsets; seeds 50 000 on by default, above those training and evaluation reset with), and compares each
pass with the shorter way round, away from the obstacle's offset to the reference line ("away"). A policy whose
side follows the offset shows both families over the starts, whether or not it keeps both from one start; one
that passes on its side whatever the offset shows one. The folders get a _drawn suffix; the trajectories are
drawn from each run's obstacle centre.

    python example_run/analyze_static_obstacle.py <folder> --starts drawn --runs 100 --deterministic
"""
from __future__ import annotations

import argparse
import os
from typing import Any

from gops_dsacd.create_pkg.create_env import create_env
from gops_dsacd.env.env_vehicle import analysis
from gops_dsacd.utils.cli import HelpWithDefaults, add_plugins_argument, check_out, env_seed, run_cli
from gops_dsacd.utils.policy_runner import (evaluation_returns, find_apprfunc, load_networks, load_policy, network_notes,
                                            saved_iterations)

ENV_ID = "veh_meeting_static_obstacle"
BOTH_SHARE = 0.15  # a network "has both families" where each side takes this share of the runs (the bandit test's)


def has_both_families(left: int, right: int, runs: int) -> bool:
    """Each side takes at least BOTH_SHARE of the runs (failures count in the runs): 8 left and 42 right of 50 is
    both, 7 and 43 is not."""
    return min(left, right) >= BOTH_SHARE * runs


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=HelpWithDefaults)
    p.add_argument("folder", help="results folder with config.json and apprfunc/")
    add_plugins_argument(p)
    p.add_argument("--iteration", default="best",
                   help='saved networks: "best" (default), "last", an iteration number or "all" (every saved '
                        'network, one table)')
    p.add_argument("--runs", type=int, default=50, help="rollouts from the symmetric start (or the drawn ones)")
    p.add_argument("--starts", choices=("symmetric", "drawn"), default="symmetric",
                   help="symmetric: every run from the symmetric start; drawn: the env's drawn starts, each pass "
                        "compared with the shorter way round")
    p.add_argument("--deterministic", action="store_true",
                   help="act(deterministic=True): a Gaussian policy's mean; a diffusion policy's chain without the "
                        "exploration noise (its chain still samples)")
    p.add_argument("--seed", type=env_seed, default=None,
                   help="run k resets with seed + k; torch (a stochastic policy's draws) is seeded with seed "
                        f"(default 0, or {analysis.FRESH_SEED} with --starts drawn)")
    p.add_argument("--out", default=None, help="output folder (default: <folder>/static_obstacle_<network>, or "
                   "static_obstacle_all with --iteration all; with _drawn, _deterministic, and _seed<N> for a --seed other "
                   "than the default)")
    a = p.parse_args(argv)
    a.seed = _default_seed(a) if a.seed is None else a.seed
    if a.runs < 1:
        p.error(f"--runs {a.runs}: allowed: an integer >= 1")
    check_out(p, a.out, "folder")
    if a.iteration not in ("best", "last", "all") and not a.iteration.isdigit():
        p.error(f"--iteration {a.iteration}: allowed: best, last, all or a saved iteration number")
    args, alg, path = load_policy(a.folder, "last" if a.iteration == "all" else a.iteration)
    if args["env_id"] != ENV_ID:
        raise SystemExit(f"{a.folder} was trained on env_id={args['env_id']!r}; this analysis needs {ENV_ID!r}")
    if a.iteration == "all":
        return _all_networks(a, args, alg)
    for note in network_notes(a.folder, a.iteration, path):
        print(note)
    out = a.out or os.path.join(a.folder, "static_obstacle_" + os.path.splitext(os.path.basename(path))[0]
                                + _suffix(a))  # the two modes, and other seeds, must not overwrite
    os.makedirs(out, exist_ok=True)
    env = create_env(**{**args, "reward_scale": 1.0, "render_mode": None})
    policy = analysis.network_policy(alg.networks, a.deterministic)
    result = analysis.static_obstacle_runs(env, policy, a.runs, a.seed, drawn=a.starts == "drawn")
    env.close()
    mode = "deterministic" if a.deterministic else "stochastic"
    analysis.write_static_obstacle_csv(result, os.path.join(out, "runs.csv"))
    c = result["counts"]
    away = result.get("away", "")
    analysis.write_csv(os.path.join(out, "summary.csv"),
                       ["left", "right", "failure", "away", "mean_return", "policy", "starts", "runs", "seed"],
                       [(c["left"], c["right"], c["failure"], away, round(result["mean_return"], 4), mode, a.starts,
                         a.runs, a.seed)])
    where = "from the symmetric start" if a.starts == "symmetric" else "from drawn starts"
    away_text = f", {away} on the shorter side" if a.starts == "drawn" else ""
    analysis.plot_static_obstacle(result, os.path.join(out, "trajectories.png"),
                                  f"{args['algorithm']}: {a.runs} {mode} runs {where} "
                                  f"(left {c['left']}, right {c['right']}, failure {c['failure']}{away_text})")
    print(f"{args['algorithm']} ({os.path.basename(path)}), {a.runs} {mode} runs {where}: left {c['left']}, "
          f"right {c['right']}, failure {c['failure']}{away_text}, mean return {result['mean_return']:.2f}")
    print(f"plots and CSV in {out}")
    return {**result, "out_dir": out}


def _default_seed(a: argparse.Namespace) -> int:
    """0 from the symmetric start; drawn starts begin above the seeds training and evaluation reset with."""
    return analysis.FRESH_SEED if a.starts == "drawn" else 0


def _suffix(a: argparse.Namespace) -> str:
    """The default folder's starts, mode and (when not the default) seed: other runs' results stay beside it."""
    return (("_drawn" if a.starts == "drawn" else "") + ("_deterministic" if a.deterministic else "")
            + (f"_seed{a.seed}" if a.seed != _default_seed(a) else ""))


def _all_networks(a: argparse.Namespace, args: dict[str, Any], alg: Any) -> dict:
    """Every numbered saved network through the same seeded runs; one row each."""
    out = a.out or os.path.join(a.folder, "static_obstacle_all" + _suffix(a))
    os.makedirs(out, exist_ok=True)
    env = create_env(**{**args, "reward_scale": 1.0, "render_mode": None})
    policy = analysis.network_policy(alg.networks, a.deterministic)
    tar = evaluation_returns(a.folder)
    rows = []
    for it in saved_iterations(a.folder):
        load_networks(alg.networks, find_apprfunc(a.folder, it))
        alg.networks.eval()
        result = analysis.static_obstacle_runs(env, policy, a.runs, a.seed, drawn=a.starts == "drawn")
        rows.append({"iteration": it, **result["counts"], "away": result.get("away", ""),
                     "mean_return": round(result["mean_return"], 4),
                     "evaluation_return": round(tar[it], 4) if it in tar else ""})
        c = result["counts"]
        away_text = f", {result['away']} on the shorter side" if a.starts == "drawn" else ""
        print(f"{it}: left {c['left']}, right {c['right']}, failure {c['failure']}{away_text}, "
              f"mean return {result['mean_return']:.2f}", flush=True)
    env.close()
    header = ["iteration", "left", "right", "failure", "away", "mean_return", "evaluation_return"]
    analysis.write_csv(os.path.join(out, "families.csv"), header, [[r[k] for k in header] for r in rows])
    mode = "deterministic" if a.deterministic else "stochastic"
    where = "" if a.starts == "symmetric" else " from drawn starts"
    analysis.plot_static_obstacle_families(rows, os.path.join(out, "families.png"),
                                           f"{args['algorithm']}: {a.runs} {mode} runs{where} per saved network")
    mixed = sum(1 for r in rows if r["left"] > 0 and r["right"] > 0)
    both = sum(1 for r in rows if has_both_families(r["left"], r["right"], a.runs))
    print(f"{len(rows)} saved networks, {both} with both families (each side in at least "
          f"{100 * BOTH_SHARE:.0f} % of the runs; {mixed} with a pass on each side); table and plot in {out}")
    return {"rows": rows, "out_dir": out}


if __name__ == "__main__":
    run_cli(main)
