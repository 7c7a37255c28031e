"""DiffusionNet inside algorithms: DACER (and DSAC-T taking a diffusion policy by kwargs), TD3 with DiffusionNet,
SAC refusing it, the entropy regulator moving alpha, and short learning runs."""
from __future__ import annotations

import copy
import csv
import os
import pickle

import pytest
import torch

from gops_dsacd.create_pkg.create_alg import create_alg
from tests.test_algorithms import assert_same_state, make_batch, make_kwargs, same, snapshot

DIFFUSION = dict(policy_func_type="DIFFUSION", policy_func_name="DiffusionNet", policy_num_steps=5,
                 policy_hidden_activation="mish", entropy_num_samples=40, delay_alpha_update=3)


def make_dacer(algorithm: str = "DACER", seed: int = 0, **over):
    torch.manual_seed(seed)
    return create_alg(**make_kwargs(algorithm, **{**DIFFUSION, **over}))


def test_sac_refuses_a_policy_without_log_density():
    with pytest.raises(ValueError, match="SAC needs log pi.*DIFFUSION/DiffusionNet has no log-density"):
        create_alg(**make_kwargs("SAC", **DIFFUSION))
    # first, also where a DSAC-T script's other keys are refused too (they came first, one at a time)
    with pytest.raises(ValueError, match="SAC needs log pi"):
        create_alg(**make_kwargs("SAC", **DIFFUSION, next_action_policy="target", value_func_name="ActionValueDistri"))


def test_dacer_refuses_a_gaussian_policy():
    with pytest.raises(ValueError, match="DACER needs a policy without a log-density"):
        create_alg(**make_kwargs("DACER", policy_func_type="MLP", policy_func_name="StochaPolicy"))


@pytest.mark.parametrize("algorithm", ["DACER", "DSACT"])
def test_diffusion_policy_schedule(algorithm):
    """Critics every update, policy every 2nd, alpha only on the regulator's iterations (0, 3, 6, ...)."""
    alg = make_dacer(algorithm, delay_update=2)
    assert alg.networks.regulator is not None and not alg.networks.policy_has_log_prob
    steps = {}
    for it in range(4):
        before = snapshot(alg)
        info = alg.local_update(make_batch(it), it)
        after = snapshot(alg)
        steps[it] = (not same(before["policy"], after["policy"]), not same(before["log_alpha"], after["log_alpha"]))
        assert not same(before["critics"], after["critics"])
        assert ("policy_entropy" in info) == (it % 3 == 0)
    assert steps == {0: (True, True), 1: (False, False), 2: (True, False), 3: (False, True)}


def test_dacer_remote_update_equals_local_update():
    a = make_dacer(delay_update=2)
    b = copy.deepcopy(a)
    for it in range(4):
        batch = make_batch(it)
        torch.manual_seed(7 + it)
        info_a = a.local_update(batch, it)
        c = copy.deepcopy(b)
        torch.manual_seed(7 + it)
        info_c, upd = c.get_remote_update_info(batch, it)
        b.remote_update(pickle.loads(pickle.dumps(upd)))
        assert info_a == info_c
        assert_same_state(a, b)


@pytest.mark.parametrize("target,direction", [(-5.0, -1), (5.0, +1)])
def test_alpha_moves_toward_the_target_entropy(target, direction):
    """Entropy above the target lowers alpha (less exploration noise); below the target raises it."""
    alg = make_dacer(delay_alpha_update=1, target_entropy=target, alpha_learning_rate=3e-2)
    alpha0 = alg.networks.log_alpha.exp().item()
    for it in range(10):
        info = alg.local_update(make_batch(it), it)
    alpha = alg.networks.log_alpha.exp().item()
    assert (alpha - alpha0) * direction > 0.1 * alpha0
    assert -5.0 < info["policy_entropy"] < 5.0  # d = 2 noisy actions in [-1, 1]: a moderate entropy


def test_exploration_noise_scales_with_alpha():
    alg = make_dacer(explore_noise_scale=0.5)
    obs = torch.zeros(1, 3).repeat(2000, 1)
    torch.manual_seed(0)
    clean = alg.networks.act(obs, deterministic=True)
    torch.manual_seed(0)
    noisy = alg.networks.act(obs, deterministic=False)
    assert noisy.abs().max() <= 1.0
    with torch.no_grad():
        alg.networks.log_alpha.fill_(-10.0)  # alpha ~ 0: no noise left
    torch.manual_seed(0)
    assert torch.allclose(alg.networks.act(obs, deterministic=False), clean, atol=1e-3)
    assert (noisy - clean).std() > 0.3


