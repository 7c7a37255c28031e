"""DSAC-D: construction rules, the update schedule, exact remote updates (running return statistics included), the
reward-fed normalisation, the toy env with a known return law, the DVN recovering it (against DSAC-T's Gaussian), an
update that changes exactly the intended parameters, and learning on Pendulum."""
from __future__ import annotations

import copy
import math
import warnings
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
    with pytest.raises(ValueError) as both:  # named together, a line each
        make_dsacd(policy_func_type="MLP", policy_func_name="StochaPolicy", value_func_type="MLP",
                   value_func_name="ActionValueDistri")
    lines = str(both.value).splitlines()
    assert len(lines) == 2 and "diffusion policy" in lines[0] and "diffusion value network" in lines[1]


def test_takes_a_registered_subclass_of_the_diffusion_value_network():
    """DSACD checks its critic by role, as the other algorithms do: a plugin's subclass is accepted by its name."""
    from gops_dsacd.apprfunc.diffusion_value_net import DiffusionValueNet
    from gops_dsacd.create_pkg.create_apprfunc import register

    class PluginDVN(DiffusionValueNet):
        pass

    from gops_dsacd.create_pkg.create_apprfunc import APPRFUNC_REGISTRY

    register("DIFFUSION", "TestPluginDVN", PluginDVN, overwrite=True)
    try:
        alg = make_dsacd(value_func_name="TestPluginDVN")
        assert isinstance(alg.networks.q1, PluginDVN)
    finally:  # a local class no other process can import: it must not stay in the registry for later tests
        APPRFUNC_REGISTRY._entries.pop("DIFFUSION/TestPluginDVN", None)


@pytest.mark.parametrize("option", [{}, {"target_selection": "min_shared_noise"}, {"bounded_target": True},
                                    {"target_entropy_term": "constant"}, {"next_action_policy": "online"},
                                    {"value_mean_head_popart": True}, {"value_target_statistics": "copy"},
                                    {"next_action_policy": "target_noisy"}, {"value_chain_target": "residual"},
                                    {"value_spread_calibration": True},
                                    {"mirror_target_policy": True, "buffer_mirror_obs_signs": [1, -1, 1],
                                     "buffer_mirror_act_signs": [-1, 1]}])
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


def test_stale_remote_updates_add_their_statistics_steps():
    # the async trainer with two learners applies gradients computed at older weights: each brings its step of the
    # running statistics (moved onto the current values), not the values it computed from older ones
    driver = make_dsacd()
    driver.local_update(make_batch(0), 0)  # the statistics are set
    learners = [copy.deepcopy(driver), copy.deepcopy(driver)]  # both at the same weights
    updates = [pickle.loads(pickle.dumps(alg.get_remote_update_info(make_batch(it), it)[1]))
               for it, alg in zip((1, 2), learners)]
    sequential = copy.deepcopy(driver)
    for it in (1, 2):
        sequential.local_update(make_batch(it), it)
    for update in updates:
        driver.remote_update(update)
    q, ref, second = driver.networks.q1, sequential.networks.q1, learners[1].networks.q1
    assert int(q.z_count) == int(ref.z_count) == 3  # overwriting kept the second learner's 2
    for name in ("z_mean", "z_var"):  # the statistics come from rewards: both steps count, as sequentially
        gap = abs(float(getattr(q, name) - getattr(ref, name)))
        assert gap < 0.1 * abs(float(getattr(second, name) - getattr(ref, name))), name
    assert float(q.z_std) == pytest.approx(float(q.z_var) ** 0.5, rel=1e-6)
    assert float(q.target_lo) <= min(float(a.networks.q1.target_lo) for a in learners)
    assert float(q.target_hi) >= max(float(a.networks.q1.target_hi) for a in learners)


