"""Maximise the bimodal bandit's TRUE reward directly through a DiffusionNet chain (no critic), with an optional
kernel entropy bonus: does the policy keep both optimal actions?

    python benchmarks/diffusion_actor_bandit_experiment.py --weight 0.0 --seed 0     # collapses to one bump
    python benchmarks/diffusion_actor_bandit_experiment.py --weight 0.3 --seed 0     # keeps both (docs/results.md)

Prints a 10-bin histogram over [-1, 1] of 384 policy samples and their mean reward every 300 steps.
"""
from __future__ import annotations

import argparse
import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from gops_dsacd.apprfunc.diffusion_net import DiffusionNet  # noqa: E402
from gops_dsacd.utils.kde_entropy import kde_entropy  # noqa: E402


def reward(a: torch.Tensor) -> torch.Tensor:
    """The toy_bimodal_bandit reward: two equal bumps at -0.6 and +0.6 (width 0.15)."""
    return torch.exp(-0.5 * ((a - 0.6) / 0.15) ** 2) + torch.exp(-0.5 * ((a + 0.6) / 0.15) ** 2)


def main(argv: list[str] | None = None) -> np.ndarray:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--weight", type=float, default=0.0, help="entropy bonus weight (0: DACER's actor loss)")
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--steps", type=int, default=1201)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--bandwidth", type=float, default=0.1)
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    torch.manual_seed(a.seed)
    net = DiffusionNet(obs_dim=2, act_dim=1, hidden_sizes=[64, 64])
    opt = torch.optim.Adam(net.parameters(), lr=a.lr)
    obs = torch.tensor([[1.0, 0.0]]).repeat(128, 1)
    hist = np.zeros(10)
    for it in range(a.steps):
        acts = net(obs)  # [128, 1]: 128 chains from the same state
        loss = -reward(acts[:, 0]).mean()
        if a.weight > 0:
            loss = loss - a.weight * kde_entropy(acts.unsqueeze(0), a.bandwidth).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        if it % 300 == 0 or it == a.steps - 1:
            with torch.no_grad():
                s = net.sample(obs.repeat(3, 1))[:, 0]
            hist = np.histogram(s.numpy(), bins=10, range=(-1, 1))[0]
            print(it, hist, round(reward(s).mean().item(), 3))
    return hist


if __name__ == "__main__":
    main()
