"""TrainedPolicy: a trained run's policy for a control loop outside the framework."""
import numpy as np
import pytest
import torch

from gops_dsacd.create_pkg.create_env import create_env
from gops_dsacd.train import train
from gops_dsacd.utils.controller import TrainedPolicy
from gops_dsacd.utils.policy_runner import network_notes


def test_its_actions_are_what_the_run_s_env_receives_in_the_run_s_evaluation_mode(small_kwargs):
    folder = train(small_kwargs("SAC", max_iteration=4))["save_folder"]  # SAC evaluates deterministically
    policy = TrainedPolicy(folder)
    assert policy.deterministic and TrainedPolicy(folder, deterministic=False).deterministic is False
    assert policy.notes == network_notes(folder, "best", policy.path)  # what the example_run scripts print
    env = create_env(**{**policy.config, "reward_scale": 1.0})
    received = []
    inner_step = env.unwrapped.step
    env.unwrapped.step = lambda a: (received.append(np.array(a)), inner_step(a))[1]
    obs, _ = env.reset(seed=3)
    sent = []
    for _ in range(20):  # the framework's path: the networks' mean action in [-1, 1], scaled by the env's wrapper
        with torch.no_grad():
            unit = policy.networks.act(torch.as_tensor(obs, dtype=torch.float32)[None], deterministic=True)[0]
        sent.append(policy(obs))
        obs, *_ = env.step(unit.numpy())
    env.close()
    assert np.array_equal(np.asarray(sent).astype(env.unwrapped.action_space.dtype), np.asarray(received))
    assert not np.allclose(np.asarray(received), 0.0)  # Pendulum's torque in [-2, 2], not the unit action
    batch = policy(np.stack([np.zeros(3), np.ones(3)]))  # a batch of observations, a row each
    assert batch.shape == (2, 1) and np.allclose(batch[1], policy(np.ones(3)))
    stochastic = TrainedPolicy(folder, deterministic=False)
    assert not np.allclose(stochastic(np.ones(3)), policy(np.ones(3)))  # it samples around the mean
    with pytest.raises(ValueError, match=r"observation of shape \(4,\); allowed: \[3\] or \[batch >= 1, 3\]"):
        policy(np.zeros(4))
    with pytest.raises(ValueError, match=r"observation of shape \(0, 3\)"):
        policy(np.zeros((0, 3)))
    with pytest.raises(ValueError, match=r"observation entries \[\[1, 1\]\] are NaN, inf or beyond float32"):
        policy([[0.0, 0.0, 0.0], [0.0, float("nan"), 0.0]])
    with pytest.raises(ValueError, match=r"observation entries \[\[2\]\] are NaN, inf or beyond float32"):
        policy([0.0, 0.0, 1e39])  # finite, but inf as the networks would see it
    with pytest.raises(ValueError, match=r"seed=-1; allowed: an integer from 0 to 2\*\*64 - 1"):
        TrainedPolicy(folder, seed=-1)
    assert TrainedPolicy(folder, seed=np.int64(2)).deterministic  # a numpy integer seed is an integer
    sampled = train(small_kwargs("SAC", max_iteration=2, eval_deterministic=False,
                                 save_folder=str(folder) + "_sampled"))["save_folder"]
    assert TrainedPolicy(sampled).deterministic is False  # the mode that run evaluated in


def test_a_diffusion_policy_repeats_for_a_seed_and_leaves_torch_s_random_state_alone(small_kwargs):
    folder = train(small_kwargs("DACER", max_iteration=2, policy_hidden_sizes=[16], policy_num_steps=3,
                                entropy_num_samples=8))["save_folder"]
    obs = np.array([0.3, -0.2, 0.5])
    torch.manual_seed(123)
    before = torch.get_rng_state()
    a, b = TrainedPolicy(folder, deterministic=False, seed=5), TrainedPolicy(folder, deterministic=False, seed=5)
    first = [a(obs) for _ in range(3)]
    assert all(np.array_equal(x, b(obs)) for x in first)  # the same sequence for the same seed
    assert not np.array_equal(first[0], first[1])  # and the chain's noise moves on from call to call
    assert not np.array_equal(first[0], TrainedPolicy(folder, deterministic=False, seed=6)(obs))
    assert torch.equal(torch.get_rng_state(), before)


