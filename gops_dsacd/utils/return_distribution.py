"""Return distributions checked against the truth: what a critic predicts at (s, a) beside Monte-Carlo returns of
the current policy from that exact state (restored with env_state, not re-simulated from a reset).

- `critic_return_samples`: n samples of the critic's return law at (s, a) in RAW reward units: a diffusion value
  network (DiffusionValueNet) samples its reverse chain; a Gaussian critic (ActionValueDistri, DSAC-T) draws from
  N(mean, std); a scalar critic gives its point value n times. Twin critics: the net the algorithms' targets use
  (DSAC-T rule: the one with the lower mean at (s, a)).
- `monte_carlo_returns`: n discounted returns from the saved env state, first action given, then the policy, on
  through the env's time limit (the critics bootstrap there: their return has no time-limit cut).
- `wasserstein1`: the 1-D Wasserstein-1 distance of two sample sets (scipy's, on the empirical laws).
- `compare_at_state`: both plus the distances, ready for `plot_return_comparison`.
Each function draws its randomness from its own seed and leaves torch's global RNG as it found it, so a caller's
episode continues the same whichever states, and how many rollouts, it compares at.
"""
from __future__ import annotations

from typing import Any

import numpy as np
import torch
from scipy.stats import wasserstein_distance

from gops_dsacd.env.env_state import get_env_state, set_env_state
from gops_dsacd.trainer.evaluator.evaluator import effective_horizon


def wasserstein1(a: np.ndarray, b: np.ndarray) -> float:
    """W1 between the empirical laws of two 1-D sample sets (any sizes)."""
    a, b = np.asarray(a, dtype=np.float64).ravel(), np.asarray(b, dtype=np.float64).ravel()
    if a.size == 0 or b.size == 0:
        raise ValueError(f"wasserstein1 needs samples on both sides, got {a.size} and {b.size}")
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise ValueError("wasserstein1: samples contain NaN or inf")
    return float(wasserstein_distance(a, b))


def pick_twin(networks: Any, obs: torch.Tensor, act: torch.Tensor) -> torch.nn.Module:
    """The critic the targets take: the one with the lower mean at (obs, act) (a single critic is returned as is)."""
    if not hasattr(networks, "q2"):
        return networks.q1
    m1, m2 = networks.q1(obs, act), networks.q2(obs, act)
    if m1.dim() == 2:
        m1, m2 = m1[..., 0], m2[..., 0]
    return networks.q1 if float(m1.mean()) <= float(m2.mean()) else networks.q2


@torch.no_grad()
def critic_return_samples(networks: Any, obs: np.ndarray, act: np.ndarray, n: int, reward_scale: float = 1.0,
                          seed: int = 0) -> tuple[np.ndarray, str]:
    """(n samples of the critic's return at one (obs, act) in raw reward units, a label of the critic kind)."""
    obs_t = torch.as_tensor(np.asarray(obs, dtype=np.float32)).reshape(1, -1)
    act_t = torch.as_tensor(np.asarray(act, dtype=np.float32)).reshape(1, -1)
    with torch.random.fork_rng(devices=[]):  # a DVN's sampled mean estimate draws from the global RNG
        torch.manual_seed(seed)
        net = pick_twin(networks, obs_t, act_t)
        generator = torch.Generator().manual_seed(seed)
        if hasattr(net, "sample") and hasattr(net, "schedule"):  # DiffusionValueNet
            z = net.sample(obs_t, act_t, n=n, generator=generator).reshape(-1)
            kind = "diffusion value network"
        else:
            out = net(obs_t, act_t)
            if out.dim() == 2 and out.shape[-1] == 2:  # (mean, std): DSAC-T's Gaussian
                z = out[0, 0] + out[0, 1] * torch.randn(n, generator=generator)
                kind = "Gaussian critic"
            else:
                z = out.reshape(1).expand(n)
                kind = "point critic"
    return (z.double() / reward_scale).numpy(), kind