def test_stale_updates_from_unset_statistics_and_fixed_statistics():
    # running statistics: both learners start before the first batch (z_count 0); the second's first estimate must
    # not be added on top of the first's (z_mean would be the sum of two batch means)
    driver = make_dsacd()
    learners = [copy.deepcopy(driver), copy.deepcopy(driver)]
    updates = [pickle.loads(pickle.dumps(alg.get_remote_update_info(make_batch(it), it)[1]))
               for it, alg in zip((0, 1), learners)]
    driver.remote_update(updates[0])
    first = float(driver.networks.q1.z_mean)
    assert first == float(updates[0]["stats"]["q1.z_mean"]) != 0.0
    driver.remote_update(updates[1])
    assert float(driver.networks.q1.z_mean) == first and float(driver.networks.q1.z_std) == float(
        updates[0]["stats"]["q1.z_std"])
    # fixed statistics (z_count 0 for good): the clip window is still an envelope, not the last learner's
    driver = make_dsacd(value_norm_mode="fixed", value_norm_shift=-10.0, value_norm_scale=5.0)
    learners = [copy.deepcopy(driver), copy.deepcopy(driver)]
    updates = [pickle.loads(pickle.dumps(alg.get_remote_update_info(make_batch(it), it)[1]))
               for it, alg in zip((0, 1), learners)]
    for update in updates:
        driver.remote_update(update)
    lows = [float(u["stats"]["q1.target_lo"]) for u in updates]
    assert float(driver.networks.q1.target_lo) == min(lows) and float(driver.networks.q1.z_mean) == -10.0


def test_with_the_defaults_the_chain_does_not_steer_the_policy():
    # the actor reads the mean heads, the heads learn from the TD target of means and the statistics from rewards:
    # a different chain (here one centred on the head) changes only the chains. Fitting the heads to the sampled
    # z0 (value_mean_head_target="sample") couples them, and the policy changes too.
    def run(**over):
        alg = make_dsacd(**over)
        for it in range(6):
            torch.manual_seed(11 + it)
            alg.local_update(make_batch(it), it)
        return alg.networks.state_dict()

    def changed(sd):
        return sorted({".".join(k.split(".")[:2]) for k in base if not torch.equal(base[k], sd[k])})

    base = run()
    chain_parts = [f"{q}.{part}" for q in ("q1", "q1_target", "q2", "q2_target")
                   for part in ("eps_net", "target_hi", "target_lo")]  # the denoiser and its clip window
    assert changed(run(value_chain_target="residual")) == sorted(chain_parts + ["spread_ema"])
    assert {"policy.eps_net", "q1.mean_head"} <= set(changed(run(value_mean_head_target="sample")))


def test_statistics_come_from_rewards_not_from_bootstrapped_samples():
    alg = make_dsacd()
    batch = make_batch(0)
    batch["rew"] = torch.full_like(batch["rew"], -2.0) + 0.1 * torch.randn_like(batch["rew"])
    batch["done"] = torch.zeros_like(batch["done"])
    alg.local_update(batch, 1)
    q1 = alg.networks.q1
    assert abs(q1.z_mean.item() - (-200.0)) < 5.0  # horizon 1 / (1 - 0.99) = 100 times the mean reward
    assert 10.0 < q1.z_std.item() < 40.0


def test_equal_rewards_keep_the_spread_floor_of_the_statistics():
    # a batch of one repeated reward (an alive bonus with nothing else) has no spread of its own: the floor,
    # 10 % of |H E[r]|, must still hold, or z_std decays to norm_min_std and the normalised targets blow up
    alg = make_dsacd()
    batch = make_batch(0)
    batch["rew"] = torch.full_like(batch["rew"], 5.0)
    batch["done"] = torch.zeros_like(batch["done"])
    pseudo = alg.reward_scale_targets(batch["rew"], batch["done"])
    assert abs(pseudo.mean().item() - 500.0) < 1e-3 and abs(pseudo.std(unbiased=False).item() - 50.0) < 1e-3
    for it in range(3):
        alg.local_update(batch, it)
    q1 = alg.networks.q1
    assert abs(q1.z_mean.item() - 500.0) < 1.0 and abs(q1.z_std.item() - 50.0) < 1.0


