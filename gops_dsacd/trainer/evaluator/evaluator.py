"""Evaluation on a separate env without reward scaling: `num_eval_episode` episodes from fixed seeds, so every
evaluation of a run (and of a resumed run) starts from the same states.

Value-estimation bias (the paper's Table II), recorded when `record_value_bias` (default True):
  at every step t of an evaluation episode with unscaled rewards r_0 .. r_{T-1} (and r_T .. of its tail, below),
    G_t   = sum_k gamma^k r_{t+k}                           the discounted Monte-Carlo return (no bootstrap)
    Q_t   = networks.estimate_q(s_t, a_t) / reward_scale      the critic's estimate, back in unscaled units
  (the critic learned from rewards * reward_scale; the evaluation env has reward_scale 1), and over the kept steps
  of all episodes of one evaluation, pooled (each step weighs the same):
    value_bias          = mean(Q_t - G_t)
    value_relative_bias = mean(Q_t - G_t) / mean(|G_t|)   (a ratio of means: the mean of per-step ratios scored a
                          perfect critic of a random return +0.32 on the mixture toy, and near-zero returns blew it up;
                          before 2026-12-23 it was that mean of ratios)
                          It is omitted where mean(|G_t|) is below RELATIVE_BIAS_MIN_RETURN times mean(|Q_t|) (or
                          zero): returns that near zero (a sparse reward not yet reached) make the ratio a number
                          of thousands that says nothing. The same rule leaves it out for a critic a thousand
                          times the returns: value_bias shows that one (benchmarks/learning.py counts such runs).
    value_bias_steps    = the number of kept steps.
  A terminated episode keeps all its steps (its return is complete). A truncated one (time limit) misses the
  rewards after the cut; n = `bias_exclude_steps`, or when that is None the effective horizon
  ceil(log(0.01) / log(gamma)) (gamma^n < 1 %: 459 for gamma = 0.99), and `bias_time_limit` says what happens:
    "exclude": its last n steps are left out (all of them when gamma = 1);
    "extend":  the policy drives on past the cut for up to n more steps (or to termination), whose rewards enter
               the returns G_t of the episode's steps and nothing else (not TAR, not the episode length); every step
               is kept, each return missing at most gamma^n < 1 % of its tail;
    "auto" (default): "extend" for an episode that "exclude" would leave with no step (one no longer than n: the
               vehicle scenarios, Pendulum, Reacher, Pusher), "exclude" otherwise (the 1000-step MuJoCo tasks).
  With no kept step the three keys are omitted, never NaN. Cost: one batched `estimate_q` call per episode, and
  the extended tails' steps.
  The episodes are those of the evaluation policy (deterministic by default) and the estimate is what the critic
  holds for its own training policy: for SAC / DSAC-T a soft value of the stochastic policy, which also counts the
  discounted entropy bonuses that G_t does not.

Failed episodes, recorded when `eval_failure_keys` names step-info keys (the vehicle scenarios: collision,
off_road and stalled): an episode fails where one of them is true at any of its steps. The result holds `failed_episodes` and,
per key, `<key>_episodes`; `best_network_criterion="fewest_failures"` makes the trainer keep as its best networks
those of the evaluation with the fewest failed episodes (then the highest return): a return alone ranked a network
that collided in 10 % of fresh crossroads episodes above collision-free ones, the penalty being one large reward
among many small ones.
"""
from __future__ import annotations

import inspect
import math
import warnings
from typing import Any, Callable, Sequence

import numpy as np
import torch

from gops_dsacd.create_pkg.create_env import create_env

EVAL_SEED_OFFSET = 10_000  # evaluation episodes never share seeds with the sampler's envs


class EvaluationStopped(Exception):
    """A stop request (Ctrl-C, SIGTERM) arrived during an evaluation: it is dropped, not logged half done."""


def takes_stop(evaluator: Any) -> bool:
    """Whether evaluator.run_evaluation has the `stop` argument: a plugin's evaluator without it runs each evaluation
    to the end, as before (the Ray trainers' evaluator actor handle has no run_evaluation at all)."""
    run = getattr(evaluator, "run_evaluation", None)
    return run is not None and "stop" in inspect.signature(run).parameters


