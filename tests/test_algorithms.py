"""SAC, TD3 and DSAC-T: update schedule, remote-update equivalence, DSAC-T targets, a small learning check.

The DSAC-T loss function itself is tested with the other building blocks in test_apprfunc.py.
"""
from __future__ import annotations

import copy
import os
import pickle
import subprocess
import sys
from typing import Any

import pytest
import torch
from torch import nn

from gops_dsacd.algorithm.base import AlgorithmBase
from gops_dsacd.algorithm.dsact import DSACT
from gops_dsacd.create_pkg.create_alg import create_alg
from gops_dsacd.utils.config import validate_config

ALGS = ("SAC", "TD3", "DSACT")


def make_kwargs(algorithm: str, action_dim: int = 2, **over: Any) -> dict[str, Any]:
    kw = dict(algorithm=algorithm, obsv_dim=3, action_dim=action_dim,
              value_hidden_sizes=[32, 32], value_hidden_activation="gelu",
              policy_hidden_sizes=[32, 32], policy_hidden_activation="gelu",
              value_learning_rate=1e-3, policy_learning_rate=1e-3, alpha_learning_rate=1e-2)
    return {**kw, **over}


def make_alg(algorithm: str, seed: int = 0, **over: Any) -> AlgorithmBase:
    torch.manual_seed(seed)
    return create_alg(**make_kwargs(algorithm, **over))


def make_batch(seed: int, n: int = 64, obs_dim: int = 3, act_dim: int = 2) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {"obs": torch.randn(n, obs_dim, generator=g), "act": torch.rand(n, act_dim, generator=g) * 2 - 1,
            "rew": torch.randn(n, generator=g), "obs2": torch.randn(n, obs_dim, generator=g),
            "done": (torch.rand(n, generator=g) < 0.2).float()}


def params(module: nn.Module | None) -> list[torch.Tensor]:
    return [] if module is None else [p.detach().clone() for p in module.parameters()]


def same(a: list[torch.Tensor], b: list[torch.Tensor]) -> bool:
    return len(a) == len(b) and all(torch.equal(x, y) for x, y in zip(a, b))


def snapshot(alg: AlgorithmBase) -> dict[str, list[torch.Tensor]]:
    n = alg.networks
    return {"critics": params(n.q1) + params(n.q2), "policy": params(n.policy),
            "targets": params(n.q1_target) + params(n.q2_target) + params(n.policy_target),
            "log_alpha": [n.log_alpha.detach().clone()] if hasattr(n, "log_alpha") else []}


# ---- schedule: what steps on which iteration ----
def update_once(algorithm: str, iteration: int) -> tuple[dict, dict, dict[str, float]]:
    """Snapshots before and after one local update with delay_update=2, and its info."""
    alg = make_alg(algorithm, delay_update=2)
    before = snapshot(alg)
    info = alg.local_update(make_batch(0), iteration)
    return before, snapshot(alg), info


@pytest.mark.parametrize("algorithm", ALGS)
def test_delayed_iteration_steps_only_the_critics(algorithm: str) -> None:
    before, after, info = update_once(algorithm, iteration=1)
    assert not same(before["critics"], after["critics"])
    for key in ("policy", "targets", "log_alpha"):
        assert same(before[key], after[key]), key
    assert "loss_actor" not in info and "loss_critic" in info


DIFFUSION_SMALL = dict(policy_func_type="DIFFUSION", policy_func_name="DiffusionNet", policy_num_steps=3,
                       value_num_steps=3, entropy_num_samples=20, delay_alpha_update=2,
                       policy_hidden_activation="mish", value_hidden_activation="mish")