def test_gamma_one_without_terminations_caps_the_statistics_horizon():
    """gamma = 1 (allowed) and a batch without a termination made the horizon infinite: NaN statistics at once."""
    from gops_dsacd.algorithm.dsac_d import HORIZON_CAP

    alg = make_dsacd(gamma=1.0)
    batch = make_batch(0)
    batch["rew"] = torch.full_like(batch["rew"], -2.0) + 0.1 * torch.randn_like(batch["rew"])
    batch["done"] = torch.zeros_like(batch["done"])
    pseudo = alg.reward_scale_targets(batch["rew"], batch["done"])
    assert torch.isfinite(pseudo).all() and abs(pseudo.mean().item() / batch["rew"].mean().item() - HORIZON_CAP) < 1
    info = alg.local_update(batch, 1)
    assert all(math.isfinite(v) for v in info.values() if isinstance(v, float))
    assert math.isfinite(alg.networks.q1.z_mean.item()) and math.isfinite(alg.networks.q1.z_std.item())


def test_target_dvns_average_their_statistics_like_their_parameters():
    """A target DVN's output is z_mean + z_std * h(params): its statistics follow the online ones at tau, as its
    parameters do, so it stays the running average of the online function ("copy", the earlier rule, copies them)."""
    from gops_dsacd.utils.common import polyak_update

    source, target = torch.nn.BatchNorm1d(2), torch.nn.BatchNorm1d(2)
    source.running_mean.fill_(4.0)
    source.num_batches_tracked.fill_(7)
    polyak_update(target, source, 0.25, average_buffers=True)
    assert torch.allclose(target.running_mean, torch.full((2,), 1.0)) and int(target.num_batches_tracked) == 7
    polyak_update(target, source, 0.25)
    assert torch.equal(target.running_mean, source.running_mean)
    for rule in ("average", "copy"):
        alg = make_dsacd(value_target_statistics=rule, tau=0.005)
        alg.local_update(make_batch(0), 0)  # the first batch sets the statistics; a fresh target takes them as they are
        assert float(alg.networks.q1_target.z_mean) == float(alg.networks.q1.z_mean)
        old = float(alg.networks.q1_target.z_mean)
        batch = make_batch(1)
        batch["rew"] = batch["rew"] + 5.0
        alg.local_update(batch, 1)
        alg.local_update(batch, 2)  # a target step
        new = float(alg.networks.q1.z_mean)
        assert abs(new - old) > 0.01
        expected = old + 0.005 * (new - old) if rule == "average" else new
        assert float(alg.networks.q1_target.z_mean) == pytest.approx(expected, rel=1e-6)
    with pytest.raises(ValueError, match="value_target_statistics='lagged'; allowed: 'average', 'copy'"):
        make_dsacd(value_target_statistics="lagged")
    with pytest.raises(ValueError, match="value_mean_head_popart=True with value_target_statistics='copy'"):
        make_dsacd(value_mean_head_popart=True, value_target_statistics="copy")


def test_resume_of_a_run_made_before_the_statistics_rule_keeps_the_copy_rule(tmp_path):
    """config.json now records value_target_statistics; a folder without it was made under "copy"."""
    import json

    from gops_dsacd.utils.cli import parse_args

    for recorded, expected in ((None, "copy"), ("average", "average")):
        config = {"algorithm": "DSACD", "env_id": "gym_pendulum", "max_iteration": 10}
        if recorded is not None:
            config["value_target_statistics"] = recorded
        folder = tmp_path / str(recorded)
        folder.mkdir()
        (folder / "config.json").write_text(json.dumps(config))
        (folder / "checkpoint").mkdir()  # parse_args checks that a checkpoint is there; it does not read it
        (folder / "checkpoint" / "checkpoint.pt").write_bytes(b"")
        assert parse_args({}, ["--resume", str(folder)])["value_target_statistics"] == expected
    assert "value_target_statistics" not in parse_args({"algorithm": "DSACD", "env_id": "gym_pendulum"}, [])
    assert make_dsacd().network_args["value_target_statistics"] == "average"  # what train.py writes to config.json


def test_schedule_policy_every_second_update_alpha_on_its_own():
    alg = make_dsacd(delay_update=2)  # delay_alpha_update 3 (SMALL)
    seen, alpha_moved = [], []
    for it in range(4):
        before = alg.networks.log_alpha.detach().clone()
        seen.append(set(alg.local_update(make_batch(it), it)))
        alpha_moved.append(not torch.equal(alg.networks.log_alpha.detach(), before))
    assert "loss_actor" in seen[0] and "loss_actor" not in seen[1] and "loss_actor" in seen[2]
    assert "loss_actor" not in seen[3]
    assert "policy_entropy" in seen[0] and "policy_entropy" in seen[3] and "policy_entropy" not in seen[2]
    assert "policy_entropy" not in seen[1]
    assert alpha_moved == [True, False, False, True]  # alpha itself steps at 0 and 3 only (not only its log key)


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


