"""Drive a run's task with its trained policy as a control loop of your own would: TrainedPolicy on the env built
without this package's wrappers (actions in the env's units, its own observations and unscaled rewards).

    python example_run/control_loop.py results/gym_pendulum/DSACT_<time>_s<seed>               # 1000 steps
    python example_run/control_loop.py <folder> --steps 5000 --iteration last --stochastic

Copy it and put your own plant or simulator where `env.step` is. It prints each finished episode's return, their
mean, and how long each action took (median and slowest: what a 10 to 50 Hz control loop has to fit in).
"""
from __future__ import annotations

import argparse
import statistics
import time

from gops_dsacd.create_pkg.create_env import create_raw_env
from gops_dsacd.utils.cli import HelpWithDefaults, add_plugins_argument, run_cli
from gops_dsacd.utils.controller import TrainedPolicy


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=HelpWithDefaults)
    p.add_argument("folder", help="results folder with config.json and apprfunc/")
    add_plugins_argument(p)
    p.add_argument("--iteration", default="best", help='saved networks: "best", "last" or an iteration number')
    p.add_argument("--steps", type=int, default=1000, help="control steps to run (episodes restart as they end)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--stochastic", dest="deterministic", action="store_false", default=None,
                      help="sample actions (default: the mode the run evaluated in)")
    mode.add_argument("--deterministic", dest="deterministic", action="store_true", help="the deterministic mode")
    p.add_argument("--seed", type=int, default=0, help="the env's first reset seed and the policy's noise seed")
    p.add_argument("--noiseless_chain", action="store_true",
                   help="a diffusion policy's chain without its noise: one action per observation (another policy "
                        "than the one evaluated; compare the returns)")
    a = p.parse_args(argv)
    if a.steps < 1:
        p.error(f"--steps {a.steps}: allowed: an integer >= 1")
    if not 0 <= a.seed < 2 ** 32 - a.steps:
        p.error(f"--seed {a.seed}: allowed: an integer from 0 to {2 ** 32 - a.steps - 1}")
    try:
        policy = TrainedPolicy(a.folder, a.iteration, a.deterministic, seed=a.seed, noiseless_chain=a.noiseless_chain)
    except ValueError as exc:
        if not a.noiseless_chain:
            raise
        p.error(str(exc))
    for note in policy.notes:
        print(note)
    env = create_raw_env(**{**policy.config, "render_mode": None})
    obs, _ = env.reset(seed=a.seed)
    returns, episode_return, action_ms, episodes = [], 0.0, [], 1
    for _ in range(a.steps):
        start = time.perf_counter()
        action = policy(obs)  # the controller: observation in, action in the env's units out
        action_ms.append((time.perf_counter() - start) * 1e3)
        obs, reward, terminated, truncated, _ = env.step(action.astype(env.action_space.dtype))
        episode_return += float(reward)
        if terminated or truncated:
            returns.append(episode_return)
            print(f"episode {episodes - 1} (reset seed {a.seed + episodes - 1}): return {episode_return:.2f}")
            obs, _ = env.reset(seed=a.seed + episodes)
            episode_return, episodes = 0.0, episodes + 1
    env.close()
    mode = "deterministic" if policy.deterministic else "stochastic"
    finished = f"mean return {statistics.fmean(returns):.2f} over {len(returns)} finished episodes" if returns \
        else f"no episode finished (return so far {episode_return:.2f})"
    print(f"{a.steps} steps of {policy.path} ({mode}): {finished}; action time median "
          f"{statistics.median(action_ms):.3f} ms, slowest {max(action_ms):.3f} ms")
    return {"returns": returns, "action_ms": action_ms, "apprfunc": policy.path}


if __name__ == "__main__":
    run_cli(main)
