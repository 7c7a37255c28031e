"""The critic's mean Q on the states a trained policy visits: at the policy's own action, at perturbed and at
uniform actions, beside the discounted Monte-Carlo return from each visited state.

Tells a critic that ranks actions (Q at the policy's action above the others) from one that has drifted as a whole
(all about equal, all off the returns). Works for any algorithm whose networks have q1 / q2 with `mean_q`
(DSAC-D's DVN heads) or callable critics (DSAC-T, SAC, TD3: their mean output).

    python benchmarks/probe_critic_actions.py results/veh_meeting_crossroad/DSACD_<t> 30000 [--episodes 5]

Episodes run from seeds 50 000 on (never used in training), deterministic policy; the Monte-Carlo return of a step
ignores rewards after the episode's end (a time-limit cut: the crossroads' late steps cost about 0.01 each). Q is
divided by the run's reward_scale, so both are in reward units.
"""
from __future__ import annotations

import argparse

import numpy as np
import torch

from gops_dsacd.create_pkg.create_env import create_env
from gops_dsacd.utils.policy_runner import load_policy


def critic_mean(net: torch.nn.Module, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
    if hasattr(net, "mean_q"):
        return net.mean_q(obs, act)
    out = net(obs, act)
    return out[..., 0] if out.dim() > 1 else out  # a Gaussian critic returns (mean, std) columns


def main(argv: list[str] | None = None) -> dict[str, float]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("folder")
    p.add_argument("iteration", help='a saved iteration, "best" or "last"')
    p.add_argument("--episodes", type=int, default=5)
    p.add_argument("--gamma", type=float, default=None, help="default: the run's gamma")
    a = p.parse_args(argv)
    args, alg, _ = load_policy(a.folder, a.iteration)
    gamma = float(args.get("gamma", 0.99)) if a.gamma is None else a.gamma
    env = create_env(**{**args, "reward_scale": 1.0})
    reward_scale = float(args.get("reward_scale", 1.0))  # the critics learned scaled returns: undo it
    n = alg.networks
    torch.manual_seed(0)
    obs_list, returns = [], []
    for ep in range(a.episodes):
        o, _ = env.reset(seed=50_000 + ep)
        rewards, done = [], False
        while not done:
            obs_list.append(o)
            with torch.no_grad():
                act = n.act(torch.as_tensor(o).unsqueeze(0), True)[0].numpy()
            o, r, terminated, truncated, _ = env.step(act)
            rewards.append(float(r))
            done = terminated or truncated
        g, ep_returns = 0.0, []
        for r in reversed(rewards):
            g = r + gamma * g
            ep_returns.append(g)
        returns += ep_returns[::-1]
    env.close()
    obs = torch.as_tensor(np.array(obs_list))
    with torch.no_grad():
        act = n.act(obs, True)

        def q(action: torch.Tensor) -> float:
            q_min = torch.min(critic_mean(n.q1, obs, action), critic_mean(n.q2, obs, action))
            return float(q_min.mean()) / reward_scale

        out = {"states": float(len(obs)), "monte_carlo": float(np.mean(returns)), "q_policy": q(act),
               "q_noise_0.05": q((act + 0.05 * torch.randn_like(act)).clamp(-1, 1)),
               "q_noise_0.2": q((act + 0.2 * torch.randn_like(act)).clamp(-1, 1)),
               "q_uniform": q(torch.rand_like(act) * 2 - 1)}
    print(f"{a.folder} {a.iteration}: " + ", ".join(f"{k} {v:.1f}" for k, v in out.items()))
    return out


if __name__ == "__main__":
    main()