TOY = dict(env_id="toy_mixture_return", env_kwargs={"horizon": 2}, seed=0, reward_scale=1.0, tau=0.01,
           value_hidden_sizes=[64, 64, 64], policy_hidden_sizes=[32, 32], value_learning_rate=3e-3,
           policy_learning_rate=1e-3, alpha_learning_rate=1e-3, max_iteration=2000, buffer_warm_size=256,
           buffer_max_size=100_000, replay_batch_size=128, sample_batch_size=4, vector_env_num=4,
           eval_interval=2000, num_eval_episode=1, log_save_interval=1000, apprfunc_save_interval=2000,
           progress_bar=False, record_value_bias=False)
TOY_ALGS = {
    "DSACD": dict(algorithm="DSACD", policy_func_type="DIFFUSION", policy_func_name="DiffusionNet",
                  policy_num_steps=3, policy_hidden_activation="mish", value_func_type="DIFFUSION",
                  value_func_name="DiffusionValueNet", value_num_steps=20, value_hidden_activation="mish"),
    "DSACT": dict(algorithm="DSACT", policy_func_type="MLP", policy_func_name="StochaPolicy",
                  value_func_type="MLP", value_func_name="ActionValueDistri", value_hidden_activation="gelu"),
}


def test_dvn_recovers_a_multimodal_return_law_that_the_dsact_gaussian_cannot(tmp_path):
    """toy_mixture_return, 2 steps: return at the start = gamma * (-1 w.p. 0.7, +2 w.p. 0.3, std 0.1), carried
    back through one bootstrapped target. DVN samples at the start state: both modes within 10 % of the spread
    between them, masses within 10 points, W1 to the true law at most half that of DSAC-T's Gaussian."""
    from gops_dsacd.train import train
    from gops_dsacd.utils.policy_runner import load_policy
    from gops_dsacd.utils.return_distribution import critic_return_samples, wasserstein1

    env = create_env(env_id="toy_mixture_return", env_kwargs={"horizon": 2})
    gamma = 0.99
    truth = env.unwrapped.sample_returns(20000, np.random.default_rng(0), gamma)
    lo, hi = -1.0 * gamma, 2.0 * gamma
    w1 = {}
    for name, over in TOY_ALGS.items():
        folder = train({**TOY, **over, "save_folder": str(tmp_path / name)})["save_folder"]
        _, alg, _ = load_policy(folder, "last")
        obs, _ = env.reset(seed=0)
        z, _ = critic_return_samples(alg.networks, obs, np.zeros(1), 4000, seed=1)
        w1[name] = wasserstein1(z, truth)
        if name == "DSACD":
            low = z < 0.5 * (lo + hi)
            assert abs(low.mean() - 0.7) < 0.10, low.mean()
            assert abs(np.median(z[low]) - lo) < 0.1 * (hi - lo), np.median(z[low])
            assert abs(np.median(z[~low]) - hi) < 0.1 * (hi - lo), np.median(z[~low])
    assert 2.0 * w1["DSACD"] < w1["DSACT"], w1
    assert w1["DSACD"] < 0.3, w1  # on its own too (0.17 measured): the ratio loosens where DSAC-T does worse


def _grads(module: torch.nn.Module) -> dict[str, torch.Tensor | None]:
    return {k: None if p.grad is None else p.grad.clone() for k, p in module.named_parameters()}