@pytest.mark.parametrize("algorithm", ALGS + ("DACER", "DSACD"))
def test_before_policy_update_start_only_critics_and_their_targets_step(algorithm: str) -> None:
    extra = DIFFUSION_SMALL if algorithm in ("DACER", "DSACD") else {}
    alg = make_alg(algorithm, delay_update=2, policy_update_start=4, **extra)
    n = alg.networks
    for iteration in (0, 2):  # policy (and regulator alpha) iterations by their schedules, but before the start
        before = snapshot(alg)
        info = alg.local_update(make_batch(iteration), iteration)
        after = snapshot(alg)
        assert not same(before["critics"], after["critics"]) and "loss_actor" not in info
        assert same(before["policy"], after["policy"]) and same(before["log_alpha"], after["log_alpha"])
        assert not same(params(n.q1_target), before["targets"][:len(params(n.q1_target))])
    before = snapshot(alg)
    info = alg.local_update(make_batch(4), 4)
    assert "loss_actor" in info and not same(before["policy"], snapshot(alg)["policy"])
    if algorithm != "TD3":
        assert not same(before["log_alpha"], snapshot(alg)["log_alpha"])
    with pytest.raises(ValueError, match="policy_update_start"):
        validate_config({"algorithm": algorithm, "env_id": "gym_pendulum", "policy_update_start": -1})


def test_the_entropy_regulator_schedule_counts_from_policy_update_start() -> None:
    """Its first alpha step is at policy_update_start; it used to wait for the next multiple of delay_alpha_update
    (alpha stayed at 3 for 20 000 updates with a start of 15 000)."""
    kw = {**DIFFUSION_SMALL, "delay_alpha_update": 10_000}
    late, plain = make_alg("DACER", **kw, policy_update_start=15_000), make_alg("DACER", **kw)
    assert [i for i in range(40_000) if late.is_alpha_step(i)] == [15_000, 25_000, 35_000]
    assert [i for i in range(40_000) if plain.is_alpha_step(i)] == [0, 10_000, 20_000, 30_000]


@pytest.mark.parametrize("algorithm", ("SAC", "TD3"))
def test_algorithms_without_another_actor_loss_refuse_one(algorithm: str) -> None:
    with pytest.raises(ValueError, match=f"actor_loss='weighted_denoising': {algorithm} has only its own"):
        make_alg(algorithm, actor_loss="weighted_denoising", **(DIFFUSION_SMALL if algorithm == "TD3" else {}))


@pytest.mark.parametrize("algorithm", ALGS)
def test_policy_iteration_steps_everything(algorithm: str) -> None:
    before, after, info = update_once(algorithm, iteration=0)
    for key in ("critics", "policy", "targets", "log_alpha"):
        assert all(not torch.equal(x, y) for x, y in zip(before[key], after[key])) or not before[key], key
    expected = {"loss_critic", "loss_actor", "q_mean", "target_q_mean"}
    expected |= {"alpha", "policy_entropy"} if algorithm != "TD3" else set()
    expected |= {"q_std"} if algorithm == "DSACT" else set()
    assert set(info) == expected and all(isinstance(v, float) for v in info.values())


@pytest.mark.parametrize("algorithm", ("SAC", "DSACT"))
def test_alpha_changes_only_with_auto_alpha(algorithm: str) -> None:
    alg = make_alg(algorithm, auto_alpha=False, alpha=0.3)
    assert "alpha" not in alg.networks.optimizers
    before = snapshot(alg)
    info = alg.local_update(make_batch(0), iteration=0)
    assert same(before["log_alpha"], snapshot(alg)["log_alpha"]) and abs(info["alpha"] - 0.3) < 1e-6
    assert not same(before["policy"], snapshot(alg)["policy"])


@pytest.mark.parametrize("algorithm", ALGS)
def test_actor_loss_leaves_critic_gradients_alone(algorithm: str) -> None:
    # Same seed: iteration 0 (critic + actor losses) and 1 (critic loss only) give the same critic gradients.
    alg = make_alg(algorithm, delay_update=2)
    grads = []
    for it in (0, 1):
        torch.manual_seed(5)
        alg.compute_gradients(make_batch(0), it)
        grads.append([p.grad.clone() for p in alg.networks.optimized_parameters("q1")])
        if it == 1:
            assert all(p.grad is None for p in alg.networks.policy.parameters())
    assert same(*grads)
    assert all(p.requires_grad for p in alg.networks.q1.parameters())