@torch.no_grad()
def monte_carlo_returns(env: Any, state: dict[str, Any], networks: Any, first_action: np.ndarray, n: int,
                        gamma: float, max_steps: int | None = None, deterministic: bool = True,
                        seed: int = 0, through_time_limit: bool = True) -> dict[str, Any]:
    """n discounted returns (raw rewards, info["raw_reward"]) from the env state `state` (get_env_state): the first
    action is `first_action`, then networks.act(obs, deterministic). The env's own random draws are made fresh for
    each rollout (the restored generator would repeat one future n times); the policy's by torch seeded once, on a
    forked RNG (the caller's is left as it was).
    A rollout ends at termination or after max_steps steps (None: the n with gamma^n < 1e-3, 688 steps at
    gamma 0.99, so the missing tail is under 0.1 % of the reward scale). The env's time limit does not end it
    (through_time_limit=True, the default): the critics bootstrap at a time-limit cut, so the return they predict
    runs on past it. `past_time_limit` counts the rollouts that ran past the limit, `cut` those stopped by
    max_steps (their returns miss a tail of about gamma^max_steps of the scale). through_time_limit=False stops at
    the limit and counts it in `cut`."""
    if max_steps is None:
        max_steps = int(min(effective_horizon(gamma, 1e-3), 100_000))  # inf for gamma = 1
    returns, cut, past_limit = np.empty(n), 0, 0
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        for k in range(n):
            set_env_state(env, state)
            env.unwrapped._np_random = np.random.default_rng([seed, k])
            act, total, discount, was_cut = np.asarray(first_action, dtype=np.float32), 0.0, 1.0, False
            for _ in range(max_steps):
                obs, _, terminated, truncated, info = env.step(act)
                total += discount * float(info["raw_reward"])
                discount *= gamma
                if terminated:
                    break
                if truncated and not was_cut:  # TimeLimit keeps stepping the env after its cut
                    was_cut = True
                    past_limit += 1
                    if not through_time_limit:
                        cut += 1
                        break
                act = networks.act(torch.as_tensor(obs, dtype=torch.float32).unsqueeze(0), deterministic)[0].numpy()
            else:
                cut += 1
            returns[k] = total
    return {"returns": returns, "cut": cut, "past_time_limit": past_limit if through_time_limit else 0}


def policy_acts_own_law(networks: Any) -> bool:
    """The `deterministic` flag of act() that samples the policy's own law: a Gaussian policy (log pi, SAC,
    DSAC-T) samples with deterministic=False; a diffusion policy samples its chain with deterministic=True (only the
    added exploration noise is dropped), and a deterministic policy (TD3, whose container declares no log pi) is
    its own law with deterministic=True (False would add TD3's exploration noise)."""
    return not getattr(networks, "policy_has_log_prob", False)


def critic_policy_acts(networks: Any, next_action_policy: str | None) -> bool:
    """The `deterministic` flag of act() for the policy whose return the critic learns, the one that draws a' in its
    TD target. A diffusion policy's target adds the exploration noise with next_action_policy "online" (DACER's
    default) or "target_noisy", so its rollouts act noisily (False); with "target" (DSAC-D's and DSAC-T's default)
    or None (not known) they follow policy_acts_own_law. Gaussian and deterministic policies: policy_acts_own_law."""
    own_law = policy_acts_own_law(networks)
    if getattr(networks, "policy_has_log_prob", False) or getattr(networks, "regulator", None) is None:
        return own_law
    return own_law if next_action_policy in (None, "target") else False


class ActingWith:
    """`networks` whose act() runs `policy` in place of networks.policy (every other attribute is the networks'
    own): the policy module is swapped in for the call only."""

    def __init__(self, networks: Any, policy: torch.nn.Module) -> None:
        self.networks, self.policy = networks, policy

    def __getattr__(self, name: str) -> Any:
        return getattr(self.networks, name)

    def act(self, obs: torch.Tensor, deterministic: bool) -> torch.Tensor:
        online = self.networks.policy
        self.networks.policy = self.policy
        try:
            return self.networks.act(obs, deterministic)
        finally:
            self.networks.policy = online


