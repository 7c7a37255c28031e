"""The return-distribution tools (utils/return_distribution.py): W1, critic samples of each critic kind, Monte-Carlo
returns from a restored env state, and the toy env with a known multi-step return law."""
from __future__ import annotations

import os

import numpy as np
import pytest
import torch
from scipy import stats

from gops_dsacd.apprfunc.mlp import ActionValueDistri
from gops_dsacd.create_pkg.create_env import create_env
from gops_dsacd.env.env_state import get_env_state, set_env_state
from gops_dsacd.utils.return_distribution import critic_return_samples, monte_carlo_returns, wasserstein1
from tests.conftest import ROOT


def test_wasserstein1_of_shifted_laws_is_the_shift_and_bad_input_raises():
    rng = np.random.default_rng(0)
    a = rng.standard_normal(5000)
    assert wasserstein1(a, a + 0.7) == pytest.approx(0.7, abs=1e-9)
    # N(0, 1) against N(0, 2^2): W1 = E|X - 2X| over the quantile coupling = E|X| = sqrt(2 / pi)
    assert wasserstein1(a, 2 * a) == pytest.approx(np.sqrt(2 / np.pi), rel=0.05)
    with pytest.raises(ValueError, match="NaN or inf"):
        wasserstein1(np.array([0.0, np.nan]), a)
    with pytest.raises(ValueError, match="samples on both sides"):
        wasserstein1(np.array([]), a)


class _Twin(torch.nn.Module):
    """Two Gaussian critics; q2 has the lower mean everywhere (the one the targets take)."""

    def __init__(self):
        super().__init__()
        self.q1, self.q2 = ActionValueDistri(obs_dim=2, act_dim=1, hidden_sizes=[8]), \
            ActionValueDistri(obs_dim=2, act_dim=1, hidden_sizes=[8])
        for q, mean in ((self.q1, 5.0), (self.q2, 3.0)):
            last = q.q[-2] if isinstance(q.q[-1], torch.nn.Identity) else q.q[-1]
            torch.nn.init.zeros_(last.weight)
            last.bias.data = torch.tensor([mean, float(np.log(np.expm1(2.0)))])  # softplus(raw) = 2


def test_gaussian_critic_samples_are_its_normal_in_raw_units_from_the_lower_twin():
    z, kind = critic_return_samples(_Twin(), np.zeros(2), np.zeros(1), 20000, reward_scale=0.5, seed=0)
    assert kind == "Gaussian critic"
    # q2: N(3, 2^2) in scaled units -> N(6, 4^2) raw
    assert abs(z.mean() - 6.0) < 0.1 and abs(z.std() - 4.0) < 0.1
    assert stats.kstest((z - 6.0) / 4.0, "norm").pvalue > 0.01


class _ZeroPolicy:
    policy_has_log_prob = True

    def act(self, obs, deterministic):
        return torch.zeros(obs.shape[0], 1)


def test_monte_carlo_returns_take_gamma_one():
    env = create_env(env_id="toy_mixture_return", env_kwargs={"horizon": 2})
    env.reset(seed=0)
    mc = monte_carlo_returns(env, get_env_state(env), _ZeroPolicy(), np.zeros(1), 1000, 1.0, seed=0)
    assert mc["returns"].shape == (1000,) and mc["cut"] == 0  # the toy terminates: no horizon needed
    # the undiscounted law (the shape alone was checked): -1 w.p. 0.7, +2 w.p. 0.3, each of std 0.1
    truth = env.unwrapped.sample_returns(20000, np.random.default_rng(1), 1.0)
    assert wasserstein1(mc["returns"], truth) < 0.08
    assert abs(np.mean(mc["returns"] < 0.5) - 0.7) < 0.05