@pytest.mark.parametrize("algorithm", ALGS)
def test_act_bounds_and_determinism(algorithm: str) -> None:
    alg = make_alg(algorithm)
    obs = 10 * torch.randn(256, 3)
    a = alg.networks.act(obs, deterministic=False)
    assert a.shape == (256, 2) and a.abs().max() <= 1.0 and not a.requires_grad
    assert torch.equal(alg.networks.act(obs, True), alg.networks.act(obs, True))
    assert not torch.equal(alg.networks.act(obs, False), alg.networks.act(obs, False))


def test_sac_has_no_target_policy() -> None:
    assert make_alg("SAC").networks.policy_target is None
    with pytest.raises(ValueError, match="online"):
        make_alg("SAC", next_action_policy="target")


# ---- remote update == local update ----
def assert_same_state(a: AlgorithmBase, b: AlgorithmBase) -> None:
    sa, sb = a.checkpoint_state(), b.checkpoint_state()
    for k, v in sa["networks"].items():
        assert torch.equal(v, sb["networks"][k]), k
    for name, opt in sa["optimizers"].items():
        for pid, st in opt["state"].items():
            for k, v in st.items():
                assert torch.allclose(v, sb["optimizers"][name]["state"][pid][k], atol=1e-7), (name, pid, k)


@pytest.mark.parametrize("algorithm", ALGS)
def test_remote_update_equals_local_update(algorithm: str) -> None:
    a = make_alg(algorithm, delay_update=2)
    b = copy.deepcopy(a)
    for it in range(5):  # policy steps at 0, 2, 4
        batch = make_batch(it)
        torch.manual_seed(100 + it)
        info_a = a.local_update(batch, it)
        c = copy.deepcopy(b)  # the worker holds the learner's current networks
        torch.manual_seed(100 + it)
        info_c, upd = c.get_remote_update_info(batch, it)
        b.remote_update(pickle.loads(pickle.dumps(upd)))
        assert info_a == info_c
        assert_same_state(a, b)
    if algorithm == "DSACT":
        assert b.networks.mean_std1.item() > 0 and torch.equal(a.networks.mean_std2, b.networks.mean_std2)


WORKER = """
import pickle, sys, torch
from gops_dsacd.create_pkg.create_alg import create_alg
job = pickle.load(open(sys.argv[1], "rb"))
torch.set_num_threads(job["threads"])
alg = create_alg(**job["kwargs"])
alg.load_checkpoint_state(job["state"])
torch.manual_seed(job["seed"])
pickle.dump(alg.get_remote_update_info(job["batch"], job["iteration"]), open(sys.argv[2], "wb"))
"""


def test_remote_update_from_a_separate_process(tmp_path: Any) -> None:
    kwargs = make_kwargs("DSACT")
    a = make_alg("DSACT")
    for it in range(2):  # set mean_std and the optimizer states first
        a.local_update(make_batch(it), it)
    b = copy.deepcopy(a)
    job = {"kwargs": kwargs, "state": b.checkpoint_state(), "batch": make_batch(9), "iteration": 2, "seed": 7,
           "threads": torch.get_num_threads()}
    (tmp_path / "job.pkl").write_bytes(pickle.dumps(job))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([os.getcwd(), os.environ.get("PYTHONPATH", "")])}
    subprocess.run([sys.executable, "-c", WORKER, str(tmp_path / "job.pkl"), str(tmp_path / "upd.pkl")],
                   check=True, timeout=60, env=env)
    info_c, upd = pickle.loads((tmp_path / "upd.pkl").read_bytes())
    torch.manual_seed(7)
    info_a = a.local_update(job["batch"], 2)
    b.remote_update(upd)
    assert info_a.keys() == info_c.keys()
    assert_same_state(a, b)


