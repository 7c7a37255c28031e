"""Histogram of a trained policy's stochastic actions at the env's start state, for one or more results folders.

    python example_run/plot_action_samples.py results/toy_bimodal_bandit/DACER_<t> results/toy_bimodal_bandit/DSACT_<t>
        --samples 200 --modes=-0.6,0.6 --out docs/figures/bimodal_actions.png

With --modes (the bimodal bandit's are -0.6,0.6), prints and draws, per folder, the share of samples within
--radius of each mode on action 0; without, only the histograms.
"""
from __future__ import annotations

import argparse
import os
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from gops_dsacd.create_pkg.create_env import create_env  # noqa: E402
from gops_dsacd.utils.cli import (HelpWithDefaults, add_plugins_argument, check_out,  # noqa: E402
                                  join_negative_values, run_cli)
from gops_dsacd.utils.policy_runner import load_policy, network_notes  # noqa: E402
from gops_dsacd.utils.return_distribution import policy_acts_own_law  # noqa: E402


def action_samples(folder: str, n: int, seed: int = 0, iteration: str | int = "last") -> tuple[str, np.ndarray]:
    """n samples of the policy's own action distribution at the start state of the run's env: a Gaussian policy
    samples (act(deterministic=False)); a diffusion policy runs its chain without the added exploration noise
    (act(deterministic=True))."""
    args, alg, path = load_policy(folder, iteration)
    print(f"{folder}: networks {os.path.basename(path)}")  # the figure's title does not say which
    for note in network_notes(folder, iteration, path):
        print(f"note: {note}")
    env = create_env(**{**args, "reward_scale": 1.0})
    obs, _ = env.reset(seed=seed)
    torch.manual_seed(seed)
    obs_t = torch.as_tensor(obs, dtype=torch.float32).unsqueeze(0).repeat(n, 1)
    acts = alg.networks.act(obs_t, deterministic=policy_acts_own_law(alg.networks)).numpy()
    return f"{args['algorithm']} ({args['policy_func_name']})", acts


def mode_shares(actions: np.ndarray, modes: list[float], radius: float) -> list[float]:
    return [float(np.mean(np.abs(actions[:, 0] - m) < radius)) for m in modes]


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=HelpWithDefaults)
    p.add_argument("folders", nargs="+", help="results folders of training runs")
    add_plugins_argument(p)
    p.add_argument("--samples", type=int, default=200, help="action samples per folder at the start state")
    p.add_argument("--modes", default=None,
                   help="comma-separated action-0 values to count samples near, e.g. -0.6,0.6 for the bimodal "
                        "bandit (default: none)")
    p.add_argument("--radius", type=float, default=0.3, help="how near a mode a sample counts, in action units")
    p.add_argument("--label", action="append", default=None,
                   help="one per folder, in order (repeat the option; default: algorithm and folder name)")
    p.add_argument("--iteration", default="last",
                   help="which saved networks of each folder: 'last', 'best' or an iteration number (the last by "
                        "default, unlike the other example_run tools: the docs' figures were made so)")
    p.add_argument("--out", default=None, help="the figure (default: action_samples.png in the first folder)")
    # `--modes -0.6,0.6` as `--modes=-0.6,0.6`: argparse reads a value starting with "-" as an option
    a = p.parse_args(join_negative_values(sys.argv[1:] if argv is None else argv, keys=("modes",)))
    check_out(p, a.out, "file")
    out = a.out or os.path.join(a.folders[0], "action_samples.png")
    try:
        modes = [] if a.modes is None else [float(m) for m in a.modes.split(",")]
    except ValueError:
        p.error(f"--modes {a.modes!r}: allowed: comma-separated numbers, e.g. -0.6,0.6")
    if a.label is not None and len(a.label) != len(a.folders):
        p.error(f"--label given {len(a.label)} times for {len(a.folders)} folders")
    if a.samples < 1:
        p.error(f"--samples {a.samples}: allowed: an integer >= 1")
    if not a.radius > 0:
        p.error(f"--radius {a.radius}: allowed: a number > 0")
    fig, axes = plt.subplots(len(a.folders), 1, figsize=(6, 2.2 * len(a.folders)), sharex=True, squeeze=False)
    results = []
    for i, (ax, folder) in enumerate(zip(axes[:, 0], a.folders)):
        name, acts = action_samples(folder, a.samples, iteration=a.iteration)
        name = a.label[i] if a.label else f"{name}, {os.path.basename(os.path.normpath(folder))}"
        shares = mode_shares(acts, modes, a.radius)
        results.append({"folder": folder, "name": name, "shares": shares})
        ax.hist(acts[:, 0], bins=40, range=(-1, 1), color="tab:blue", alpha=0.8)
        for m in modes:
            ax.axvline(m, color="k", ls=":", lw=1)
        ax.set_title(name + "".join(f"{', ' if k else ': '}{s:.0%} near {m:+.1f}"
                                    for k, (m, s) in enumerate(zip(modes, shares))), fontsize=9)
        ax.set_ylabel("samples")
        print(f"{name} {folder}: " + (", ".join(f"{s:.3f} within {a.radius} of {m}" for m, s in zip(modes, shares))
                                      or f"{a.samples} samples"))
    axes[-1, 0].set_xlabel("normalised action (dimension 0, in [-1, 1]) at the start state")
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    print(f"figure: {out}")
    return results


if __name__ == "__main__":
    run_cli(main)