@pytest.mark.parametrize("horizon", [1, 3])
def test_monte_carlo_returns_from_a_restored_state_follow_the_known_law(horizon: int):
    gamma = 0.9
    env = create_env(env_id="toy_mixture_return", env_kwargs={"horizon": horizon})
    env.reset(seed=0)
    state = get_env_state(env)
    mc = monte_carlo_returns(env, state, _ZeroPolicy(), np.zeros(1), 3000, gamma, seed=0)
    assert mc["cut"] == 0
    truth = env.unwrapped.sample_returns(20000, np.random.default_rng(1), gamma)
    g = mc["returns"]
    assert len(np.unique(g)) > 2900  # fresh env draws per rollout, not one future repeated
    assert wasserstein1(g, truth) < 0.05
    assert abs(np.mean(g < 0.5 * gamma ** (horizon - 1)) - 0.7) < 0.03


def test_toy_env_horizon_gives_zero_rewards_then_the_mixture_and_validates():
    env = create_env(env_id="toy_mixture_return", env_kwargs={"horizon": 3})
    obs, _ = env.reset(seed=0)
    assert obs.tolist() == [1.0, 0.0]
    seen = []
    for _ in range(3):
        obs, r, term, trunc, _ = env.step(np.zeros(1))
        seen.append((r, term))
    assert seen[0] == (0.0, False) and seen[1] == (0.0, False) and seen[2][1] and not trunc
    with pytest.raises(ValueError, match="horizon=0"):
        create_env(env_id="toy_mixture_return", env_kwargs={"horizon": 0})
    with pytest.raises(ValueError, match="allowed: one mean per weight"):
        create_env(env_id="toy_mixture_return", env_kwargs={"weights": [0.5, 0.3, 0.2]})
    with pytest.raises(ValueError, match="mode_width=0: allowed: a number > 0"):
        create_env(env_id="toy_bimodal_bandit", env_kwargs={"mode_width": 0})


def test_monte_carlo_returns_run_on_through_the_time_limit_as_the_critics_bootstrap():
    env = create_env(env_id="gym_pendulum")  # TimeLimit 200, never terminates
    env.reset(seed=0)
    zero = np.zeros(1, dtype=np.float32)
    for _ in range(195):
        env.step(zero)
    state = get_env_state(env)
    through = monte_carlo_returns(env, state, _ZeroAct(), zero, 2, 0.99, max_steps=30, seed=0)
    stopped = monte_carlo_returns(env, state, _ZeroAct(), zero, 2, 0.99, max_steps=30, seed=0,
                                  through_time_limit=False)
    assert through["past_time_limit"] == 2 and through["cut"] == 2  # ran to max_steps past the limit at step 5
    assert stopped["cut"] == 2 and stopped["past_time_limit"] == 0
    set_env_state(env, state)  # the same 30 steps on the bare env, which has no time limit
    base, manual = env.unwrapped, 0.0
    for k in range(30):
        manual += 0.99 ** k * float(base.step(zero)[1])
    assert through["returns"] == pytest.approx([manual, manual], rel=1e-9)
    assert stopped["returns"][0] > manual + 1.0  # five steps of Pendulum's cost, not thirty


class _ZeroAct:
    def act(self, obs, deterministic):  # no policy_has_log_prob: a deterministic policy (as TD3's container)
        assert deterministic is True
        return torch.zeros(obs.shape[0], 1)


class _NoisyTwin(_Twin):
    policy_has_log_prob = True

    def act(self, obs, deterministic):
        return torch.randn(obs.shape[0], 1).clamp(-1, 1)


def test_compare_at_state_leaves_the_global_rng_alone_and_td3_acts_deterministically():
    from gops_dsacd.utils.return_distribution import compare_at_state, policy_acts_own_law
    env = create_env(env_id="toy_mixture_return", env_kwargs={"horizon": 2})
    obs, _ = env.reset(seed=0)
    networks = _NoisyTwin()
    torch.manual_seed(123)
    before = torch.get_rng_state()
    compare_at_state(env, networks, obs, None, 0.9, n_critic=50, n_mc=20, seed=4)
    assert torch.equal(torch.get_rng_state(), before)
    assert policy_acts_own_law(_ZeroAct()) is True and policy_acts_own_law(_NoisyTwin()) is False


class _Sampling(torch.nn.Module):
    def __init__(self, q):
        super().__init__()
        self.q = q

    def forward(self, o, a):
        return self.q(o, a) + 1e-3 * torch.randn(o.shape[0], 2)