def test_update_changes_the_intended_parameters_and_the_actor_step_leaves_the_dvns_alone():
    alg = make_dsacd()
    n = alg.networks
    batch = make_batch(0)
    torch.manual_seed(5)
    alg.compute_gradients(batch, 1)  # critic-only step
    critic_only = {q: _grads(getattr(n, q)) for q in ("q1", "q2")}
    assert all(g is None for g in _grads(n.policy).values())
    torch.manual_seed(5)
    alg.compute_gradients(batch, 2)  # policy step: same draws for the critic part first
    for q in ("q1", "q2"):  # the actor loss passes through the DVNs but leaves no gradient in them (tolerance:
        # the first call moved the running return statistics a little)
        for k, g in _grads(getattr(n, q)).items():
            assert g is not None and torch.allclose(g, critic_only[q][k], rtol=1e-3, atol=1e-6), (q, k)
    assert all(g is not None and g.abs().sum() > 0 for g in _grads(n.policy).values())
    for target in ("q1_target", "q2_target", "policy_target"):
        assert all(p.grad is None for p in getattr(n, target).parameters()), target
    before = {k: v.clone() for k, v in n.state_dict().items()}
    alg.local_update(batch, 2)
    after = n.state_dict()
    changed = {k for k in before if not torch.equal(before[k], after[k])}
    for prefix in ("q1.", "q2.", "policy.", "q1_target.", "q2_target.", "policy_target."):
        assert any(k.startswith(prefix) for k in changed), prefix


@pytest.mark.parametrize("own", [0, 4])
def test_weighted_denoising_actor_steps_the_policy_and_leaves_the_dvns_alone(own):
    alg = make_dsacd(actor_loss="weighted_denoising", actor_candidates=own, actor_uniform_candidates=6)
    n = alg.networks
    batch = make_batch(0)
    torch.manual_seed(5)
    alg.compute_gradients(batch, 1)  # critic-only step
    critic_only = {q: _grads(getattr(n, q)) for q in ("q1", "q2")}
    torch.manual_seed(5)
    info, _ = alg.compute_gradients(batch, 2)
    for q in ("q1", "q2"):
        for k, g in _grads(getattr(n, q)).items():
            assert g is not None and torch.allclose(g, critic_only[q][k], rtol=1e-3, atol=1e-6), (q, k)
    assert all(g is not None and g.abs().sum() > 0 for g in _grads(n.policy).values())
    assert 1.0 <= info["actor_weight_ess"] <= own + 6 and "loss_actor" in info
    # the weights follow DSAC-D's own Q estimate (a constant one, uniform weights, passed the lines above): with an
    # estimate peaked at one action, a few candidates carry the weight
    n.estimate_q = lambda o, a: -(a - 0.5).square().sum(-1)
    torch.manual_seed(5)
    peaked, _ = alg.compute_gradients(batch, 2)
    assert peaked["actor_weight_ess"] < 0.6 * (own + 6), peaked["actor_weight_ess"]
    with pytest.raises(ValueError, match="a Gaussian policy has its own actor loss"):
        create_alg(**make_kwargs("DSACT", actor_loss="weighted_denoising"))


def test_resume_gives_the_same_losses(tmp_path):
    from gops_dsacd.train import train
    from gops_dsacd.utils.cli import parse_args
    from tests.conftest import pendulum_kwargs
    from tests.test_trainer import _rows

    kw = dict(policy_func_type="DIFFUSION", policy_func_name="DiffusionNet", value_func_type="DIFFUSION",
              value_func_name="DiffusionValueNet", policy_num_steps=3, value_num_steps=3, entropy_num_samples=20,
              delay_alpha_update=7, log_save_interval=1, checkpoint_interval=12, eval_interval=12)
    full = train(pendulum_kwargs("DSACD", str(tmp_path / "full"), max_iteration=24, **kw))
    half = train(pendulum_kwargs("DSACD", str(tmp_path / "half"), max_iteration=12, **kw))
    train(parse_args({}, ["--resume", half["save_folder"], "--max_iteration", "24"]))
    keys = ("loss_critic", "q_mean", "alpha", "z_mean", "z_std")
    want = [[r.get(k) for k in keys] for r in _rows(full["save_folder"])]
    got = [[r.get(k) for k in keys] for r in _rows(half["save_folder"])]
    assert len(got) == 24 and got == want