def _evals(folder):
    with open(os.path.join(folder, "evaluation.csv")) as f:
        return [float(r["TAR"]) for r in csv.DictReader(f)]


PENDULUM = dict(value_hidden_sizes=[64, 64], policy_hidden_sizes=[64, 64], max_iteration=4000, buffer_warm_size=500,
                replay_batch_size=128, sample_batch_size=1, vector_env_num=1, eval_interval=500, num_eval_episode=5,
                log_save_interval=500, apprfunc_save_interval=4000, reward_scale=0.1)


@pytest.mark.slow  # 65 to 100 s here; the bandit test below keeps a DACER learning check in the default suite
def test_dacer_learns_pendulum(tmp_path):
    """5 000 iterations: at 4 000 the seeds ended at -438 / -218 / -461 (max of the last 3 evaluations; seed 2
    below the -450 bar), so rounding-level changes decided the test. At 5 000, seeds 0 to 3 reach -158 / -159 /
    -217 / -244 (fused Adam, 2026-12-12; 64 to 69 s each here at 1 thread)."""
    from gops_dsacd.train import train
    from tests.conftest import pendulum_kwargs

    kw = pendulum_kwargs("DACER", str(tmp_path / "dacer"), **{**PENDULUM, "max_iteration": 5000},
                         policy_num_steps=10, policy_hidden_activation="mish", delay_alpha_update=500)
    evals = _evals(train(kw)["save_folder"])
    assert evals[0] < -900 and max(evals[-3:]) > -450, evals


def test_td3_takes_diffusionnet_by_kwargs_and_updates_its_chain():
    """The fast check (the learning run below is marked slow to keep the suite under 10 minutes)."""
    from gops_dsacd.create_pkg.create_alg import create_alg
    from tests.test_algorithms import make_batch, make_kwargs

    torch.manual_seed(0)
    alg = create_alg(**make_kwargs("TD3", policy_func_type="DIFFUSION", policy_func_name="DiffusionNet",
                                   policy_num_steps=4, policy_hidden_activation="mish"))
    assert type(alg.networks.policy).__name__ == "DiffusionNet"
    before = [p.detach().clone() for p in alg.networks.policy.parameters()]
    alg.local_update(make_batch(0), 0)  # iteration 0: a policy step
    assert all(not torch.equal(b, p) for b, p in zip(before, alg.networks.policy.parameters()))


@pytest.mark.slow
def test_td3_takes_diffusionnet_by_kwargs_and_learns(tmp_path):
    """Measured: passes in about 85 s here (6 500 iterations)."""
    from gops_dsacd.train import train
    from tests.conftest import pendulum_kwargs

    # TD3 updates its policy every second update and explores with a fixed noise: it needs more iterations
    kw = pendulum_kwargs("TD3", str(tmp_path / "td3"), **{**PENDULUM, "max_iteration": 6500}, policy_func_type="DIFFUSION",
                         policy_func_name="DiffusionNet", policy_num_steps=10, policy_hidden_activation="mish")
    evals = _evals(train(kw)["save_folder"])
    assert evals[0] < -900 and max(evals[-3:]) > -450, evals


def test_weighted_denoising_actor_refuses_what_it_cannot_use():
    with pytest.raises(ValueError, match="weighted_denoising' fits a diffusion policy.*Gaussian policy"):
        create_alg(**make_kwargs("DSACT", actor_loss="weighted_denoising"))
    with pytest.raises(ValueError, match="takes no actor_entropy_weight > 0"):
        make_dacer(actor_loss="weighted_denoising", actor_entropy_weight=0.1)
    with pytest.raises(ValueError, match="actor_candidates \\+ actor_uniform_candidates = 1; allowed: at least 2"):
        make_dacer(actor_loss="weighted_denoising", actor_candidates=0, actor_uniform_candidates=1)
    with pytest.raises(ValueError, match="actor_loss='q'; allowed: 'reparameterised', 'weighted_denoising'"):
        make_dacer(actor_loss="q")