class _SampledMeanTwin(_Twin):
    """Critics whose mean estimate samples (a DVN with value_mean_estimator="sample_mean")."""

    def __init__(self):
        super().__init__()
        self.q1, self.q2 = _Sampling(self.q1), _Sampling(self.q2)


def test_critic_samples_leave_the_global_rng_alone_when_the_twin_choice_samples():
    networks = _SampledMeanTwin()
    torch.manual_seed(7)
    before = torch.get_rng_state()
    critic_return_samples(networks, np.zeros(2), np.zeros(1), 10, seed=0)
    assert torch.equal(torch.get_rng_state(), before)


def test_rollouts_act_as_the_policy_of_the_critics_target_and_report_the_w1_noise():
    """DACER's critic learns the return of the noisy online policy (next_action_policy="online"): its Monte-Carlo
    rollouts must add that noise; with "target" (DSAC-D's default) they sample the chain without it."""
    from gops_dsacd.create_pkg.create_alg import create_alg
    from gops_dsacd.utils.return_distribution import compare_at_state, critic_policy_acts
    from tests.test_algorithms import make_kwargs

    alg = create_alg(**make_kwargs("DACER", policy_num_steps=3, value_hidden_sizes=[8], policy_hidden_sizes=[8],
                                   entropy_num_samples=10))
    assert alg.next_action_policy == "online"
    assert critic_policy_acts(alg.networks, "online") is False and critic_policy_acts(alg.networks, "target") is True
    assert critic_policy_acts(alg.networks, None) is True  # unknown: the policy's own law
    assert critic_policy_acts(_ZeroAct(), "online") is True and critic_policy_acts(_NoisyTwin(), "online") is False
    env = create_env(env_id="toy_mixture_return", env_kwargs={"horizon": 2})
    obs, _ = env.reset(seed=0)
    r = compare_at_state(env, _NoisyTwin(), obs, None, 0.9, n_critic=50, n_mc=40, seed=4)
    assert 0.0 < r["mc_w1_halves"] < 2.0  # two halves of one law are not at W1 0


def test_rollouts_act_with_the_target_policy_where_the_critics_target_draws_from_it():
    """DSAC-D's and DSAC-T's critics learn the return of the target policy (next_action_policy="target"): the
    rollouts acted with the online one, which early in a run is another policy."""
    from gops_dsacd.create_pkg.create_alg import create_alg
    from gops_dsacd.utils.return_distribution import critic_policy_networks
    from tests.test_algorithms import make_kwargs

    alg = create_alg(**make_kwargs("DSACT", value_hidden_sizes=[8], policy_hidden_sizes=[8]))
    n = alg.networks
    with torch.no_grad():
        for p in n.policy_target.parameters():
            p.add_(torch.randn_like(p))
    online = n.policy
    obs = torch.randn(5, 3)
    target_acting = critic_policy_networks(n, "target")
    got = target_acting.act(obs, True)
    assert n.policy is online and target_acting.policy_has_log_prob == n.policy_has_log_prob
    n.policy = n.policy_target
    want = n.act(obs, True)
    n.policy = online
    assert torch.equal(got, want) and not torch.equal(got, n.act(obs, True))
    assert critic_policy_networks(n, "target_noisy") is not n
    assert critic_policy_networks(n, "online") is n and critic_policy_networks(n, None) is n
    td3 = create_alg(**make_kwargs("TD3", value_hidden_sizes=[8], policy_hidden_sizes=[8]))
    assert critic_policy_networks(td3.networks, td3.next_action_policy).policy is td3.networks.policy_target
    zero = _ZeroAct()
    assert critic_policy_networks(zero, "target") is zero  # no target policy: the networks themselves


def test_plot_return_distribution_refuses_max_steps_zero(capsys):
    import runpy

    run = runpy.run_path(os.path.join(ROOT, "example_run", "plot_return_distribution.py"))
    for flag in ("--max-steps", "--max_steps"):  # underscores as in the other scripts; the old spelling still works
        with pytest.raises(SystemExit):
            run["main"](["/nonexistent", flag, "0"])
        assert "--max_steps 0" in capsys.readouterr().err