def close_evaluator(evaluator: Any) -> None:
    """Close a registered evaluator's resources where it has a close() (plugin evaluators need not)."""
    close = getattr(evaluator, "close", None)
    if callable(close):
        close()


def run_seeded_evaluation(evaluator: Any, networks: Any, iteration: int, seed: int,
                          device: torch.device | str = "cpu", **extra: Any) -> dict[str, float]:
    """evaluator.run_evaluation on a forked torch RNG seeded by (seed, iteration). A diffusion policy's chain draws
    noise even when it acts deterministically: so evaluation settings (episodes, interval, value bias) never change
    the training run, a resumed run evaluates as an uninterrupted one, and the Ray trainers' evaluator actor as the
    serial trainer (the same networks, the same returns, on one device: the actor evaluates on the CPU)."""
    device = torch.device(device)
    with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
        torch.manual_seed(seed * 2 ** 32 + iteration)  # seed < 2^32: no two (seed, iteration) alike
        return evaluator.run_evaluation(networks, iteration, device, **extra)


def policy_action(networks: Any, obs: np.ndarray, deterministic: bool, device: torch.device | str) -> np.ndarray:
    """The networks' action at one observation, as the env takes it."""
    with torch.no_grad():
        obs_t = torch.as_tensor(obs, dtype=torch.float32, device=device).unsqueeze(0)
        return networks.act(obs_t, deterministic=deterministic)[0].cpu().numpy()


def run_episode(env: Any, networks: Any, deterministic: bool, seed: int | None = None,
                device: torch.device | str = "cpu", record_frames: bool = False,
                failure_keys: Sequence[str] = ()) -> dict[str, Any]:
    """One episode; returns the arrays of observations, actions, unscaled rewards and the end flags, and under
    "failures" the failure_keys whose step-info value was true at some step (KeyError naming a key the info lacks)."""
    obs, _ = env.reset(seed=seed)
    observations, actions, rewards, frames = [], [], [], []
    failures: set[str] = set()
    terminated = truncated = False
    while not (terminated or truncated):
        act = policy_action(networks, obs, deterministic, device)
        if record_frames:
            frames.append(env.render())
        observations.append(obs)
        actions.append(act)
        obs, _, terminated, truncated, info = env.step(act)
        rewards.append(info["raw_reward"])
        for key in failure_keys:
            if key not in info:
                raise KeyError(f"eval_failure_keys names {key!r}, which the env's step info lacks; its keys: "
                               f"{sorted(info)}")
            if bool(np.any(info[key])):
                failures.add(key)
    if record_frames:  # the state the episode ended in: a collision, the goal
        frames.append(env.render())
    return {"obs": np.asarray(observations), "act": np.asarray(actions), "rew": np.asarray(rewards),
            "final_obs": np.asarray(obs), "terminated": bool(terminated), "truncated": bool(truncated),
            "frames": frames, "failures": failures}


def episode_tail(env: Any, networks: Any, episode: dict[str, Any], deterministic: bool, max_steps: int,
                 device: torch.device | str = "cpu") -> np.ndarray:
    """Unscaled rewards of up to max_steps steps past a truncated episode's cut (the env's time limit keeps stepping
    the env), the policy acting, until termination: the returns of the episode's last steps without their cut."""
    obs, rewards = episode["final_obs"], []
    for _ in range(max_steps):
        obs, _, terminated, _, info = env.step(policy_action(networks, obs, deterministic, device))
        rewards.append(info["raw_reward"])
        if terminated:
            break
    return np.asarray(rewards, dtype=np.float64)


LONG_BIAS_TAIL = 5_000  # tail steps per episode past which the evaluator warns (gamma above about 0.999)
RELATIVE_BIAS_MIN_RETURN = 1e-3  # the relative bias is omitted where mean |G_t| < this * mean |Q_t| (or is 0)


