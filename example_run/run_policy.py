"""Run a trained policy from a results folder and save return, state and action plots (PNG and CSV).

    python example_run/run_policy.py results/gym_pendulum/DSACT_<time>_s<seed>            # best evaluated networks
    python example_run/run_policy.py <folder> --iteration 4000 --episodes 10 --stochastic --video

Actions come from the mode the run evaluated in (its eval_deterministic, deterministic by default) unless
--stochastic or --deterministic says otherwise. Writes into <folder>/run_<network>/ (a stochastic run into
run_<network>_stochastic/, --seed N adds _seedN; or --out), replacing the episode files of an earlier run there:
returns.csv/png, episode_<k>_states.csv (the observations as the networks see them: the vehicle envs' are divided by
the scales in docs/environments.md; columns named by the env's `observation_names` where it has one name per entry,
as the vehicle envs do; else obs_<i>),
episode_<k>_actions.csv (act_<i>: the networks' action in [-1, 1]; env_act_<i>: what the env received, in its own
units), states.png, actions.png and, with --video where the env can render, episode_0.gif.
<network> is the loaded .pkl's name: apprfunc_<iteration>, or apprfunc_<iteration>_opt for the best one.
"""
from __future__ import annotations

import argparse
import os

from gops_dsacd.utils.cli import HelpWithDefaults, add_plugins_argument, check_out, run_cli
from gops_dsacd.utils.policy_runner import run_policy


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=HelpWithDefaults)
    p.add_argument("folder", help="results folder with config.json and apprfunc/")
    add_plugins_argument(p)
    p.add_argument("--iteration", default="best",
                   help='saved networks: "best" (default), "last" or an iteration number (apprfunc/apprfunc_<it>.pkl)')
    p.add_argument("--episodes", type=int, default=5, help="evaluation episodes to run")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--stochastic", dest="deterministic", action="store_false", default=None,
                      help="sample actions (default: the mode the run evaluated in, its eval_deterministic)")
    mode.add_argument("--deterministic", dest="deterministic", action="store_true",
                      help="the deterministic mode, whatever the run evaluated in")
    p.add_argument("--video", action="store_true", help="render episode 0 to a GIF (needs a renderer)")
    p.add_argument("--seed", type=int, default=None,
                   help="episode k resets with seed + 10000 + k, as the evaluator's episodes do, and seed + 10000 "
                        "seeds a diffusion policy's chain noise (default: the run's seed, and the chain seeded as "
                        "the serial trainer's evaluation of that network: its evaluation.csv returns come out again)")
    p.add_argument("--out", default=None, help="output folder (default: <folder>/run_<network>, with _stochastic "
                   "for stochastic actions and _seed<N> for --seed N)")
    a = p.parse_args(argv)
    if a.episodes < 1:
        p.error(f"--episodes {a.episodes}: allowed: an integer >= 1")
    if a.seed is not None and not 0 <= a.seed <= 2 ** 32 - 10_000 - a.episodes:  # env seeds seed + 10000 + k
        p.error(f"--seed {a.seed}: allowed: an integer from 0 (as a run's seed) to {2 ** 32 - 10_000 - a.episodes}")
    check_out(p, a.out, "folder")
    result = run_policy(a.folder, a.iteration, a.episodes, a.deterministic, a.out, a.video, a.seed)
    print(f"{len(result['returns'])} episodes of {result['apprfunc']}: mean return {result['mean_return']:.2f}")
    for note in result["notes"]:
        print(note)
    print(f"plots and CSV in {result['out_dir']}")
    return result


if __name__ == "__main__":
    run_cli(main)