@pytest.mark.slow
def test_dsacd_learns_pendulum(tmp_path):
    """The settings of example_train/dsac_d/dsac_d_diffusion_pendulum_offserial.py. Measured (seed 0): 2026-12-12,
    -1163 at 0, -404 at 5 000, -98 at 8 000 iterations; 2026-12-20 (evaluations on their own RNG since), -1205 at
    0, -216 at 5 000, -102 at 6 500, -737 and -662 at 7 500 and 8 000; 2026-12-23, 1 thread: -219 at 5 000, -101
    at 7 500 and 8 000; 2 threads: -107 at 6 500, -827 at 7 500, -102 at 8 000; 2 min here. The policy can fall
    back for an evaluation or two late in the run (one seed; docs/results.md), so the check is the best evaluation
    from 5 000 on (-101 to -107 in these runs; a random policy about -1200): it asserted the best of the last three,
    which the 2026-12-20 run passed on its 7 000 evaluation alone."""
    from gops_dsacd.train import train
    from tests.conftest import pendulum_kwargs
    from tests.test_dacer import PENDULUM, _evals

    kw = pendulum_kwargs("DSACD", str(tmp_path / "dsacd"), **{**PENDULUM, "max_iteration": 8000},
                         policy_func_type="DIFFUSION", policy_func_name="DiffusionNet", policy_num_steps=10,
                         policy_hidden_activation="mish", delay_alpha_update=500, value_func_type="DIFFUSION",
                         value_func_name="DiffusionValueNet", value_num_steps=10, value_hidden_activation="mish")
    evals = _evals(train(kw)["save_folder"])  # iterations 0, 500, ..., 8 000
    assert len(evals) == 17 and evals[0] < -900 and max(evals[10:]) > -300, evals


def test_the_target_dvns_clip_window_holds_the_online_one_after_a_target_step():
    """The target DVN's window bounds the bootstrapped z': it must not lag the online window by 1 / tau steps."""
    alg = make_dsacd()
    n = alg.networks
    with torch.no_grad():
        n.q1.target_lo.fill_(-9.0)
        n.q2.target_hi.fill_(8.0)
    target_step = next(i for i in range(1, 10) if alg.is_target_step(i))
    alg.local_update(make_batch(0), target_step)
    for q in ("q1", "q2"):  # compared in reward units: the two DVNs' statistics differ after an update
        online, target = getattr(n, q), getattr(n, q + "_target")
        lo_t, hi_t = target.denormalise(target.target_lo).item(), target.denormalise(target.target_hi).item()
        lo_o, hi_o = online.denormalise(online.target_lo).item(), online.denormalise(online.target_hi).item()
        assert lo_t <= lo_o + 1e-4 and hi_t >= hi_o - 1e-4
    assert n.q1.denormalise(n.q1.target_lo).item() < n.q1.denormalise(torch.tensor(-8.5)).item()


@pytest.mark.parametrize("auto_alpha", [True, False])
def test_the_constant_entropy_term_enters_the_target_from_the_first_update(auto_alpha):
    """target_entropy_term="constant" adds gamma (1 - d) alpha H_hat to z0, with a fixed alpha too (its estimate
    ran only where alpha learned, so the bonus stayed 0) and at update 0 (it was estimated after the target)."""
    logs = {}
    for term in ("none", "constant"):
        alg = make_dsacd(seed=3, target_entropy_term=term, auto_alpha=auto_alpha)
        torch.manual_seed(5)
        logs[term] = alg.local_update(make_batch(0), 0)
        assert (float(alg.networks.last_entropy) != 0.0) == (term == "constant" or auto_alpha)
    assert logs["constant"]["target_q_mean"] != pytest.approx(logs["none"]["target_q_mean"], abs=1e-6)


def test_the_constant_entropy_term_is_there_before_policy_update_start_and_feeds_the_statistics():
    """With policy_update_start > 0 the bonus stayed 0 until alpha's first step, then jumped in; and the reward-fed
    return statistics left it out, so the normalised targets sat gamma alpha H / spread(r) off centre."""
    alg = make_dsacd(seed=3, target_entropy_term="constant", policy_update_start=3)
    torch.manual_seed(5)
    alg.local_update(make_batch(0), 0)
    n = alg.networks
    h = float(n.last_entropy)
    assert h != 0.0 and float(n.log_alpha) == pytest.approx(math.log(3.0))  # estimated, alpha not stepped
    batch = make_batch(0)
    alpha = float(n.log_alpha.exp())
    bonus = alg.gamma * (1.0 - batch["done"]) * alpha * h
    expected = alg.reward_scale_targets(batch["rew"] + bonus, batch["done"])
    assert float(n.q1.z_mean) == pytest.approx(float(expected.mean()), rel=1e-5)  # the first batch sets them