class _PeakCritic(torch.nn.Module):
    """A fixed distributional critic whose mean peaks at a = (0.5, -0.5): [mu, sigma]."""

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        mu = -(act - torch.tensor([0.5, -0.5])).square().sum(-1)
        return torch.stack((mu, torch.ones_like(mu)), -1)


def test_batch_weight_scale_keeps_a_flat_state_near_uniform_and_a_steep_one_sharp():
    """Two states: Q varies 100 times more over the actions in state 1 than in state 0. Per-state scaling gives both
    the same sharp weights; the batch-pooled scale leaves state 0's nearly uniform."""
    class _TwoScaleCritic(torch.nn.Module):
        def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
            mu = -(act - 0.5).square().sum(-1) * torch.where(obs[:, 0] > 0, 100.0, 1.0)
            return torch.stack((mu, torch.ones_like(mu)), -1)

    ess = {}
    for scale in ("state", "batch"):
        alg = make_dacer(actor_loss="weighted_denoising", actor_candidates=0, actor_uniform_candidates=64,
                         actor_weight_temperature=0.3, actor_weight_scale=scale, policy_hidden_sizes=[16])
        alg.networks.q1 = alg.networks.q2 = _TwoScaleCritic()
        per_state = []
        for sign in (-1.0, 1.0):
            torch.manual_seed(0)
            obs = torch.full((64, 3), sign)
            per_state.append(alg.weighted_denoising_loss(obs, alg.networks.estimate_q)[1].item())
        obs = torch.cat((torch.full((32, 3), -1.0), torch.full((32, 3), 1.0)))
        torch.manual_seed(0)
        ess[scale] = per_state, alg.weighted_denoising_loss(obs, alg.networks.estimate_q)[1].item()
    (flat_alone, steep_alone), _ = ess["state"]
    assert abs(flat_alone - steep_alone) < 0.1 * steep_alone and steep_alone < 32  # per-state: equally sharp
    # pooled over a batch of both states: the flat half's weights are nearly uniform (ESS near 64), the steep half's
    # sharp, so the batch-mean ESS lies far above the per-state one
    assert ess["batch"][1] > 1.5 * ess["state"][1] and ess["batch"][1] > 32, ess
    with pytest.raises(ValueError, match="actor_weight_scale='global'; allowed: 'state', 'batch'"):
        make_dacer(actor_loss="weighted_denoising", actor_weight_scale="global")


@pytest.mark.parametrize("algorithm", ("DACER", "DSACD"))
def test_next_action_policy_picks_the_policy_and_the_noise_of_a_prime(algorithm: str) -> None:
    """target: the target policy as it is; online: the online policy plus noise; target_noisy: the target policy
    plus the regulator's noise lambda alpha N(0, I), clipped to the box."""
    class _Constant(torch.nn.Module):
        def __init__(self, value: float) -> None:
            super().__init__()
            self.value = value

        def forward(self, obs: torch.Tensor) -> torch.Tensor:
            return torch.full((obs.shape[0], 2), self.value)

    obs2 = torch.rand(4000, 3)
    expected_std = 0.1 * 3.0  # explore_noise_scale lambda (default 0.1) times alpha (3.0 here)
    for choice, mean, std in (("target", -0.2, 0.0), ("online", 0.3, expected_std), ("target_noisy", -0.2, expected_std)):
        alg = make_dacer(algorithm, next_action_policy=choice, alpha=3.0)
        alg.networks.policy, alg.networks.policy_target = _Constant(0.3), _Constant(-0.2)
        act2, _ = alg.td_next_action(obs2)
        assert act2.mean().item() == pytest.approx(mean, abs=0.02), choice
        assert act2.std().item() == pytest.approx(std, abs=0.02), choice
        assert act2.abs().max() <= 1.0
    with pytest.raises(ValueError, match="next_action_policy='sideways'; allowed: 'target', 'online', 'target_noisy'"):
        make_dacer(algorithm, next_action_policy="sideways")
    with pytest.raises(ValueError, match="'target_noisy' adds the exploration noise of a policy without log pi"):
        create_alg(**make_kwargs("DSACT", next_action_policy="target_noisy"))


