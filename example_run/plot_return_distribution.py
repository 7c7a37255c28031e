"""The return distribution a trained critic predicts at chosen states, beside Monte-Carlo returns of the policy
from those exact states (env state saved and restored, not re-simulated from a reset).

    python example_run/plot_return_distribution.py results/toy_mixture_return/DSACD_<t> --steps 0
    python example_run/plot_return_distribution.py results/gym_hopper/DSACD_<t> --steps 0,100,300 --mc 100

States are those visited at the steps given by one episode from reset(seed=--seed), the policy acting by its own law
(a Gaussian policy samples; a diffusion policy samples its chain without the exploration noise; a deterministic one
acts deterministically); at each one the policy's action is taken. The comparisons draw from their own seeds, so the
episode is the same whichever steps and how many rollouts are asked for. The Monte-Carlo rollouts run on through the
env's time limit (the critics bootstrap there) up to --max_steps, acting as the policy of the critic's TD target:
with the exploration noise where the run's next_action_policy adds it (DACER's "online"). W1 between the two halves
of the Monte-Carlo returns ("MC halves") is the scale of W1's own sampling noise. A DiffusionValueNet (DSAC-D) is
sampled through its reverse chain; a Gaussian critic (DSAC-T, DACER) is drawn from N(mean, std); the critics of SAC
(a point estimate) and DSAC-T also hold the entropy bonus of their soft targets, and DSAC-D's with
target_entropy_term="constant" its gamma alpha H_hat, which the returns do not. Writes
return_distribution.png and return_distribution.csv (network, step, critic mean / std, MC mean / std, W1) into
--out (default: <folder>/return_distribution_<network>_seed<seed>/).
"""
from __future__ import annotations

import argparse
import csv
import os

import torch

from gops_dsacd.create_pkg.create_env import create_env
from gops_dsacd.utils.cli import HelpWithDefaults, add_plugins_argument, check_out, env_seed, run_cli
from gops_dsacd.utils.policy_runner import load_policy, network_notes
from gops_dsacd.utils.return_distribution import compare_at_state, plot_return_comparison, policy_acts_own_law


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=HelpWithDefaults)
    p.add_argument("folder", help="results folder with config.json and apprfunc/")
    add_plugins_argument(p)
    p.add_argument("--iteration", default="best", help='a number, "best" or "last"')
    p.add_argument("--steps", default="0", help="comma-separated steps of the episode to compare at")
    # underscores as in every other example_run script; the hyphenated spellings of before still work
    p.add_argument("--critic_samples", "--critic-samples", dest="critic_samples", type=int, default=1000,
                   help="samples of the critic's return distribution per state")
    p.add_argument("--mc", type=int, default=200, help="Monte-Carlo rollouts per state")
    p.add_argument("--max_steps", "--max-steps", dest="max_steps", type=int, default=None,
                   help="rollout length cap (default: the n with gamma^n < 1e-3, 688 at gamma 0.99; the rollouts "
                        "run on through the env's time limit)")
    p.add_argument("--seed", type=env_seed, default=0,
                   help="reset seed of the episode the states are taken from, and of the rollouts (not the run's "
                        "own seed)")
    p.add_argument("--out", default=None, help="output folder (default: return_distribution_<networks>_seed<seed> "
                   "in the run's folder)")
    a = p.parse_args(argv)
    check_out(p, a.out, "folder")
    try:
        steps = sorted({int(s) for s in a.steps.split(",")})
    except ValueError:
        p.error(f"--steps {a.steps!r}: allowed: comma-separated integers >= 0, e.g. 0,100")
    if steps[0] < 0:
        p.error(f"--steps {a.steps}: allowed: comma-separated integers >= 0")
    for flag, value in (("--critic_samples", a.critic_samples), ("--mc", a.mc),
                        ("--max_steps", 1 if a.max_steps is None else a.max_steps)):
        if value < 1:  # checked before any rollout: W1 needs samples on both sides
            p.error(f"{flag} {value}: allowed: an integer >= 1")
    args, alg, path = load_policy(a.folder, a.iteration)
    network = os.path.splitext(os.path.basename(path))[0]
    out = a.out or os.path.join(a.folder, f"return_distribution_{network}_seed{a.seed}")
    for note in network_notes(a.folder, a.iteration, path):
        print(note)
    env = create_env(**{**args, "reward_scale": 1.0})
    gamma, scale = float(args.get("gamma", 0.99)), float(args.get("reward_scale", 1.0))
    obs, _ = env.reset(seed=a.seed)
    torch.manual_seed(a.seed)
    own_law = policy_acts_own_law(alg.networks)
    results, rows, t, done = [], [], 0, False
    while t <= steps[-1] and not done:
        if t in steps:
            r = compare_at_state(env, alg.networks, obs, None, gamma, scale, a.critic_samples, a.mc, a.max_steps,
                                 a.seed + t, getattr(alg, "next_action_policy", None))
            results.append((f"step {t}", r))
            rows.append({"network": network, "step": t, "critic": r["critic_kind"], "critic_mean": r["critic_mean"],
                         "critic_std": r["critic_std"], "mc_mean": r["mc_mean"], "mc_std": r["mc_std"],
                         "w1": r["w1"], "mc_w1_halves": r["mc_w1_halves"], "mc_cut": r["mc_cut"],
                         "mc_past_time_limit": r["mc_past_time_limit"]})
            print(f"step {t}: W1 {r['w1']:.4g}  critic {r['critic_mean']:.4g} +/- {r['critic_std']:.3g}  "
                  f"MC {r['mc_mean']:.4g} +/- {r['mc_std']:.3g}  ({r['critic_kind']})")
            if a.max_steps is not None and r["mc_cut"]:  # a short cap biases the MC side: said, not only in the CSV
                print(f"note: {r['mc_cut']} of {a.mc} rollouts were stopped by --max_steps {a.max_steps}: their "
                      f"returns leave out the rewards after it, weighted gamma^{a.max_steps} = "
                      f"{gamma ** a.max_steps:.3g} and less (the default cap keeps that below 1e-3)")
        with torch.no_grad():
            act = alg.networks.act(torch.as_tensor(obs, dtype=torch.float32).unsqueeze(0), own_law)[0].numpy()
        obs, _, terminated, truncated, _ = env.step(act)
        done, t = terminated or truncated, t + 1
    missing = [s for s in steps if s not in {row["step"] for row in rows}]
    if missing:
        print(f"the episode ended at step {t}: no state at steps {missing}")
    if not rows:
        raise SystemExit("no state to compare at")
    os.makedirs(out, exist_ok=True)  # only now: a run with nothing to compare leaves no empty folder
    with open(os.path.join(out, "return_distribution.csv"), "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    png = plot_return_comparison(results, os.path.join(out, "return_distribution.png"),
                                 f"{args['algorithm']} on {args['env_id']} ({os.path.basename(path)})")
    print(f"wrote {png}")
    return rows


if __name__ == "__main__":
    run_cli(main)