def test_the_control_loop_example_on_the_raw_env_repeats_the_policy_runner_s_episode(small_kwargs, capsys):
    """example_run/control_loop.py drives the env without the package's wrappers (actions in the env's units):
    from the same reset seed, a deterministic policy's return equals run_policy's, which goes through them."""
    import os
    import runpy

    from gops_dsacd.utils.policy_runner import run_policy
    from tests.conftest import ROOT

    folder = train(small_kwargs("SAC", max_iteration=4))["save_folder"]
    loop = runpy.run_path(os.path.join(ROOT, "example_run", "control_loop.py"))["main"]
    out = loop([folder, "--steps", "200", "--seed", "10000", "--deterministic"])  # run_policy's episode 0 seed
    assert out["returns"] == pytest.approx(run_policy(folder, episodes=1, deterministic=True)["returns"],
                                           rel=1e-6)
    printed = capsys.readouterr().out
    assert len(out["action_ms"]) == 200 and "mean return" in printed
    assert f"episode 0 (reset seed 10000): return {out['returns'][0]:.2f}" in printed  # each episode's, as said
    with pytest.raises(SystemExit):
        loop([folder, "--steps", "0"])


def test_a_noiseless_chain_gives_a_diffusion_policy_s_one_action_and_is_refused_without_a_chain(small_kwargs):
    """A control engineer's repeatable controller (API review): the run's deterministic mode still samples the
    chain, so the same observation gave -0.20, then -0.60."""
    folder = train(small_kwargs("DACER", max_iteration=2, policy_hidden_sizes=[16], policy_num_steps=3,
                                entropy_num_samples=8))["save_folder"]
    obs = np.array([0.3, -0.2, 0.5])
    sampled = TrainedPolicy(folder)
    assert not np.array_equal(sampled(obs), sampled(obs))
    fixed = TrainedPolicy(folder, noiseless_chain=True)
    first = fixed(obs)
    assert all(np.array_equal(first, fixed(obs)) for _ in range(3))
    assert np.array_equal(first, TrainedPolicy(folder, noiseless_chain=True, seed=9)(obs))  # no seed matters
    expected = fixed.networks.policy.act(torch.tensor(obs, dtype=torch.float32)[None], deterministic=True)
    low, high = fixed.low, fixed.high
    assert np.allclose(first, low + (expected.numpy()[0] + 1.0) * (high - low) / 2)
    with pytest.raises(ValueError, match=r"noiseless_chain=True with deterministic=False"):
        TrainedPolicy(folder, noiseless_chain=True, deterministic=False)
    with pytest.raises(ValueError, match=r"noiseless_chain=1; allowed: True or False"):
        TrainedPolicy(folder, noiseless_chain=1)
    sac = train(small_kwargs("SAC", max_iteration=2))["save_folder"]
    with pytest.raises(ValueError, match=r"noiseless_chain=True: the policy of .* \(MLP/StochaPolicy\) has no "
                                         r"diffusion chain; allowed there: False"):
        TrainedPolicy(sac, noiseless_chain=True)


def test_an_observation_outside_the_env_s_box_warns_once(small_kwargs, monkeypatch):
    """Vehicle observations in metres (up to 31) instead of the env's +/-5 scaling gave a saturated action without a
    word (control-engineer review). Pendulum's box: cos and sin in [-1, 1], angular velocity in [-8, 8]."""
    import warnings

    from gops_dsacd.utils.controller import ObservationRangeWarning

    policy = TrainedPolicy(train(small_kwargs("SAC", max_iteration=2))["save_folder"])
    assert policy.obs_high.tolist() == [1.0, 1.0, 8.0]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        policy([1.0, 0.0, 8.0])  # on the bound: no warning
    with pytest.warns(ObservationRangeWarning, match=r"observation entries \[2\] lie outside the observation box of "
                                                     r"gym_pendulum \(2: \[-8, 8\]\)"):
        policy([[1.0, 0.0, 0.0], [1.0, 0.0, 20.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        policy([1.0, 0.0, 20.0])  # once per policy: a control loop is not flooded
    # where the env cannot be built (a plugin env of the training script's own, no MuJoCo here), it loads all the
    # same, unchecked, and says so (the check's env build made TrainedPolicy fail there; diff review)
    import gops_dsacd.utils.controller as controller

    def no_env(config):
        raise ModuleNotFoundError("No module named 'mujoco'")

    monkeypatch.setattr(controller, "_observation_bounds", no_env)
    unchecked = TrainedPolicy(policy.config["save_folder"])
    assert np.isinf(unchecked.obs_high).all() and any("cannot be built here (ModuleNotFoundError" in n
                                                       for n in unchecked.notes)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        unchecked([1.0, 0.0, 20.0])