def test_mirror_target_policy_gives_the_mirror_image_of_the_action_at_the_mirrored_state_for_half_the_rows():
    class _Recorder(torch.nn.Module):
        """A one-sided policy: action (0.5, 0.2) whatever the state; remembers the states it was asked about."""

        def forward(self, obs: torch.Tensor) -> torch.Tensor:
            self.seen = obs.clone()
            return torch.tensor([0.5, 0.2]).expand(obs.shape[0], 2)

    signs = dict(buffer_mirror_obs_signs=[1, -1, 1], buffer_mirror_act_signs=[-1, 1])
    alg = make_dacer(mirror_target_policy=True, **signs)
    policy = _Recorder()
    obs2 = torch.rand(2000, 3) + 0.1  # every entry > 0, so a mirrored row shows in its sign
    torch.manual_seed(0)
    act2, log_prob2 = alg.next_action(obs2, policy, noisy=False)
    flipped = policy.seen[:, 1] < 0
    assert log_prob2 is None and 0.45 < flipped.float().mean().item() < 0.55
    assert torch.equal(policy.seen[:, [0, 2]], obs2[:, [0, 2]]) and torch.equal(policy.seen[:, 1].abs(), obs2[:, 1])
    assert torch.equal(act2[:, 0], torch.where(flipped, -0.5, 0.5)) and torch.all(act2[:, 1] == 0.2)
    assert make_dacer().next_action(obs2, policy, noisy=False)[0][:, 0].eq(0.5).all()  # off: the policy as it is
    with pytest.raises(ValueError, match="mirror_target_policy=True needs the symmetry"):
        make_dacer(mirror_target_policy=True)
    with pytest.raises(ValueError, match="mirror_target_policy=True: SAC does not read it"):
        create_alg(**make_kwargs("SAC", mirror_target_policy=True, **signs))
    with pytest.raises(ValueError, match="mirror_target_policy=True: TD3 does not read it"):  # without the signs too
        create_alg(**make_kwargs("TD3", mirror_target_policy=True))


@pytest.mark.parametrize("own", [0, 8])
def test_weighted_denoising_actor_moves_the_policy_to_the_critics_peak(own):
    alg = make_dacer(actor_loss="weighted_denoising", actor_candidates=own, actor_uniform_candidates=24,
                     actor_weight_temperature=0.3, policy_hidden_sizes=[32, 32])
    n = alg.networks
    n.q1 = n.q2 = _PeakCritic()
    obs = torch.randn(32, 3, generator=torch.Generator().manual_seed(0))
    opt = torch.optim.Adam(n.policy.parameters(), lr=1e-2)

    def distance() -> float:
        with torch.no_grad():
            return (n.policy.sample(obs, n=16) - torch.tensor([0.5, -0.5])).norm(dim=-1).mean().item()

    start = distance()
    for _ in range(150):
        loss, ess = alg.weighted_denoising_loss(obs, n.estimate_q)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert 1.0 < ess.item() < own + 24  # the weights prefer some candidates, not one alone
    assert distance() < 0.5 * start, (start, distance())


def test_diffusion_policy_keeps_both_modes_of_the_bandit_where_the_gaussian_cannot(tmp_path):
    """toy_bimodal_bandit (equal reward bumps at a = -0.6 and +0.6, width 0.15). DACER with the weighted-denoising
    actor, its example script as is (1 500 iterations, about 80 s here): 200 samples of the policy's chain at the
    start state, at least 15 % within 0.1 of each bump (a uniform policy puts 10 % there). Seeds 0-3 gave 0.505 /
    0.33 (this test), 0.355 / 0.425, 0.53 / 0.335, 0.475 / 0.315 (docs/results.md). DSAC-T's tanh-Gaussian, its
    example script for 4 000 iterations: one mode. It sits wide over the valley until it commits to one bump,
    between iterations 2 500 and 3 500 in seeds 0-3 (at 4 000: 100 / 0, 0 / 99.5, 0 / 98.5, 100 / 0 %)."""
    import runpy

    from gops_dsacd.train import train
    from tests.conftest import ROOT

    plot = runpy.run_path(os.path.join(ROOT, "example_run", "plot_action_samples.py"))
    shares = {}
    for name, script, over in (("diffusion", "dacer/dacer_diffusion_bimodal_weighted_offserial.py", {}),
                               ("gaussian", "dsact/dsact_mlp_bimodal_offserial.py", {"max_iteration": 4000})):
        kwargs = runpy.run_path(os.path.join(ROOT, "example_train", script))["KWARGS"]
        folder = train({**kwargs, **over, "save_folder": str(tmp_path / name), "progress_bar": False})["save_folder"]
        _, acts = plot["action_samples"](folder, 200)
        shares[name] = plot["mode_shares"](acts, [-0.6, 0.6], 0.1)
    assert min(shares["diffusion"]) >= 0.15, shares
    assert sum(shares["diffusion"]) >= 0.5, shares  # most samples in the two modes: a near-uniform law has 0.2
    assert max(shares["gaussian"]) >= 0.5 and min(shares["gaussian"]) < 0.15, shares