# ---- DSAC-T targets and loss ----
def constant_output(net: nn.Module, values: list[float]) -> None:
    last = [m for m in net.modules() if isinstance(m, nn.Linear)][-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.copy_(torch.tensor(values))


def test_dsact_target_uses_the_lower_target_mean_and_done_stops_bootstrap() -> None:
    alg: DSACT = make_alg("DSACT", auto_alpha=False, alpha=1e-12)
    raw_std = 0.5  # softplus(0.5) = 0.974
    constant_output(alg.networks.q1_target, [5.0, raw_std])
    constant_output(alg.networks.q2_target, [3.0, raw_std])
    batch = make_batch(0)
    rew, obs2, alpha = batch["rew"], batch["obs2"], alg.networks.log_alpha.exp().detach()
    y, y_s = alg.compute_targets(rew, torch.zeros_like(rew), obs2, alpha)
    assert torch.allclose(y, rew + 0.99 * 3.0, atol=1e-5)
    sigma = torch.nn.functional.softplus(torch.tensor(raw_std)).item()
    assert ((y_s - y).abs() <= 0.99 * 3 * sigma + 1e-4).all() and (y_s - y).std() > 0.1  # sampled near critic 2
    y, y_s = alg.compute_targets(rew, torch.ones_like(rew), obs2, alpha)
    assert torch.equal(y, rew) and torch.equal(y_s, rew)


@pytest.mark.parametrize("next_action_policy", ("target", "online"))
def test_dsact_next_action_policy_selects_the_policy_of_a_prime(next_action_policy: str) -> None:
    alg: DSACT = make_alg("DSACT", next_action_policy=next_action_policy)
    batch, alpha = make_batch(0), torch.tensor(0.2)
    args = (batch["rew"], batch["done"], batch["obs2"], alpha)
    torch.manual_seed(3)
    y_before, _ = alg.compute_targets(*args)
    constant_output(alg.networks.policy_target, [0.9, -0.9, -1.0, -1.0])
    torch.manual_seed(3)
    y_after, _ = alg.compute_targets(*args)
    assert torch.equal(y_before, y_after) == (next_action_policy == "online")


def test_dsact_first_batch_sets_mean_std_then_ema() -> None:
    alg = make_alg("DSACT", tau_b=0.1)
    batch = make_batch(0)
    sigma1 = alg.networks.q1(batch["obs"], batch["act"])[:, 1].mean().detach()
    _, stats = alg.compute_gradients(batch, 1)
    assert torch.allclose(stats["mean_std1"], sigma1)
    alg.networks.mean_std1.fill_(2.0)
    _, stats = alg.compute_gradients(batch, 1)
    assert torch.allclose(stats["mean_std1"], 0.9 * 2.0 + 0.1 * sigma1)


# ---- learning sanity on a one-step problem ----
@pytest.mark.parametrize("algorithm", ALGS)
def test_critic_fits_a_constant_reward_and_policy_finds_the_best_action(algorithm: str) -> None:
    # One-step bandit: r = 1 - (a - 0.5)^2 summed over one action dim, every transition terminal.
    alg = make_alg(algorithm, action_dim=1, value_learning_rate=3e-3, policy_learning_rate=3e-3,
                   auto_alpha=False, alpha=0.01, delay_update=1)
    torch.manual_seed(0)
    for it in range(400):
        obs = torch.randn(128, 3)
        act = torch.rand(128, 1) * 2 - 1
        batch = {"obs": obs, "act": act, "rew": 1.0 - (act[:, 0] - 0.5) ** 2, "obs2": torch.randn(128, 3),
                 "done": torch.ones(128)}
        info = alg.local_update(batch, it)
    assert abs(info["q_mean"] - info["target_q_mean"]) < 0.1
    # the critic itself, on fresh pairs (the batch means above pass a constant critic): Var(r) is about 0.4
    obs, act = torch.randn(512, 3), torch.rand(512, 1) * 2 - 1
    with torch.no_grad():
        mse = float(((alg.networks.estimate_q(obs, act).reshape(-1) - (1.0 - (act[:, 0] - 0.5) ** 2)) ** 2).mean())
    assert mse < 0.01, mse  # measured 3.5e-4 to 4.7e-4; a constant critic: about 0.4
    a = alg.networks.act(torch.randn(64, 3), deterministic=True)
    assert (a - 0.5).abs().mean() < 0.15


def test_a_stale_update_from_an_unset_statistic_keeps_the_current_estimate():
    # DSAC-T's b (mean_std1/2) is -1 until the first batch sets it: a second learner that also started unset must
    # not overwrite the first one's estimate, nor add its change from -1
    driver = make_alg("DSACT")
    learners = [copy.deepcopy(driver), copy.deepcopy(driver)]
    updates = [pickle.loads(pickle.dumps(alg.get_remote_update_info(make_batch(it), it)[1]))
               for it, alg in zip((0, 1), learners)]
    driver.remote_update(updates[0])
    first = float(driver.networks.mean_std1)
    assert first > 0 and first == float(updates[0]["stats"]["mean_std1"])
    driver.remote_update(updates[1])
    assert float(driver.networks.mean_std1) == first
    # once set, a stale learner's EMA step is added to the current value
    learner = copy.deepcopy(driver)
    _, stale = learner.get_remote_update_info(make_batch(2), 2)
    driver.local_update(make_batch(3), 3)
    now = float(driver.networks.mean_std1)
    driver.remote_update(stale)
    step = float(stale["stats"]["mean_std1"]) - first
    assert float(driver.networks.mean_std1) == pytest.approx(now + step, abs=1e-6)


def test_an_unsquashed_gaussian_policy_warns_that_the_critic_sees_actions_outside_the_box():
    with pytest.warns(UserWarning, match="GaussDistribution.*outside \\[-1, 1\\]"):
        make_alg("SAC", policy_act_distribution="GaussDistribution")


@pytest.mark.parametrize("algorithm", ("SAC", "TD3", "DSACT"))
def test_a_batch_with_reward_or_done_columns_is_refused(algorithm: str) -> None:
    """A [B, 1] reward broadcast with the critics' [B] outputs into a [B, B] target and trained on it silently."""
    alg = make_alg(algorithm)
    for key in ("rew", "done"):
        batch = make_batch(0)
        batch[key] = batch[key].unsqueeze(1)
        with pytest.raises(ValueError, match=r"allowed: shape \(64,\) each"):
            alg.local_update(batch, 0)


def test_a_checkpoint_of_another_auto_alpha_is_named_and_default_distribution_is_the_tanh_gaussian():
    """Resuming with auto_alpha turned on failed with a bare KeyError: 'alpha'; turned off it loaded silently and
    dropped the learned alpha. policy_act_distribution="default", which the config allows, was refused by SAC."""
    fixed, tuned = make_alg("SAC", auto_alpha=False), make_alg("SAC")
    for src, dst in ((fixed, tuned), (tuned, fixed)):
        with pytest.raises(ValueError, match=r"the checkpoint holds the optimizers .* but this config builds .*"
                                             r"was auto_alpha changed"):
            dst.load_checkpoint_state(src.checkpoint_state())
    for algorithm in ("SAC", "DSACT"):
        alg = make_alg(algorithm, policy_act_distribution="default")
        assert alg.networks.action_distribution_cls.__name__ == "TanhGaussDistribution"
    from gops_dsacd.utils.cli import RESUME_FIXED_KEYS
    assert {"auto_alpha", "policy_act_distribution"} <= set(RESUME_FIXED_KEYS)
