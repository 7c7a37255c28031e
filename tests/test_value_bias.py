"""Value-estimation bias recorded by the evaluator: Monte-Carlo returns, the bias arithmetic (reward_scale undone,
truncation exclusion, terminated episodes kept whole), estimate_q of the twin critics, and the columns a run writes."""
from __future__ import annotations

import csv
import math
import warnings
import os
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch

from gops_dsacd.algorithm.base import ApproxContainerBase
from gops_dsacd.create_pkg.create_env import register
from gops_dsacd.train import train
from gops_dsacd.trainer.evaluator.evaluator import (Evaluator, discounted_returns,
                                                   effective_horizon, kept_steps)
from gops_dsacd.utils.config import ConfigError, validate_config
from tests.test_algorithms import make_alg

TOY_ID = "test_constant_reward"


class ConstantRewardEnv(gym.Env):
    """obs = (t, 1); reward `reward` every step; terminated after `terminate_at` steps if given (else only the
    TimeLimit around it ends the episode)."""

    def __init__(self, reward: float = -2.0, terminate_at: int | None = None, render_mode: str | None = None):
        self.reward, self.terminate_at = float(reward), terminate_at
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)
        self.t = 0

    def _obs(self) -> np.ndarray:
        return np.array([self.t, 1.0], dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        self.t += 1
        terminated = self.terminate_at is not None and self.t >= self.terminate_at
        return self._obs(), self.reward, terminated, False, {}


def make_constant_env(max_episode_steps: int | None = None, render_mode: str | None = None, **kw: Any) -> gym.Env:
    return gym.wrappers.TimeLimit(ConstantRewardEnv(render_mode=render_mode, **kw), max_episode_steps or 10)


register(TOY_ID, make_constant_env, overwrite=True)


class KnownCritic(ApproxContainerBase):
    """act = 0; estimate_q(s, a) = scale * (3 t + 1) (scaled units), so that /reward_scale gives 3 t + 1 when
    scale == reward_scale. Counts its calls and the batch sizes."""

    def __init__(self, scale: float):
        super().__init__()
        self.scale = scale
        self.calls: list[int] = []

    def act(self, obs: torch.Tensor, deterministic: bool) -> torch.Tensor:
        return torch.zeros(obs.shape[0], 1)

    def estimate_q(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        self.calls.append(obs.shape[0])
        return self.scale * (3.0 * obs[:, 0] + 1.0)


def closed_form_returns(c: float, gamma: float, length: int) -> np.ndarray:
    """G_t of a constant reward c over `length` steps: c (1 - gamma^(T - t)) / (1 - gamma)."""
    t = np.arange(length)
    return c * (1.0 - gamma ** (length - t)) / (1.0 - gamma)


def toy_evaluator(num_eval_episode: int = 2, **kw: Any) -> Evaluator:
    return Evaluator(num_eval_episode=num_eval_episode, eval_deterministic=True, seed=0,
                     **{"env_id": TOY_ID, "max_episode_steps": 10, "gamma": 0.5, "reward_scale": 0.25, **kw})


def expected(c: float, gamma: float, length: int, kept: int) -> dict[str, float]:
    g = closed_form_returns(c, gamma, length)[:kept]
    q = 3.0 * np.arange(kept) + 1.0  # obs t of the step's state is t (the state before step t+1)
    err = q - g
    return {"value_bias": err.mean(), "value_relative_bias": err.mean() / np.abs(g).mean()}


# ---------------------------------------------------------------- the pieces
def test_discounted_returns_match_the_closed_form():
    np.testing.assert_allclose(discounted_returns(np.full(10, -2.0), 0.5), closed_form_returns(-2.0, 0.5, 10),
                               rtol=1e-13)
    assert discounted_returns(np.array([1.0, 2.0, 3.0]), 0.9).tolist() == pytest.approx([1 + 0.9 * 2 + 0.81 * 3,
                                                                                          2 + 0.9 * 3, 3])
    assert discounted_returns(np.array([]), 0.9).size == 0


def test_effective_horizon_and_kept_steps():
    assert effective_horizon(0.99) == 459 and 0.99 ** 459 < 0.01 <= 0.99 ** 458
    assert effective_horizon(0.5) == 7 and math.isinf(effective_horizon(1.0))
    assert effective_horizon(0.1) == 3  # 0.1^2 = 0.01 is not below 1 %
    assert kept_steps(200, truncated=True, exclude_steps=459) == 0
    assert kept_steps(1000, truncated=True, exclude_steps=459) == 541
    assert kept_steps(200, truncated=False, exclude_steps=459) == 200
    assert kept_steps(200, truncated=True, exclude_steps=math.inf) == 0


# ---------------------------------------------------------------- the evaluator on the toy task
@pytest.mark.parametrize("exclude, kept", [(None, 3), (4, 6), (0, 10)])
def test_bias_arithmetic_with_truncation(exclude, kept):
    """10-step truncated episodes, gamma 0.5 (automatic exclusion: 7 steps), reward_scale 0.25 undone."""
    ev = toy_evaluator(bias_exclude_steps=exclude)
    net = KnownCritic(scale=0.25)
    out = ev.run_evaluation(net, iteration=3)
    want = expected(-2.0, 0.5, 10, kept)
    assert out["value_bias_steps"] == 2 * kept
    assert out["value_bias"] == pytest.approx(want["value_bias"], rel=1e-12)
    assert out["value_relative_bias"] == pytest.approx(want["value_relative_bias"], rel=1e-12)
    assert net.calls == [kept, kept]  # one batched call per episode, on its kept steps
    assert out["TAR"] == -20.0 and out["episode_length"] == 10


def test_reward_scale_is_undone():
    """The same critic in other scaled units: the bias in unscaled units shifts exactly as predicted."""
    out = toy_evaluator(bias_exclude_steps=0, reward_scale=0.5).run_evaluation(KnownCritic(scale=0.25), 0)
    g = closed_form_returns(-2.0, 0.5, 10)
    assert out["value_bias"] == pytest.approx((0.5 * (3.0 * np.arange(10) + 1.0) - g).mean(), rel=1e-12)


def test_terminated_episode_keeps_all_its_steps():
    ev = toy_evaluator(env_kwargs={"terminate_at": 6})  # ends at 6 < the time limit 10; exclusion 7 ignored
    out = ev.run_evaluation(KnownCritic(scale=0.25), 0)
    want = expected(-2.0, 0.5, 6, 6)
    assert out["value_bias_steps"] == 2 * 6
    assert out["value_bias"] == pytest.approx(want["value_bias"], rel=1e-12)
    assert out["value_relative_bias"] == pytest.approx(want["value_relative_bias"], rel=1e-12)


@pytest.mark.parametrize("mode", ["auto", "extend"])
def test_a_truncated_episode_rolled_on_past_its_cut_keeps_every_step(mode):
    # 10-step episodes, n = 10: "exclude" would keep none; extended, each step's return runs 10 steps past the cut
    # (the toy never terminates), which enter the returns only: TAR and the length stay the episode's
    net = KnownCritic(scale=0.25)
    out = toy_evaluator(bias_exclude_steps=10, bias_time_limit=mode).run_evaluation(net, 0)
    g = closed_form_returns(-2.0, 0.5, 20)[:10]
    err = 3.0 * np.arange(10) + 1.0 - g
    assert out["value_bias_steps"] == 20 and net.calls == [10, 10]
    assert out["value_bias"] == pytest.approx(err.mean(), rel=1e-12)
    assert out["value_relative_bias"] == pytest.approx(err.mean() / np.abs(g).mean(), rel=1e-12)
    assert out["TAR"] == -20.0 and out["episode_length"] == 10
    # "auto" extends only where "exclude" keeps nothing; "extend" always
    assert toy_evaluator(bias_exclude_steps=4)._extends({"rew": np.zeros(10), "truncated": True,
                                                          "terminated": False}) is False
    assert toy_evaluator(bias_exclude_steps=4, bias_time_limit="extend")._extends(
        {"rew": np.zeros(10), "truncated": True, "terminated": False}) is True
    with pytest.raises(ValueError, match="bias_time_limit='always'"):
        toy_evaluator(bias_time_limit="always")
    with pytest.raises(ConfigError, match="bias_time_limit"):
        validate_config({"bias_time_limit": "always"})


def test_a_stop_asked_for_between_an_episode_and_its_tail_stops_before_the_tail():
    from gops_dsacd.trainer.evaluator.evaluator import EvaluationStopped

    asked = []

    def stop() -> bool:  # False before the first episode, True before its tail
        asked.append(len(asked))
        return len(asked) > 1

    net = KnownCritic(scale=0.25)
    with pytest.raises(EvaluationStopped, match="before the value bias's tail"):
        toy_evaluator(bias_exclude_steps=10, bias_time_limit="extend").run_evaluation(net, 0, stop=stop)
    assert asked == [0, 1] and net.calls == []


def test_the_relative_bias_is_a_ratio_of_means():
    # rewards +1, -1, ...: returns near 0 at every other step; a critic off by +0.1 everywhere. The mean of per-step
    # ratios (Q - G) / |G| is dominated by the small returns; the ratio of means is 0.1 / mean |G|
    from gops_dsacd.trainer.evaluator.evaluator import value_bias

    rew = np.array([1.0, -1.0] * 10 + [1.0])
    g = discounted_returns(rew, 0.99)

    class OffBy(KnownCritic):
        def estimate_q(self, obs, act):
            return torch.as_tensor(g[obs[:, 0].long().numpy()] + 0.1)

    episode = {"obs": np.stack([np.arange(21), np.ones(21)], 1), "act": np.zeros((21, 1)), "rew": rew,
               "terminated": True, "truncated": False}
    out = value_bias([episode], OffBy(1.0), 0.99, 1.0, 459.0)
    assert out["value_bias"] == pytest.approx(0.1)
    assert out["value_relative_bias"] == pytest.approx(0.1 / np.abs(g).mean())
    old = (0.1 / np.maximum(np.abs(g), 1e-6)).mean()  # what the old definition reported: 1.48
    assert old > 5 * out["value_relative_bias"]


def test_returns_near_zero_omit_the_relative_bias():
    """A sparse reward not yet reached: all-zero returns and a critic at 0.01 gave a relative bias of 9999.99."""
    from gops_dsacd.trainer.evaluator.evaluator import value_bias

    class Constant(KnownCritic):
        def estimate_q(self, obs, act):
            return torch.full((obs.shape[0],), self.scale)

    for rew in (np.zeros(5), np.full(5, 1e-7)):
        episode = {"obs": np.stack([np.arange(5), np.ones(5)], 1), "act": np.zeros((5, 1)), "rew": rew,
                   "terminated": True, "truncated": False}
        out = value_bias([episode], Constant(0.01), 0.99, 1.0, 459.0)
        assert out["value_bias"] == pytest.approx(0.01, abs=1e-5) and out["value_bias_steps"] == 5
        assert "value_relative_bias" not in out
    out = value_bias([{**episode, "rew": np.full(5, 1e-4)}], Constant(0.01), 0.99, 1.0, 459.0)
    assert 0 < out["value_relative_bias"] < 1e3  # mean |G| = 3e-4 >= 1e-3 * 0.01: kept


def test_recording_the_value_bias_leaves_the_rng_stream_as_without():
    """The Ray evaluator actor draws every evaluation from one stream; a sampling critic (DSAC-D's "sample_mean")
    inside the value bias moved it, so record_value_bias changed later evaluations' returns."""
    class Sampling(KnownCritic):
        def estimate_q(self, obs, act):
            return torch.randn(obs.shape[0])

    states = []
    for record in (True, False):
        torch.manual_seed(0)
        toy_evaluator(record_value_bias=record).run_evaluation(Sampling(1.0), 0)
        states.append(torch.get_rng_state())
    assert torch.equal(states[0], states[1])


def test_no_kept_step_omits_the_keys_and_record_false_skips_the_critic():
    net = KnownCritic(scale=0.25)
    out = toy_evaluator(bias_exclude_steps=10, bias_time_limit="exclude").run_evaluation(net, 0)
    assert not any(k.startswith("value_") for k in out) and net.calls == []
    assert all(np.isfinite(v) for v in out.values())
    out = toy_evaluator(bias_exclude_steps=0, record_value_bias=False).run_evaluation(net, 0)
    assert not any(k.startswith("value_") for k in out) and net.calls == []


def test_container_without_estimate_q_says_what_to_do():
    class NoCritic(ApproxContainerBase):
        def act(self, obs, deterministic):
            return torch.zeros(obs.shape[0], 1)

    with pytest.raises(NotImplementedError, match="NoCritic does not implement estimate_q.*record_value_bias=False"):
        toy_evaluator(bias_exclude_steps=0).run_evaluation(NoCritic(), 0)
    assert "value_bias" not in toy_evaluator(bias_exclude_steps=0, record_value_bias=False).run_evaluation(NoCritic(), 0)


def test_config_keys():
    assert validate_config({"bias_exclude_steps": None, "record_value_bias": False})["record_value_bias"] is False
    assert validate_config({"bias_exclude_steps": 0})["bias_exclude_steps"] == 0
    with pytest.raises(ConfigError, match="bias_exclude_steps"):
        validate_config({"bias_exclude_steps": -1})
    with pytest.raises(ConfigError, match="record_value_bias"):
        validate_config({"record_value_bias": 1})


# ---------------------------------------------------------------- estimate_q of the twin critics
@pytest.mark.parametrize("algorithm", ["SAC", "TD3", "DSACT", "DACER", "DSACD"])
def test_estimate_q_is_the_min_of_the_twin_means(algorithm):
    over = dict(policy_num_steps=3, value_num_steps=3) if algorithm == "DSACD" else \
        dict(policy_num_steps=3) if algorithm == "DACER" else {}
    n = make_alg(algorithm, **over).networks
    obs, act = torch.randn(7, 3), torch.rand(7, 2) * 2 - 1
    if algorithm == "DSACD":  # the DVNs' mean heads (the default, deterministic estimator), in reward units
        q1, q2 = n.q1.mean_q(obs, act, "mean_head"), n.q2.mean_q(obs, act, "mean_head")
    else:
        q1, q2 = n.q1(obs, act), n.q2(obs, act)
    if algorithm in ("DSACT", "DACER"):
        q1, q2 = q1[:, 0], q2[:, 0]
    q = n.estimate_q(obs, act)
    assert q.shape == (7,) and not q.requires_grad
    assert torch.equal(q, torch.min(q1, q2).detach())


# ---------------------------------------------------------------- every algorithm in a run
def _eval_rows(folder: str) -> list[dict[str, str]]:
    with open(os.path.join(folder, "evaluation.csv")) as f:
        return list(csv.DictReader(f))


TINY_DACER = dict(policy_num_steps=3, policy_hidden_sizes=[16, 16], value_hidden_sizes=[16, 16],
                  policy_hidden_activation="mish", entropy_num_samples=20)


TINY_DSACD = dict(TINY_DACER, policy_func_type="DIFFUSION", policy_func_name="DiffusionNet",
                  value_func_type="DIFFUSION", value_func_name="DiffusionValueNet", value_num_steps=3,
                  value_hidden_activation="mish")


@pytest.mark.parametrize("algorithm", ["SAC", "TD3", "DSACT", "DACER", "DSACD"])
def test_every_algorithm_records_value_bias(small_kwargs, algorithm):
    """Pendulum's 200-step episodes are all truncated; with gamma 0.99 the automatic exclusion (459) would keep
    nothing, so the run leaves out the last 150 steps and keeps 50 per episode. (DSAC-D was left out: its value
    bias was never recorded in a run of the suite.)"""
    extra = {"DACER": TINY_DACER, "DSACD": TINY_DSACD}.get(algorithm, {})
    out = train(small_kwargs(algorithm, max_iteration=20, bias_exclude_steps=150, reward_scale=0.5, **extra))
    rows = _eval_rows(out["save_folder"])
    assert [int(float(r["iteration"])) for r in rows] == [0, 20]
    for r in rows:
        assert int(float(r["value_bias_steps"])) == 50
        assert math.isfinite(float(r["value_bias"])) and math.isfinite(float(r["value_relative_bias"]))
    if algorithm == "SAC":  # the TensorBoard tags
        from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

        acc = EventAccumulator(out["save_folder"])
        acc.Reload()
        tags = set(acc.Tags()["scalars"])
        assert {"Evaluation/5. Value bias-RL iter", "Evaluation/6. Relative value bias-RL iter"} <= tags
        values = [e.value for e in acc.Scalars("Evaluation/5. Value bias-RL iter")]
        assert values == pytest.approx([float(r["value_bias"]) for r in rows], rel=1e-6)


def test_record_value_bias_false_removes_the_columns(small_kwargs):
    out = train(small_kwargs("TD3", max_iteration=20, bias_exclude_steps=150, record_value_bias=False))
    rows = _eval_rows(out["save_folder"])
    assert len(rows) == 2 and not any(k.startswith("value_") for k in rows[0])


def test_short_time_limits_roll_on_past_the_cut_by_default(small_kwargs):
    """gamma 0.99 and 200-step truncated episodes: no step has 459 steps left, so "exclude" writes no value_*
    columns (not NaN); the default "auto" rolls each episode on past its cut and keeps all 200 steps."""
    out = train(small_kwargs("TD3", max_iteration=20, bias_time_limit="exclude"))
    rows = _eval_rows(out["save_folder"])
    assert len(rows) == 2 and not any(k.startswith("value_") for k in rows[0])
    out = train(small_kwargs("TD3", max_iteration=20, save_folder=out["save_folder"] + "_auto", bias_time_limit="auto"))
    rows = _eval_rows(out["save_folder"])
    assert [int(float(r["value_bias_steps"])) for r in rows] == [200, 200]
    assert all(float(r["episode_length"]) == 200 for r in rows)


def test_rolling_on_past_the_cut_leaves_a_noisy_policy_s_episodes_alone():
    # a diffusion policy draws chain noise even acting deterministically: the tail's draws must not shift the noise
    # of the later episodes, or TAR (and the best-network choice) would depend on bias_time_limit
    class Noisy(KnownCritic):
        def act(self, obs, deterministic):
            return torch.rand(obs.shape[0], 1) * 2 - 1

    kw = dict(env_id="gym_pendulum", max_episode_steps=None, gamma=0.99, reward_scale=1.0, num_eval_episode=3)
    results = []
    for mode in ("exclude", "extend"):
        torch.manual_seed(0)
        results.append(toy_evaluator(bias_time_limit=mode, **kw).run_evaluation(Noisy(1.0), 0))
    assert results[0]["TAR"] == results[1]["TAR"] and results[0]["TAR_min"] == results[1]["TAR_min"]
    assert "value_bias" not in results[0] and results[1]["value_bias_steps"] == 600


def test_a_discount_near_one_warns_that_the_value_bias_tail_makes_evaluations_slow():
    """gamma 0.9999 rolled each Pendulum evaluation episode on for 46 050 steps, unannounced (39 s an evaluation)."""
    with pytest.warns(RuntimeWarning, match=r"for up to 46050 more steps \(gamma=0.9999"):
        toy_evaluator(gamma=0.9999)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        toy_evaluator(gamma=0.999)  # 4 603 steps: no warning
        toy_evaluator(gamma=0.9999, bias_time_limit="exclude")
        toy_evaluator(gamma=0.9999, record_value_bias=False)
        toy_evaluator(gamma=1.0)  # no finite tail: none is rolled
    with pytest.warns(RuntimeWarning, match=r"for up to 6000 more steps \(bias_exclude_steps=6000\)"):
        toy_evaluator(bias_exclude_steps=6000)