def test_the_actor_step_logs_the_fraction_of_actions_at_the_bound():
    from gops_dsacd.algorithm.common_parts import at_bound_fraction

    assert at_bound_fraction(torch.tensor([[1.0, 0.5], [-1.0, 0.9995]])).item() == 0.75
    for algorithm in ("DACER", "DSACD"):
        over = {"value_func_type": "DIFFUSION", "value_func_name": "DiffusionValueNet", "value_num_steps": 3,
                "value_hidden_activation": "mish"} if algorithm == "DSACD" else {}
        alg = make_dacer(algorithm, **over)
        info = alg.local_update(make_batch(0), 0)  # update 0 is a policy step
        assert 0.0 <= info["actor_actions_at_bound"] <= 1.0
        with torch.no_grad():  # drive every chain to the bound: the policy's last layer says "far outside"
            last = [m for m in alg.networks.policy.modules() if isinstance(m, torch.nn.Linear)][-1]
            last.weight.zero_()
            last.bias.fill_(-50.0)
        assert alg.local_update(make_batch(1), 2)["actor_actions_at_bound"] == 1.0


@pytest.mark.parametrize("samples,components", [(1, 1), (2, 2), (5, 3)])
def test_the_regulator_refuses_fewer_than_two_samples_per_mixture_component(samples, components):
    """One sample per component fits points: the entropy estimate sat at reg_covar's floor (-5.49 for a 1-D action)
    whatever the policy did, and alpha only rose."""
    with pytest.raises(ValueError, match=f"entropy_num_samples={samples} must be at least twice "
                                         f"entropy_num_components={components}"):
        make_dacer(entropy_num_samples=samples, entropy_num_components=components)
    make_dacer(entropy_num_samples=2 * components, entropy_num_components=components)
    make_dacer(entropy_num_samples=samples, entropy_num_components=components, auto_alpha=False)  # no estimate


def test_entropy_estimate_is_that_of_the_exploration_noise_around_the_chain_s_actions():
    """The estimate's value had no test (only -5 < H < 5): an estimate of the chain's actions without the added
    noise passed. A constant chain plus lambda alpha N(0, I): the noise's Gaussian entropy, d/2 log(2 pi e (lambda
    alpha)^2), and d log 2 more when alpha doubles."""
    import math

    from gops_dsacd.algorithm.entropy_regulator import EntropyRegulator

    class _ConstantChain(torch.nn.Module):
        def sample(self, obs: torch.Tensor, n: int = 1) -> torch.Tensor:
            return torch.full((obs.shape[0], n, 6), 0.2)

    regulator = EntropyRegulator({"action_dim": 6})  # lambda 0.1, 200 samples, 3 components
    obs = torch.zeros(32, 3)
    estimates = {}
    for alpha in (1.0, 2.0):  # noise std 0.1 and 0.2: the clip at +-1 is 8 and 4 stds away
        torch.manual_seed(0)
        estimates[alpha] = regulator.estimate_entropy(_ConstantChain(), obs, torch.tensor(alpha)).item()
    true = 0.5 * 6 * math.log(2 * math.pi * math.e * 0.1 ** 2)  # -5.30
    assert estimates[1.0] == pytest.approx(true, abs=0.2)  # -5.25 measured
    assert estimates[2.0] - estimates[1.0] == pytest.approx(6 * math.log(2.0), abs=0.05)  # 4.159 measured
