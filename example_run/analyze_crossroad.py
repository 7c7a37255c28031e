"""Scenario 2 analysis: per style of the surrounding vehicle (aggressive, normal, conservative), rollouts of a
trained policy from one start state: steady-state tracking error (mean |lateral offset| after the transient, cm),
collision rate and return; trajectory plots per style, speed and lateral offset over time (speeds.png); the
critic's return distribution at the start (samples of a DSAC-D diffusion value network, or a DSAC-T Gaussian)
beside the Monte-Carlo returns per style of the policy whose return the critic learns (that of its TD target: the
target policy for DSAC-D and DSAC-T, the policy with its exploration noise for DACER), from the same starts and
seeds, each run taking the critic's start action as its first (the critic's law is at that one action).

    python example_run/analyze_crossroad.py results/veh_meeting_crossroad/DSACD_<time>_s<seed> --runs 20
    python example_run/analyze_crossroad.py <folder> --stochastic --transient 3.0 --seed 4

Writes into <folder>/crossroad_<network>[_stochastic][_seed<N>, a --seed other than 0]/ (or --out): styles.csv,
trajectories.png, speeds.png, return_distribution.png and start_returns.csv (every Monte-Carlo discounted start
return, and the critic's samples and mean estimate, or Gaussian).
<network> is the loaded .pkl's name: apprfunc_<iteration>, or apprfunc_<iteration>_opt for the best one.
"""
from __future__ import annotations

import argparse
import math
import os

import numpy as np
import torch

from gops_dsacd.create_pkg.create_env import create_env
from gops_dsacd.env.env_vehicle import analysis
from gops_dsacd.utils.cli import HelpWithDefaults, add_plugins_argument, check_out, env_seed, run_cli
from gops_dsacd.utils.policy_runner import load_policy, network_notes
from gops_dsacd.utils.return_distribution import critic_policy_acts, critic_policy_networks, policy_acts_own_law