def discounted_returns(rewards: np.ndarray, gamma: float) -> np.ndarray:
    """G_t = sum_k gamma^k r_{t+k} to the end of the given rewards (float64, same length)."""
    rewards = np.asarray(rewards, dtype=np.float64)
    returns = np.empty_like(rewards)
    acc = 0.0
    for t in range(len(rewards) - 1, -1, -1):
        acc = rewards[t] + gamma * acc
        returns[t] = acc
    return returns


def effective_horizon(gamma: float, tolerance: float = 0.01) -> float:
    """The smallest n with gamma^n < tolerance, ceil(log(tolerance) / log(gamma)); inf for gamma = 1."""
    if gamma >= 1.0:
        return math.inf
    n = math.ceil(math.log(tolerance) / math.log(gamma))
    while gamma ** n >= tolerance:  # settle a rounding of the logarithms either way (gamma = 0.1: n = 3, not 2)
        n += 1
    while n > 0 and gamma ** (n - 1) < tolerance:
        n -= 1
    return float(n)


def kept_steps(length: int, truncated: bool, exclude_steps: float) -> int:
    """How many leading steps of an episode enter the value bias: all of an episode that was not truncated (its
    return is complete), all but the last `exclude_steps` of a truncated one (none when that is inf)."""
    if not truncated:
        return length
    return 0 if math.isinf(exclude_steps) else max(length - int(exclude_steps), 0)


def value_bias(episodes: list[dict[str, Any]], networks: Any, gamma: float, reward_scale: float,
               exclude_steps: float, device: torch.device | str = "cpu") -> dict[str, float]:
    """value_bias, value_relative_bias and value_bias_steps of the episodes (see the module docstring); {} when no
    step is kept. An episode with `terminated`, or with a `tail` of rewards past its cut, keeps all its steps; one
    with only `truncated` drops its last `exclude_steps`."""
    errors, returns = [], []
    for ep in episodes:
        tail = ep.get("tail")
        n = kept_steps(len(ep["rew"]), ep["truncated"] and not ep["terminated"] and tail is None, exclude_steps)
        if n == 0:
            continue
        rewards = ep["rew"] if tail is None else np.concatenate([ep["rew"], tail])
        g = discounted_returns(rewards, gamma)[:n]
        obs = torch.as_tensor(np.asarray(ep["obs"][:n]), dtype=torch.float32, device=device)
        act = torch.as_tensor(np.asarray(ep["act"][:n]), dtype=torch.float32, device=device)
        with torch.no_grad():
            q = networks.estimate_q(obs, act).reshape(-1).double().cpu().numpy() / reward_scale
        errors.append(q - g)
        returns.append(g)
    if not errors:
        return {}
    err, g = np.concatenate(errors), np.concatenate(returns)
    out = {"value_bias": float(err.mean()), "value_bias_steps": int(err.size)}
    mean_abs_g, mean_abs_q = float(np.abs(g).mean()), float(np.abs(err + g).mean())
    if mean_abs_g > 0.0 and mean_abs_g >= RELATIVE_BIAS_MIN_RETURN * mean_abs_q:
        out["value_relative_bias"] = float(err.mean()) / mean_abs_g
    return out


