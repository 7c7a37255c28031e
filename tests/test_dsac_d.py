"""DSAC-D as far as it is built: construction rules, the update schedule, exact remote updates (running return
statistics included), the reward-fed normalisation, and the toy env with a known return law. Learning checks come
with the issue that finishes DSAC-D."""
from __future__ import annotations

import copy
import pickle

import numpy as np
import pytest
import torch

from gops_dsacd.create_pkg.create_alg import create_alg
from gops_dsacd.create_pkg.create_env import create_env
from tests.test_algorithms import assert_same_state, make_batch, make_kwargs

SMALL = dict(policy_num_steps=4, value_num_steps=4, entropy_num_samples=30, delay_alpha_update=3,
             value_hidden_sizes=[32, 32], policy_hidden_sizes=[32, 32], value_hidden_activation="mish",
             policy_hidden_activation="mish")


def make_dsacd(seed: int = 0, **over):
    torch.manual_seed(seed)
    return create_alg(**make_kwargs("DSACD", **{**SMALL, **over}))


def test_refuses_gaussian_policy_and_gaussian_critic():
    with pytest.raises(ValueError, match="DSACD needs a diffusion policy"):
        make_dsacd(policy_func_type="MLP", policy_func_name="StochaPolicy")
    with pytest.raises(ValueError, match="diffusion value network"):
        make_dsacd(value_func_type="MLP", value_func_name="ActionValueDistri")


@pytest.mark.parametrize("option", [{}, {"target_selection": "min_shared_noise"}, {"bounded_target": True},
                                    {"target_entropy_term": "constant"}, {"next_action_policy": "online"}])
def test_remote_update_equals_local_update(option):
    a = make_dsacd(**option)
    b = copy.deepcopy(a)
    for it in range(4):
        batch = make_batch(it)
        torch.manual_seed(11 + it)
        info_a = a.local_update(batch, it)
        c = copy.deepcopy(b)
        torch.manual_seed(11 + it)
        info_c, upd = c.get_remote_update_info(batch, it)
        b.remote_update(pickle.loads(pickle.dumps(upd)))
        assert info_a == info_c
        assert_same_state(a, b)
    assert int(b.networks.q1.z_count) == 4


def test_statistics_come_from_rewards_not_from_bootstrapped_samples():
    alg = make_dsacd()
    batch = make_batch(0)
    batch["rew"] = torch.full_like(batch["rew"], -2.0) + 0.1 * torch.randn_like(batch["rew"])
    batch["done"] = torch.zeros_like(batch["done"])
    alg.local_update(batch, 1)
    q1 = alg.networks.q1
    assert abs(q1.z_mean.item() - (-200.0)) < 5.0  # horizon 1 / (1 - 0.99) = 100 times the mean reward
    assert 10.0 < q1.z_std.item() < 40.0


def test_schedule_policy_every_second_update_alpha_on_its_own():
    alg = make_dsacd(delay_update=2)
    seen = [set(alg.local_update(make_batch(it), it)) for it in range(4)]
    assert "loss_actor" in seen[0] and "loss_actor" not in seen[1] and "loss_actor" in seen[2]
    assert "policy_entropy" in seen[0] and "policy_entropy" in seen[3] and "policy_entropy" not in seen[2]


def test_mixture_return_env_has_the_stated_law():
    env = create_env(env_id="toy_mixture_return")
    rewards = []
    for k in range(4000):
        env.reset(seed=k)
        _, r, term, trunc, _ = env.step(np.zeros(1))
        assert term and not trunc
        rewards.append(r)
    rewards = np.array(rewards)
    assert abs(np.mean(rewards < 0.5) - 0.7) < 0.03
    assert abs(rewards[rewards < 0.5].mean() + 1.0) < 0.02 and abs(rewards[rewards > 0.5].mean() - 2.0) < 0.02