ENV_ID = "veh_meeting_crossroad"


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=HelpWithDefaults)
    p.add_argument("folder", help="results folder with config.json and apprfunc/")
    add_plugins_argument(p)
    p.add_argument("--iteration", default="best",
                   help='saved networks: "best" (default), "last" or an iteration number (apprfunc/apprfunc_<it>.pkl)')
    p.add_argument("--runs", type=int, default=20, help="rollouts per style")
    p.add_argument("--stochastic", action="store_true",
                   help="act(deterministic=False): a Gaussian policy samples; a diffusion policy adds the "
                        "training-time exploration noise to its chain (which samples in either mode)")
    p.add_argument("--transient", type=float, default=3.0, help="seconds left out of the steady-state error")
    p.add_argument("--seed", type=env_seed, default=0,
                   help="run k of style j (in the order aggressive, normal, conservative) resets with seed + 1 + "
                        "j * runs + k")
    p.add_argument("--critic_samples", type=int, default=2000, help="samples of a diffusion critic")
    p.add_argument("--out", default=None, help="output folder (default: <folder>/crossroad_<network>, with "
                   "_stochastic and _seed<N> for a --seed other than 0)")
    a = p.parse_args(argv)
    if a.runs < 1:
        p.error(f"--runs {a.runs}: allowed: an integer >= 1")
    check_out(p, a.out, "folder")
    if not a.transient >= 0:
        p.error(f"--transient {a.transient}: allowed: seconds >= 0")
    if a.critic_samples < 1:
        p.error(f"--critic_samples {a.critic_samples}: allowed: an integer >= 1")
    args, alg, path = load_policy(a.folder, a.iteration)
    if args["env_id"] != ENV_ID:
        raise SystemExit(f"{a.folder} was trained on env_id={args['env_id']!r}; this analysis needs {ENV_ID!r}")
    for note in network_notes(a.folder, a.iteration, path):
        print(note)
    out = a.out or os.path.join(a.folder, "crossroad_" + os.path.splitext(os.path.basename(path))[0]
                                + ("_stochastic" if a.stochastic else "")
                                + (f"_seed{a.seed}" if a.seed != 0 else ""))  # modes and seeds must not overwrite
    env = create_env(**{**args, "reward_scale": 1.0, "render_mode": None})
    analysis.check_transient(env, a.transient)  # before the folder: a refused call leaves nothing behind
    os.makedirs(out, exist_ok=True)
    gamma = float(args.get("gamma", 0.99))
    policy = analysis.network_policy(alg.networks, not a.stochastic)
    result = analysis.crossroad_runs(env, policy, a.runs, a.seed, a.transient, gamma)
    # the critic learns the return of its TD target's policy (the target policy, with or without the exploration
    # noise): its return comparison runs that one, from the same starts and seeds, where it is not the one above
    nap = getattr(alg, "next_action_policy", None)
    critic_networks = critic_policy_networks(alg.networks, nap)
    critic_deterministic = critic_policy_acts(alg.networks, nap)
    same = critic_networks is alg.networks and critic_deterministic == (not a.stochastic)
    # the critic's law is that of Z(s0, a0) at one action a0, while a diffusion chain (or the exploration noise)
    # draws another first action per run, whose returns spread wider: the critic's runs all take a0
    critic_acts = analysis.network_policy(critic_networks, critic_deterministic)
    if same:  # a0: the first run's first action (every style starts from the same observation)
        start_act = result["styles"][analysis.STYLES[0]]["runs"][0]["act"][0]
    else:
        torch.manual_seed(a.seed)
        start_act = np.asarray(critic_acts(result["start_obs"]), dtype=np.float64)
    first_actions = np.stack([r["act"][0] for v in result["styles"].values() for r in v["runs"]])
    critic_runs = result if same and np.array_equal(first_actions, np.broadcast_to(start_act, first_actions.shape)) \
        else analysis.crossroad_runs(env, critic_acts, a.runs, a.seed, a.transient, gamma, first_action=start_act)
    critic_policy = ("the target policy" if critic_networks is not alg.networks else "the policy") + (
        "" if critic_deterministic == policy_acts_own_law(alg.networks) else " with its exploration noise")
    style_probs = env.unwrapped.style_probs
    env.close()
    analysis.write_crossroad_csv(result, os.path.join(out, "styles.csv"))
    analysis.plot_crossroad(result, os.path.join(out, "trajectories.png"), os.path.join(out, "speeds.png"),
                            f"{args['algorithm']}: ego (blue) and the surrounding vehicle, {a.runs} runs per style")
    critic = analysis.critic_return_distribution(alg.networks, args["value_func_name"], critic_runs["start_obs"],
                                                 critic_runs["start_act"], float(args.get("reward_scale", 1.0)),
                                                 a.critic_samples)
    analysis.plot_return_distribution(critic, critic_runs, os.path.join(out, "return_distribution.png"), style_probs,
                                      f"{args['algorithm']} ({args['value_func_name']}): return at the start, "
                                      f"rollouts of {critic_policy}")
    rows = [(s, "monte_carlo", float(g)) for s, v in critic_runs["styles"].items() for g in v["discounted_returns"]]
    rows += [(s, "monte_carlo_episode", float(g)) for s, v in critic_runs["styles"].items()  # no tail past the cut
             for g in v["discounted_returns_episode"]]
    if critic["kind"] == "samples":
        rows += [("all", "critic_sample", float(z)) for z in critic["samples"]] + [
            ("all", "critic_estimate", critic["estimate"])]
    else:
        rows += [("all", "critic_mean", critic["mean"])] + (
            [("all", "critic_std", critic["std"])] if critic["kind"] == "gaussian" else [])
    analysis.write_csv(os.path.join(out, "start_returns.csv"), ["style", "kind", "value"], rows)
    for style, v in result["styles"].items():
        lateral = v["steady_lateral_error_cm"]  # NaN: no run of the style qualified, said in words
        lateral_text = (f"{lateral:.2f} cm" if math.isfinite(lateral) else
                        f"none (no run ran past {a.transient:g} s without a collision, leaving the road or stalling)")
        print(f"{style:>12}: steady-state lateral error {lateral_text}, collisions "
              f"{100 * v['collision_rate']:.0f} %, off road {100 * v['off_road_rate']:.0f} %, stalled "
              f"{100 * v['stall_rate']:.0f} %, mean return "
              f"{v['mean_return']:.2f}")
    estimate = f", its mean estimate {critic['estimate']:.2f}" if "estimate" in critic else ""
    print(f"critic at the start ({critic['kind']}): mean {critic['mean']:.2f}{estimate}, beside Monte-Carlo returns "
          f"of {critic_policy} (the critic's TD target's); plots and CSV in {out}")
    return {**result, "critic": critic, "critic_runs": critic_runs, "critic_policy": critic_policy, "out_dir": out}


if __name__ == "__main__":
    run_cli(main)