class Evaluator:
    def __init__(self, num_eval_episode: int = 10, eval_deterministic: bool = True, seed: int = 0, **kwargs: Any):
        self.env = create_env(**{**kwargs, "reward_scale": 1.0})
        self.num_eval_episode = num_eval_episode
        self.deterministic = eval_deterministic
        self.seed = seed
        self.failure_keys = list(kwargs.get("eval_failure_keys") or [])
        self.record_value_bias = kwargs.get("record_value_bias", True)
        self.gamma = kwargs.get("gamma", 0.99)  # the algorithms' default discount
        self.reward_scale = kwargs.get("reward_scale", 1.0)  # that of the training envs, which the critic learned
        exclude = kwargs.get("bias_exclude_steps")
        self.bias_exclude_steps = effective_horizon(self.gamma) if exclude is None else float(exclude)
        self.bias_time_limit = kwargs.get("bias_time_limit", "auto")
        if self.bias_time_limit not in ("auto", "exclude", "extend"):
            raise ValueError(f"bias_time_limit={self.bias_time_limit!r}; allowed: 'auto', 'exclude', 'extend'")
        tail = self.bias_exclude_steps
        if self.record_value_bias and self.bias_time_limit != "exclude" and LONG_BIAS_TAIL < tail < math.inf:
            why = f"bias_exclude_steps={exclude}" if exclude is not None else \
                f"gamma={self.gamma}: gamma^n < 1 % at n = {int(tail)}"
            warnings.warn(f"the value bias rolls each evaluation episode cut by its time limit on for up to "
                          f"{int(tail)} more steps ({why}), which makes every evaluation slow; "
                          f"bias_time_limit='exclude', a smaller bias_exclude_steps or record_value_bias=false keeps "
                          f"it short", RuntimeWarning, stacklevel=2)

    def close(self) -> None:
        """Close the evaluation env (a renderer or a simulator process of its own would outlive the run)."""
        self.env.close()

    def _extends(self, episode: dict[str, Any]) -> bool:
        """Whether a truncated episode is rolled on past its cut for the value bias (the module docstring)."""
        if not (self.record_value_bias and episode["truncated"] and not episode["terminated"]):
            return False
        if math.isinf(self.bias_exclude_steps):  # gamma = 1: no finite tail would do
            return False
        return self.bias_time_limit == "extend" or (
            self.bias_time_limit == "auto" and kept_steps(len(episode["rew"]), True, self.bias_exclude_steps) == 0)

    def run_evaluation(self, networks: Any, iteration: int, device: torch.device | str = "cpu",
                       stop: Callable[[], bool] | None = None) -> dict[str, float]:
        """stop: asked before every episode and tail; when it says True, EvaluationStopped is raised (a scheduler's
        SIGTERM must not wait for minutes of evaluation episodes before the trainer checkpoints)."""
        was_training = networks.training
        networks.eval()
        # the tails and the value bias draw on a forked RNG: a diffusion policy's chain noise of the later episodes,
        # and a sampling critic's draws, leave the evaluation's own stream as without them
        devices = [device] if torch.device(device).type == "cuda" else []
        try:
            episodes = []
            for k in range(self.num_eval_episode):
                if stop is not None and stop():
                    raise EvaluationStopped(f"evaluation at iteration {iteration} stopped after {k} episodes")
                ep = run_episode(self.env, networks, self.deterministic, self.seed + EVAL_SEED_OFFSET + k, device,
                                 failure_keys=self.failure_keys)
                if self._extends(ep):
                    if stop is not None and stop():  # a tail can be hundreds of steps
                        raise EvaluationStopped(f"evaluation at iteration {iteration} stopped after {k} episodes "
                                                "and before the value bias's tail of the next")
                    with torch.random.fork_rng(devices=devices):
                        ep["tail"] = episode_tail(self.env, networks, ep, self.deterministic,
                                                  int(self.bias_exclude_steps), device)
                episodes.append(ep)
            bias = {}
            if self.record_value_bias:  # a sampling critic (DSAC-D's "sample_mean") must not move the stream
                with torch.random.fork_rng(devices=devices):
                    bias = value_bias(episodes, networks, self.gamma, self.reward_scale, self.bias_exclude_steps,
                                      device)
        finally:
            networks.train(was_training)
        returns = np.array([ep["rew"].sum() for ep in episodes])
        lengths = np.array([len(ep["rew"]) for ep in episodes])
        failures = {}
        if self.failure_keys:
            failures = {f"{key}_episodes": sum(key in ep["failures"] for ep in episodes) for key in self.failure_keys}
            failures["failed_episodes"] = sum(bool(ep["failures"]) for ep in episodes)  # episodes, not key hits
        return {"iteration": iteration, "TAR": float(returns.mean()), "TAR_std": float(returns.std()),
                "TAR_min": float(returns.min()), "TAR_max": float(returns.max()),
                "episode_length": float(lengths.mean()), **failures, **bias}