def test_the_online_clip_window_reaches_the_target_dvn_in_reward_units():
    """With averaged target statistics the two DVNs normalise differently: the window carried into the target must
    cover the online window's returns (a raw copy of the normalised bounds cut low bootstrapped z' off)."""
    alg = make_dsacd(value_target_statistics="average")
    n = alg.networks
    with torch.no_grad():
        for net, (mean, std) in ((n.q1, (0.0, 1.0)), (n.q1_target, (2.0, 0.5))):
            net.z_mean.fill_(mean)
            net.z_std.fill_(std)
            net.z_count.fill_(10)
        n.q1.target_lo.fill_(-9.0)  # -9 returns online
        n.q1_target.target_lo.fill_(0.0)
    alg.after_step(next(i for i in range(1, 10) if alg.is_target_step(i)))
    reward_units = n.q1_target.denormalise(n.q1_target.target_lo)
    assert reward_units.item() <= n.q1.denormalise(n.q1.target_lo).item() + 1e-4


def test_spread_calibration_moves_the_gain_and_scales_the_bootstrapped_samples():
    """value_spread_calibration: each update measures both DVNs' spread against z0; the target DVNs' gain (their
    averaged buffers) scales the z' that enters the next targets."""
    a = make_dsacd(value_spread_calibration=True, value_spread_calibration_rows=8)
    q1 = a.networks.q1
    for it in range(3):
        info = a.local_update(make_batch(it), it)
    assert q1.spread_target_var.item() != 1.0 and q1.spread_chain_var.item() != 1.0
    assert info["value_spread_gain"] == pytest.approx(q1.spread_gain().item())
    target = a.networks.q1_target
    assert target.spread_target_var.item() != 1.0  # averaged toward the online buffers at the target steps
    obs, act = torch.randn(5, 3), torch.rand(5, 2) * 2 - 1
    noise = torch.randn(4, 5, 1)
    with torch.no_grad():
        target.spread_target_var.fill_(4.0)
        target.spread_chain_var.fill_(1.0)
        centre = target.mean_q(obs, act)
        cond = torch.cat((obs, act), -1)
        raw = target.chain_to_reward(target._chain_x(cond, noise=noise), cond)
        assert torch.allclose(target.sample(obs, act, noise=noise), centre + 2.0 * (raw - centre), atol=1e-5)
    plain = make_dsacd()
    plain.local_update(make_batch(0), 0)
    assert plain.networks.q1.spread_target_var.item() == 1.0  # off by default: nothing measured


def test_a_batch_of_one_row_trains_without_a_nan_diagnostic():
    """z0.std() of one row is NaN, and the trainer's guard stopped the run at iteration 0 over that logged value."""
    alg = make_dsacd()
    batch = make_batch(0, n=1)
    for it in range(3):
        info = alg.local_update(batch, it)
        assert all(math.isfinite(v) for v in info.values()), info


def test_a_fixed_normalisation_far_from_the_returns_is_named_once():
    """A fixed shift and scale set for other returns (another reward_scale): the targets lay hundreds of scales out
    and nothing said so."""
    far = make_dsacd(value_norm_mode="fixed", value_norm_shift=0.0, value_norm_scale=0.002)
    batch = make_batch(0)
    with pytest.warns(RuntimeWarning, match=r"value_norm_mode='fixed' \(value_norm_shift=0, value_norm_scale=0.002\) "
                                            r"puts training targets \d+ scales from the shift"):
        with warnings.catch_warnings():
            warnings.simplefilter("error", RuntimeWarning)
            far.local_update(batch, 1)  # not a checked iteration
        far.local_update(batch, 1000)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        far.local_update(batch, 2000)  # once only
        near = make_dsacd(value_norm_mode="fixed", value_norm_shift=0.0, value_norm_scale=2.0)
        residual = make_dsacd(value_norm_mode="fixed", value_norm_shift=0.0, value_norm_scale=0.002,
                              value_chain_target="residual")  # its envelope is of residuals, not of returns
        for it in (0, 1000):
            near.local_update(batch, it)
            residual.local_update(batch, it)