def critic_policy_networks(networks: Any, next_action_policy: str | None) -> Any:
    """`networks`, acting with the policy whose return the critic learns: the target policy where the TD target's
    a' comes from it (next_action_policy "target", DSAC-D's and DSAC-T's default, or "target_noisy"), the policy
    itself otherwise ("online", DACER's; None, not known; no target policy). Early in a run, or with rare target
    updates, the two differ by much (docs/diffusion.md)."""
    target = getattr(networks, "policy_target", None)
    if next_action_policy in ("target", "target_noisy") and target is not None:
        return ActingWith(networks, target)
    return networks


def compare_at_state(env: Any, networks: Any, obs: np.ndarray, act: np.ndarray | None, gamma: float,
                     reward_scale: float = 1.0, n_critic: int = 1000, n_mc: int = 200, max_steps: int | None = None,
                     seed: int = 0, next_action_policy: str | None = None) -> dict[str, Any]:
    """Critic samples and Monte-Carlo returns at the env's CURRENT state (whose observation is obs); act None takes
    one action of the policy. The rollouts act as the policy of the critic's TD target (critic_policy_networks and
    critic_policy_acts: pass the run's next_action_policy, e.g. alg.next_action_policy). Returns samples, W1, means
    and stds, in raw reward units, and mc_w1_halves: W1 between the two halves of the Monte-Carlo returns, the scale
    of W1's own sampling noise at this n_mc (two draws of one law are not at W1 0)."""
    if act is None:
        with torch.random.fork_rng(devices=[]), torch.no_grad():  # the caller's RNG stays as it was
            torch.manual_seed(seed)
            act = networks.act(torch.as_tensor(obs, dtype=torch.float32).unsqueeze(0),
                               policy_acts_own_law(networks))[0].numpy()
    state = get_env_state(env)
    z, kind = critic_return_samples(networks, obs, act, n_critic, reward_scale, seed)
    mc = monte_carlo_returns(env, state, critic_policy_networks(networks, next_action_policy), act, n_mc, gamma,
                             max_steps, critic_policy_acts(networks, next_action_policy), seed)
    set_env_state(env, state)
    g = mc["returns"]
    half = len(g) // 2
    return {"critic_samples": z, "critic_kind": kind, "mc_returns": g, "mc_cut": mc["cut"],
            "mc_past_time_limit": mc["past_time_limit"], "action": act,
            "w1": wasserstein1(z, g), "critic_mean": float(z.mean()), "critic_std": float(z.std()),
            "mc_mean": float(g.mean()), "mc_std": float(g.std()),
            "mc_w1_halves": wasserstein1(g[:half], g[half:]) if half else float("nan")}


def plot_return_comparison(results: list[tuple[str, dict[str, Any]]], path: str, title: str = "") -> str:
    """One panel per (label, compare_at_state result): histograms of critic samples and MC returns, W1 in the title."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(results), 1, figsize=(6.5, 2.4 * len(results)), squeeze=False)
    for ax, (label, r) in zip(axes[:, 0], results):
        both = np.concatenate([r["critic_samples"], r["mc_returns"]])
        lo, hi = np.percentile(both, [0.5, 99.5])
        for part in (r["critic_samples"], r["mc_returns"]):  # neither outside the bins (a point critic: one value)
            lo, hi = min(lo, float(np.median(part))), max(hi, float(np.median(part)))
        pad = 0.05 * (hi - lo + 1e-9)
        bins = np.linspace(lo - pad, hi + pad, 60)
        ax.hist(r["mc_returns"], bins=bins, density=True, alpha=0.5, color="k", label="Monte-Carlo returns")
        # the critic drawn as an outline over the filled MC histogram: a wide critic stays visible
        ax.hist(r["critic_samples"], bins=bins, density=True, histtype="step", lw=1.6, color="tab:orange",
                label=r["critic_kind"])
        # W1 between the two halves of the MC returns: how large W1 is from MC sampling alone
        noise = f", W1 of MC half vs half {r['mc_w1_halves']:.2g}" if "mc_w1_halves" in r else ""
        ax.set_title(f"{label}: W1 = {r['w1']:.3g}{noise} (MC mean {r['mc_mean']:.3g}, critic mean "
                     f"{r['critic_mean']:.3g})", fontsize=9)
        ax.set_ylabel("density")
        ax.legend(fontsize=8)
    axes[-1, 0].set_xlabel("discounted return (raw reward units)")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