def _stub_target_dvns(alg, mean1, mean2, sample1: float, sample2: float) -> None:
    """Target DVNs with given mean estimates per row and constant samples (which net was sampled reads off z')."""
    n = alg.networks
    n.q1_target.mean_q = lambda o, a: mean1[: o.shape[0]].clone()
    n.q2_target.mean_q = lambda o, a: mean2[: o.shape[0]].clone()
    n.q1_target.sample = lambda o, a, noise=None: torch.full((o.shape[0],), sample1)
    n.q2_target.sample = lambda o, a, noise=None: torch.full((o.shape[0],), sample2)


def test_target_takes_the_sample_of_the_lower_mean_net_and_done_stops_the_bootstrap():
    """compute_target's values had no test: taking the higher mean's net, a discount that ignored done, or no clip
    of the bounded target all passed the suite."""
    from tests.test_algorithms import make_batch

    alg = make_dsacd()
    b = make_batch(0, n=16)
    mean1 = torch.full((16,), 1.0)
    mean2 = torch.where(torch.arange(16) % 2 == 0, torch.tensor(2.0), torch.tensor(0.5))  # net 1 lower on even rows
    _stub_target_dvns(alg, mean1, mean2, 10.0, 20.0)
    alpha = torch.tensor(0.3)
    done = torch.zeros(16)
    done[:4] = 1.0
    z0, y_mean, _ = alg.compute_target(b["obs"], b["act"], b["rew"], b["obs2"], done, alpha)
    even = torch.arange(16) % 2 == 0
    z_next, m_next = torch.where(even, 10.0, 20.0), torch.where(even, 1.0, 0.5)
    assert torch.allclose(z0, b["rew"] + 0.99 * (1 - done) * z_next)
    assert torch.allclose(y_mean, b["rew"] + 0.99 * (1 - done) * m_next)
    assert torch.equal(z0[:4], b["rew"][:4]) and torch.equal(y_mean[:4], b["rew"][:4])  # no bootstrap at a terminal
    # the "constant" entropy term: alpha times the last estimate inside the discount
    alg.target_entropy_term = "constant"
    z0_h, y_h, _ = alg.compute_target(b["obs"], b["act"], b["rew"], b["obs2"], done, alpha, torch.tensor(-1.5))
    assert torch.allclose(z0_h, z0 + 0.99 * (1 - done) * 0.3 * -1.5)
    assert torch.allclose(y_h, y_mean + 0.99 * (1 - done) * 0.3 * -1.5)
    # min_shared_noise: the element-wise min of both nets' samples and of their means
    alg.target_entropy_term, alg.target_selection = "dropped", "min_shared_noise"
    z0_m, y_m, _ = alg.compute_target(b["obs"], b["act"], b["rew"], b["obs2"], done, alpha)
    assert torch.allclose(z0_m, b["rew"] + 0.99 * (1 - done) * 10.0)
    assert torch.allclose(y_m, b["rew"] + 0.99 * (1 - done) * torch.minimum(mean1, mean2))


def test_bounded_target_clips_to_three_spreads_around_the_online_estimate():
    from tests.test_algorithms import make_batch

    alg = make_dsacd(bounded_target=True, tau_b=0.01)
    b = make_batch(1, n=16)
    _stub_target_dvns(alg, torch.full((16,), 1.0), torch.full((16,), 2.0), 10.0, 20.0)  # |z' - mean'| = 9
    alg.networks.estimate_q = lambda o, a: torch.zeros(o.shape[0])
    alg.networks.spread_ema.fill_(0.1)
    done = torch.zeros(16)
    z0, _, spread = alg.compute_target(b["obs"], b["act"], b["rew"], b["obs2"], done, torch.tensor(0.2))
    want_spread = 0.99 * 0.1 + 0.01 * 9.0 * math.sqrt(math.pi / 2)
    assert spread.item() == pytest.approx(want_spread, rel=1e-5)
    unclipped = b["rew"] + 0.99 * 10.0  # 8 to 12: far past 3 spreads (0.6) from the estimate 0
    assert torch.allclose(z0, torch.clamp(unclipped, -3 * want_spread, 3 * want_spread))
    assert (z0.abs() < unclipped.abs()).all()
