"""The Ray trainers (off_async_trainer, off_sync_trainer) on a local 2-CPU Ray cluster, short budgets.

Actors start in fresh processes (a few seconds each on 2 cores), so the runs here are few and small.
"""
from __future__ import annotations

import copy
import csv
import json
import math
import os
import re
import signal
import threading
import sys
import time
import warnings

import numpy as np
import pytest
import torch

from gops_dsacd.create_pkg.create_alg import create_alg
from gops_dsacd.create_pkg.create_env import create_env
from gops_dsacd.trainer.checkpoint import load_checkpoint
from gops_dsacd.trainer.ray_actors import (BufferActorLostError, LearnerWorker, average_updates, pack_state,
                                           unpack_update)
from gops_dsacd.train import train
from gops_dsacd.utils.cli import parse_args
from gops_dsacd.utils.config import RAY_DEFAULTS, ConfigError, validate_config
from gops_dsacd.utils.init_args import init_args
from tests.conftest import pendulum_kwargs

ray = pytest.importorskip("ray")


@pytest.fixture(scope="module")
def cluster():
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)  # never a running cluster
    yield
    ray.shutdown()


def ray_kwargs(algorithm: str, folder: str, trainer: str = "off_async_trainer", **over) -> dict:
    """pendulum_kwargs with actors that fit two CPUs."""
    kw = dict(trainer=trainer, num_samplers=1, sampler_num_cpus=0.5)
    if over.get("num_algs", 1) > 1:  # read only then (a warning names it otherwise)
        kw["learner_num_cpus"] = 0.5
    kw.update(over)
    return pendulum_kwargs(algorithm, folder, **kw)


# small diffusion networks (DSAC-D's policy and value networks; DACER takes the policy part)
DIFFUSION = dict(policy_func_type="DIFFUSION", policy_func_name="DiffusionNet", policy_hidden_activation="mish",
                 policy_num_steps=4, value_func_type="DIFFUSION", value_func_name="DiffusionValueNet",
                 value_hidden_activation="mish", value_num_steps=4, entropy_num_samples=30, delay_alpha_update=3)


def rows(folder: str, name: str = "train_log.csv") -> list[dict[str, str]]:
    with open(os.path.join(folder, name)) as f:
        return list(csv.DictReader(f))


# ---------------------------------------------------------------- without a cluster
def test_missing_ray_names_the_trainer_and_the_extra(monkeypatch, small_kwargs):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray now raises ImportError
    with pytest.raises(ImportError, match=r"off_async_trainer.*pip install -e \"\.\[ray\]\""):
        train(small_kwargs("SAC", trainer="off_async_trainer"))


def test_ray_keys_that_change_nothing_are_named(monkeypatch):
    """learner_num_cpus with one learner, and address / ray_num_cpus with Ray already running, were taken silently."""
    from gops_dsacd.train import UnreadKeyWarning, warn_unread_keys
    from gops_dsacd.trainer import ray_support

    args = {"algorithm": "SAC", "trainer": "off_sync_trainer", "num_algs": 1}
    with pytest.warns(UnreadKeyWarning, match="learner_num_cpus is read with num_algs > 1 only"):
        warn_unread_keys(["learner_num_cpus"], object(), args)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warn_unread_keys(["learner_num_cpus"], object(), {**args, "num_algs": 2})
    monkeypatch.setattr(ray_support.ray, "is_initialized", lambda: True)
    with pytest.warns(UserWarning, match="already initialised in this process: ray_num_cpus=4 not used"):
        assert ray_support.init_ray({**RAY_DEFAULTS, "ray_num_cpus": 4}) is False


def test_ray_keys_are_validated():
    with pytest.raises(ConfigError, match="num_buffers=2 is larger than num_samplers=1"):
        validate_config({"trainer": "off_async_trainer", "num_samplers": 1, "num_buffers": 2})
    with pytest.raises(ConfigError, match="num_samplers=3 is not a multiple of num_buffers=2"):
        validate_config({"trainer": "off_sync_trainer", "num_samplers": 3, "num_buffers": 2})
    with pytest.raises(ConfigError, match="replay_batch_size=30 is not a multiple of num_algs=4"):
        validate_config({"trainer": "off_sync_trainer", "num_algs": 4, "replay_batch_size": 30})
    validate_config({"trainer": "off_async_trainer", "num_algs": 4, "replay_batch_size": 30})  # async: whole batches
    # a replay batch comes from one buffer: 256 rows drawn from a buffer of 150 ran without a word (Ray-user review)
    split = {"trainer": "off_async_trainer", "num_samplers": 2, "num_buffers": 2, "buffer_warm_size": 300,
             "buffer_max_size": 300}
    with pytest.raises(ConfigError, match=r"replay_batch_size=256 is larger than each buffer's share of the warm-up, "
                                          r"buffer_warm_size / num_buffers = 300 / 2 = 150"):
        validate_config({**split, "replay_batch_size": 256})
    validate_config({**split, "replay_batch_size": 150})
    # off_sync_trainer: each of num_algs learners draws replay_batch_size / num_algs rows from one buffer (diff review)
    sync = {**split, "trainer": "off_sync_trainer", "num_algs": 2}
    validate_config({**sync, "replay_batch_size": 256})
    with pytest.raises(ConfigError, match=r"replay_batch_size / num_algs = 400 / 2 = 200 \(the rows each learner "
                                          r"draws\) is larger than each buffer's share"):
        validate_config({**sync, "replay_batch_size": 400})
    validate_config({**split, "num_buffers": 1, "replay_batch_size": 256})
    with pytest.raises(ConfigError, match="'num_samplers' has value 0"):
        validate_config({"num_samplers": 0})
    with pytest.raises(ConfigError, match="'sampler_num_cpus' has value -1"):
        validate_config({"sampler_num_cpus": -1})
    assert validate_config({"address": "auto", "sampler_sync_interval": 5})["address"] == "auto"
    assert parse_args({"algorithm": "SAC", "env_id": "gym_pendulum"}, ["--num_algs", "2", "--address", "none"]) \
        == {"algorithm": "SAC", "env_id": "gym_pendulum", "num_algs": 2, "address": None}


def _args(algorithm: str, folder: str, **over) -> dict:
    """The kwargs after init_args (derived env sizes), as the trainers' actors receive them."""
    kw = pendulum_kwargs(algorithm, folder, **over)
    env = create_env(**kw)
    args = init_args(env, **kw)
    env.close()
    return args


def _batch(n: int, obs_dim: int = 3, act_dim: int = 1, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {"obs": torch.randn(n, obs_dim, generator=g), "act": torch.rand(n, act_dim, generator=g) * 2 - 1,
            "rew": torch.randn(n, generator=g), "obs2": torch.randn(n, obs_dim, generator=g),
            "done": (torch.rand(n, generator=g) < 0.1).float()}


def _halves(batch: dict[str, torch.Tensor]) -> list[dict[str, torch.Tensor]]:
    n = len(batch["obs"]) // 2
    return [{k: v[:n] for k, v in batch.items()}, {k: v[n:] for k, v in batch.items()}]


def assert_same_algorithm_state(a, b) -> None:
    sa, sb = a.networks.state_dict(), b.networks.state_dict()
    for k in sa:
        torch.testing.assert_close(sa[k], sb[k], rtol=1e-5, atol=1e-6, msg=lambda m: f"{k}: {m}")
    for name, opt in a.networks.optimizers.items():
        for pa, pb in zip(opt.state.values(), b.networks.optimizers[name].state.values()):
            for key in pa:
                torch.testing.assert_close(pa[key], pb[key], rtol=1e-5, atol=1e-7)


def test_averaged_learner_gradients_equal_one_update_on_the_concatenated_batch_sac(monkeypatch, tmp_path):
    """SAC's losses are batch means, so the mean of two learners' gradients on the halves is the gradient on the
    whole batch. Its reparameterised noise is made a function of the row (else the halves draw other noise)."""
    from gops_dsacd.utils.act_distribution import TanhGaussDistribution

    def row_noise_rsample(self):
        return self.from_noise(torch.sin(37.0 * self.mean.detach() + 3.0 * self.std.detach()))

    def row_noise_sample(self):
        with torch.no_grad():
            return row_noise_rsample(self)

    monkeypatch.setattr(TanhGaussDistribution, "rsample", row_noise_rsample)  # the actor loss
    monkeypatch.setattr(TanhGaussDistribution, "sample", row_noise_sample)  # the TD target
    args = _args("SAC", str(tmp_path / "args"))
    central = create_alg(**args)
    reference = copy.deepcopy(central)
    learners = [LearnerWorker(args, j) for j in range(2)]
    for it, seed in ((0, 1), (1, 2), (2, 3)):
        batch = _batch(64, seed=seed)
        weights = pack_state(central.networks)
        results = [w.compute(weights, d, it) for w, d in zip(learners, _halves(batch))]
        info, update = average_updates([(i, unpack_update(u)) for i, u in results])
        central.remote_update(update)
        ref_info = reference.local_update(batch, it)
        assert math.isclose(info["loss_critic"], ref_info["loss_critic"], rel_tol=1e-5)
        assert_same_algorithm_state(central, reference)


def test_averaged_dsac_d_learners_store_the_root_of_the_merged_return_variance(tmp_path):
    """Two DSAC-D learners on the halves of a batch whose rewards differ between the halves: the merged z_std is
    the root of the merged z_var (not the mean of the learners' stds, 84 against 89 before the fix); one learner's
    pair is kept bit for bit, as a local update stores it."""
    diffusion = dict(policy_func_type="DIFFUSION", policy_func_name="DiffusionNet", policy_num_steps=3,
                     value_func_type="DIFFUSION", value_func_name="DiffusionValueNet", value_num_steps=3,
                     entropy_num_samples=20, policy_hidden_sizes=[16], value_hidden_sizes=[16])
    args = _args("DSACD", str(tmp_path / "args"), **diffusion)
    batch = _batch(64, seed=4)
    batch["rew"][32:] *= 5.0
    central, single = create_alg(**args), create_alg(**args)
    learners = [LearnerWorker(args, j) for j in range(2)]
    weights = pack_state(central.networks)
    results = [w.compute(weights, d, 0) for w, d in zip(learners, _halves(batch))]
    central.remote_update(average_updates([(i, unpack_update(u)) for i, u in results], central.STAT_RULES)[1])
    info, one = LearnerWorker(args, 0).compute(pack_state(single.networks), batch, 0)
    one = unpack_update(one)
    single.remote_update(one)
    for q in ("q1", "q2"):
        net = central.networks.get_submodule(q)
        assert net.z_std.item() == pytest.approx(net.z_var.sqrt().item(), rel=1e-6)
        assert abs(results[0][1]["stats"][f"{q}.z_std"] - results[1][1]["stats"][f"{q}.z_std"]) > 1.0
        assert torch.equal(single.networks.get_submodule(q).z_std, one["stats"][f"{q}.z_std"])


# ---------------------------------------------------------------- on a local 2-CPU cluster
def test_sync_two_learners_equal_one_learner_on_the_concatenated_batch(cluster, tmp_path):
    """Learner actors (the sync trainer's update path): TD3 without target noise has no random draw, so two actors
    on the halves, averaged, give one local update on the whole batch, at a critic-only and a policy iteration."""
    from gops_dsacd.trainer.ray_actors import registry_snapshot
    from gops_dsacd.trainer.ray_support import LearnerGroup

    args = _args("TD3", str(tmp_path / "args"), target_noise_std=0.0)
    group = LearnerGroup(args, {**RAY_DEFAULTS, "num_algs": 2, "learner_num_cpus": 0.5}, registry_snapshot(args))
    try:
        central = create_alg(**args)
        reference = copy.deepcopy(central)
        for it in (0, 1, 2):
            batch = _batch(64, seed=10 + it)
            info = group.sync_update(central, _halves(batch), it)
            ref_info = reference.local_update(batch, it)
            assert math.isclose(info["loss_critic"], ref_info["loss_critic"], rel_tol=1e-5)
            assert_same_algorithm_state(central, reference)
    finally:
        group.close()


def test_actors_the_cluster_cannot_place_stop_the_run(cluster):
    from gops_dsacd.trainer.ray_support import wait_ready

    class Huge:
        pass

    actor = ray.remote(num_cpus=64)(Huge).remote()  # more CPUs than the 2-CPU cluster has: never placed
    try:
        with pytest.raises(RuntimeError, match="1 of 1 actors did not start within 1 s.*sampler_num_cpus"):
            wait_ready([actor], timeout_s=1)
    finally:
        ray.kill(actor)


@pytest.mark.slow  # 50 to 75 s here; the other async-trainer checks stay in the default suite
def test_async_dsact_improves_past_random_and_survives_a_killed_sampler(cluster, tmp_path, monkeypatch):
    """Two samplers of 10 env steps every 10 iterations (2 env steps per update) on Pendulum, where random policies
    score about -1200 to -1500; sampler 0 is killed at iteration 300 (Ray restarts it) and training goes on. Policy
    and targets step every update with tau 0.02 (DSAC-T's defaults, delay 2 and tau 0.005, need about twice the
    budget): the run learns by about 1500 iterations. The results folder is the serial trainer's."""
    from gops_dsacd.trainer.off_async_trainer import OffAsyncTrainer

    original = OffAsyncTrainer._finish_iteration
    killed = []

    def kill_sampler_at_300(self, info, start):
        if self.iteration == 300 and not killed:
            ray.kill(self.samplers.actors[0], no_restart=False)  # a crash: Ray restarts it (max_restarts)
            killed.append(self.iteration)
        return original(self, info, start)

    monkeypatch.setattr(OffAsyncTrainer, "_finish_iteration", kill_sampler_at_300)
    kw = ray_kwargs("DSACT", str(tmp_path / "dsact"), num_samplers=2, value_hidden_sizes=[64, 64],
                    policy_hidden_sizes=[64, 64], max_iteration=2000, buffer_warm_size=500, replay_batch_size=128,
                    sample_batch_size=10, vector_env_num=1, sample_interval=10, sampler_sync_interval=10,
                    delay_update=1, tau=0.02, eval_interval=250, num_eval_episode=2, log_save_interval=250,
                    apprfunc_save_interval=1000, reward_scale=0.1)
    with pytest.warns(UserWarning, match="sampler actor 0 died"):
        out = train(kw)
    folder = out["save_folder"]
    assert killed == [300] and out["iteration"] == 2000
    log = rows(folder)
    assert float(log[0]["sampler_restarts"]) == 0 and float(log[-1]["sampler_restarts"]) >= 1
    assert 0.15 <= float(log[-1]["batches_per_iteration"]) <= 0.25  # the schedule: 2 batches per 10 iterations
    cfg = json.load(open(os.path.join(folder, "config.json")))
    assert cfg["trainer"] == "off_async_trainer" and cfg["num_samplers"] == 2
    files = os.listdir(os.path.join(folder, "apprfunc"))
    assert {"apprfunc_1000.pkl", "apprfunc_2000.pkl"} <= set(files) and any(f.endswith("_opt.pkl") for f in files)
    assert any(f.startswith("events.out.tfevents") for f in os.listdir(folder))
    assert os.path.isfile(os.path.join(folder, "learning_curve.png"))
    state = load_checkpoint(folder)
    assert state["iteration"] == 2000 and state["trainer"] == "off_async_trainer"
    assert len(state["sampler"]["samplers"]) == 2 and len(state["buffer"]["buffers"]) == 1
    evals = rows(folder, "evaluation.csv")
    assert [int(float(r["iteration"])) for r in evals] == list(range(0, 2001, 250))
    returns = [float(r["TAR"]) for r in evals]
    assert returns[0] < -900 and max(returns[-3:]) > -600, returns


# (25, 20): a loss between checkpoints; (19, 10): a loss while a checkpoint is gathered, the harder case
@pytest.mark.parametrize("kill_at, kept", [(25, 20), (19, 10)])
def test_lost_buffer_stops_cleanly_and_keeps_the_last_checkpoint(cluster, tmp_path, monkeypatch, kill_at, kept):
    # kill_at 19: the buffer is lost while the checkpoint of iteration 20 is being gathered; the one of 10 stays
    from gops_dsacd.trainer.off_async_trainer import OffAsyncTrainer

    original = OffAsyncTrainer._finish_iteration

    def kill_buffer(self, info, start):
        if self.iteration == kill_at:
            ray.kill(self.buffers.actors[0])
        return original(self, info, start)

    monkeypatch.setattr(OffAsyncTrainer, "_finish_iteration", kill_buffer)
    kw = ray_kwargs("SAC", str(tmp_path / "lost"), checkpoint_interval=10 if kill_at == 19 else 20)
    with pytest.raises(BufferActorLostError, match=r"replay-buffer actor 0 was lost.*last checkpoint is kept at "
                                                   rf".*checkpoint\.pt \(iteration {kept}\)") as lost:
        train(kw)
    state = load_checkpoint(kw["save_folder"])
    assert state["iteration"] == kept and state["buffer"]["buffers"][0]["size"] > 0
    # the driver's networks of the iteration the loss stopped are kept too (up to checkpoint_interval iterations)
    stopped = int(re.search(r"at iteration (\d+);", str(lost.value)).group(1))
    assert stopped > kept and f"the networks of iteration {stopped} are saved as apprfunc/apprfunc_{stopped}.pkl" \
        in str(lost.value)
    saved = torch.load(os.path.join(kw["save_folder"], "apprfunc", f"apprfunc_{stopped}.pkl"))
    assert all(torch.isfinite(v).all() for v in saved.values() if v.is_floating_point())
    assert "a resume continues from the checkpoint" in str(lost.value)


def test_a_buffer_lost_before_the_first_checkpoint_says_there_is_nothing_to_resume(cluster, tmp_path, monkeypatch):
    """It said 'no checkpoint was written yet; ... a resume continues from the checkpoint' (Ray-user review)."""
    from gops_dsacd.trainer.off_async_trainer import OffAsyncTrainer

    original = OffAsyncTrainer._finish_iteration

    def kill_buffer(self, info, start):
        if self.iteration == 5:
            ray.kill(self.buffers.actors[0])
        return original(self, info, start)

    monkeypatch.setattr(OffAsyncTrainer, "_finish_iteration", kill_buffer)
    kw = ray_kwargs("SAC", str(tmp_path / "lost_early"), checkpoint_interval=1000)
    with pytest.raises(BufferActorLostError, match=r"no checkpoint was written yet; the networks of iteration \d+ "
                                                   r"are saved as .*there is no checkpoint to resume: a new run can "
                                                   r"start from them with ini_network_dir=") as lost:
        train(kw)
    assert "a resume continues" not in str(lost.value)


def test_nan_stop_leaves_a_checkpoint_that_resumes(cluster, tmp_path, monkeypatch):
    # the samplers' policy copy is published before the iteration's NaN check: the good state keeps its own
    from gops_dsacd.algorithm.sac import SAC
    from gops_dsacd.trainer.off_serial_trainer import NonFiniteError

    original = SAC.local_update

    def diverge_at_9(self, data, iteration):
        info = original(self, data, iteration)
        if iteration == 9:
            with torch.no_grad():
                next(self.networks.policy.parameters()).fill_(float("nan"))
        return info

    monkeypatch.setattr(SAC, "local_update", diverge_at_9)
    kw = ray_kwargs("SAC", str(tmp_path / "nan"), sampler_sync_interval=10, log_save_interval=5, max_iteration=20)
    with pytest.raises(NonFiniteError, match=r"last good state \(iteration 5\) saved"):
        train(kw)
    state = load_checkpoint(kw["save_folder"])
    assert state["iteration"] == 5
    assert all(bool(torch.isfinite(torch.as_tensor(v)).all()) for v in state["sampler_weights"].values())
    monkeypatch.setattr(SAC, "local_update", original)
    assert train(parse_args({}, ["--resume", kw["save_folder"]]))["iteration"] == 20


def test_ctrl_c_saves_and_the_run_resumes(cluster, tmp_path, monkeypatch, capsys):
    """Also during an evaluation in the evaluator actor: it stops before its next episode (it ran to the end, past a
    scheduler's grace period for a long one), and the resumed run evaluates those networks first."""
    from gops_dsacd.algorithm.sac import SAC

    original = SAC.local_update

    def interrupted(self, data, iteration):
        info = original(self, data, iteration)
        if iteration == 1:  # the evaluation of iteration 0 is still running in the evaluator actor
            os.kill(os.getpid(), signal.SIGINT)  # Ctrl-C: the trainer stops once this iteration is done
        return info

    monkeypatch.setattr(SAC, "local_update", interrupted)
    # with 12 episodes the evaluation had ended before the trainer reached iteration 2 on a faster VM (AVX-512), and
    # no evaluation was stopped: five times as many
    episodes = 60
    kw = ray_kwargs("SAC", str(tmp_path / "ctrl_c"), max_iteration=30, num_eval_episode=episodes)
    with pytest.raises(KeyboardInterrupt):
        train(kw)
    state = load_checkpoint(kw["save_folder"])
    assert state["iteration"] == 2 and state["buffer"]["buffers"][0]["size"] >= 200
    assert state["sampler"]["restarts"] == 0  # the run's sampler_restarts count goes on after a resume
    assert state["stopped_evaluation"]["iteration"] == 0
    stopped = capsys.readouterr()
    assert "evaluation at iteration 0 stopped after" in stopped.out + stopped.err
    log = os.path.join(kw["save_folder"], "evaluation.csv")
    assert not os.path.isfile(log) or rows(kw["save_folder"], "evaluation.csv") == []
    monkeypatch.setattr(SAC, "local_update", original)
    out = train(parse_args({}, ["--resume", kw["save_folder"]]))
    assert out["iteration"] == 30
    assert [int(float(r["iteration"])) for r in rows(kw["save_folder"], "evaluation.csv")] == [0, 20, 30]


def test_a_stop_during_the_final_evaluation_before_any_result_saves_a_checkpoint(cluster, tmp_path, monkeypatch,
                                                                                 capsys):
    """A stop landing in the final (off-schedule) evaluation while the evaluator actor still ran iteration 0's
    raised TypeError on the missing return (the progress bar's TAR) before the checkpoint: the run was lost."""
    from gops_dsacd.trainer.ray_trainer_base import RayTrainerBase

    original = RayTrainerBase._evaluate

    def interrupted(self, start):
        if self.iteration == 3:  # the last iteration: the loop is over when the signal lands
            os.kill(os.getpid(), signal.SIGINT)
        return original(self, start)

    monkeypatch.setattr(RayTrainerBase, "_evaluate", interrupted)
    kw = ray_kwargs("SAC", str(tmp_path / "final"), max_iteration=3, num_eval_episode=60)
    capsys.readouterr()
    with pytest.raises(KeyboardInterrupt):
        train(kw)
    out = capsys.readouterr()
    assert "stopped by Ctrl-C at iteration 3" in out.out + out.err and "finished at" not in out.out
    state = load_checkpoint(kw["save_folder"])  # resumable: test_ctrl_c_saves_and_the_run_resumes runs such a one
    assert state["iteration"] == 3 and state["stopped_evaluation"]["iteration"] == 0


def test_sync_trainer_runs_dsacd_with_two_learners(cluster, tmp_path):  # 15 s here
    """DSAC-D (diffusion policy and diffusion value networks) through the whole sync loop with gradient averaging."""
    kw = ray_kwargs("DSACD", str(tmp_path / "dsacd"), trainer="off_sync_trainer", num_algs=2, max_iteration=20,
                    eval_interval=10, apprfunc_save_interval=10, **DIFFUSION)
    out = train(kw)
    assert out["iteration"] == 20
    log = rows(out["save_folder"])
    assert len(log) == 4 and all(math.isfinite(float(r["loss_critic"])) for r in log)
    assert load_checkpoint(out["save_folder"])["learners"] is not None
    with open(os.path.join(out["save_folder"], "config.json")) as f:  # the Ray defaults are written out too
        config = json.load(f)
    assert {k: config.get(k, "absent") for k in RAY_DEFAULTS} == {**RAY_DEFAULTS, **{
        k: kw[k] for k in RAY_DEFAULTS if k in kw}}


@pytest.mark.slow
def test_sync_trainer_resume_gives_the_same_losses(cluster, tmp_path):
    # sample_interval 2 and a resume at an odd iteration: batches_per_iteration was a mean since the warm-up, which
    # the resume restarted (now one per log window, as the uninterrupted run's)
    common = dict(log_save_interval=1, checkpoint_interval=15, eval_interval=10, num_samplers=2, num_algs=2,
                  sample_interval=2)
    full = train(ray_kwargs("SAC", str(tmp_path / "full"), "off_sync_trainer", max_iteration=30, **common))
    half = train(ray_kwargs("SAC", str(tmp_path / "half"), "off_sync_trainer", max_iteration=15, **common))
    train(parse_args({}, ["--resume", half["save_folder"], "--max_iteration", "30"]))
    keys = ("loss_critic", "q_mean", "alpha", "batches_per_iteration")
    want = [[r.get(k) for k in keys] for r in rows(full["save_folder"])]
    got = [[r.get(k) for k in keys] for r in rows(half["save_folder"])]
    assert len(got) == 30 and got == want


@pytest.mark.slow
@pytest.mark.parametrize("algorithm", ["SAC", "TD3", "DSACT", "DACER", "DSACD"])
@pytest.mark.parametrize("trainer", ["off_async_trainer", "off_sync_trainer"])
def test_every_algorithm_runs_on_both_ray_trainers(cluster, tmp_path, algorithm, trainer):
    small = {"DACER": {k: v for k, v in DIFFUSION.items() if not k.startswith("value_")}, "DSACD": DIFFUSION}
    out = train(ray_kwargs(algorithm, str(tmp_path / algorithm), trainer, num_samplers=2, num_algs=2,
                           max_iteration=20, **small.get(algorithm, {})))
    assert out["iteration"] == 20


@pytest.mark.slow
def test_benchmark_script_writes_its_table(cluster, tmp_path):
    import importlib.util

    from tests.conftest import ROOT

    path = os.path.join(ROOT, "benchmarks", "bench_ray_trainers.py")
    spec = importlib.util.spec_from_file_location("bench_ray", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    out = tmp_path / "bench.md"
    text = bench.main(["--hidden", "16", "--steps", "2", "--iterations", "4", "--skip", "2", "--num-samplers", "2",
                       "--configs", "serial:1,async:1", "--out", str(out)])
    assert out.read_text() == text and "date:" in text and "CPU:" in text
    table = [line for line in text.splitlines() if line.startswith("| serial") or line.startswith("| async")]
    assert len(table) == 2 and "1.00x" in table[0]


def test_actors_draw_their_own_random_streams(tmp_path):
    # the driver seeds its streams with `seed`; sampler 0 and the evaluator used to do the same, so sampler 0's
    # exploration noise repeated the learner's reparameterisation noise
    # (the learners drew from seed + 50 000 + j: another run's driver stream, and past 2**32 - 1 an error)
    from gops_dsacd.trainer.ray_actors import EvaluatorWorker, LearnerWorker, SamplerWorker

    threads = torch.get_num_threads()  # the workers set their process's thread count
    try:
        for seed in (0, 2 ** 32 - 1):
            kw = ray_kwargs("SAC", str(tmp_path / f"seeds{seed}"), num_samplers=2, num_algs=2, seed=seed)
            env = create_env(**kw)
            args = init_args(env, **kw)  # seeds the driver's streams
            env.close()
            draws = {"driver": torch.randn(4)}
            for name, make in (("sampler 0", lambda: SamplerWorker(args, 0)),
                               ("sampler 1", lambda: SamplerWorker(args, 1)),
                               ("evaluator", lambda: EvaluatorWorker(args)),
                               ("learner 0", lambda: LearnerWorker(args, 0)),
                               ("learner 1", lambda: LearnerWorker(args, 1))):
                worker = make()
                draws[name] = torch.randn(4)
                if hasattr(worker, "close"):
                    worker.close()
            names = list(draws)
            for i, a in enumerate(names):
                for b in names[i + 1:]:
                    assert not torch.equal(draws[a], draws[b]), (seed, a, b)
    finally:
        torch.set_num_threads(threads)


def test_a_stopped_evaluation_leaves_the_evaluator_rngs_as_before_it(tmp_path):
    """The evaluator actor's stop: EvaluationStopped, with its RNGs as before, so that the resumed run's evaluation
    of the same networks (a diffusion policy's chains draw noise) comes out as the uninterrupted run's."""
    from gops_dsacd.trainer.checkpoint import rng_states
    from gops_dsacd.trainer.evaluator.evaluator import EvaluationStopped
    from gops_dsacd.trainer.ray_actors import EvaluatorWorker, pack_state

    policy = {k: v for k, v in DIFFUSION.items() if not k.startswith("value_")}
    threads = torch.get_num_threads()
    try:
        kw = ray_kwargs("DACER", str(tmp_path / "eval"), num_eval_episode=2, max_episode_steps=20, **policy)
        env = create_env(**kw)
        args = init_args(env, make_folder=False, **kw)
        env.close()
        from gops_dsacd.create_pkg.create_alg import create_alg
        weights = pack_state(create_alg(**args).networks)
        uninterrupted = EvaluatorWorker(args).evaluate(weights, 20)
        worker = EvaluatorWorker(args)
        before = rng_states()["torch"]

        class StopAfterTheFirstCheck:  # request_stop arriving while the first episode runs
            calls = 0

            def is_set(self):
                self.calls += 1
                return self.calls > 1

        worker._stop = StopAfterTheFirstCheck()
        with pytest.raises(EvaluationStopped, match="evaluation at iteration 20 stopped after"):
            worker.evaluate(weights, 20)
        assert worker._stop.calls == 2 and torch.equal(rng_states()["torch"], before)  # drew chain noise, rewound
        worker._stop = threading.Event()  # the resumed run's actor: no stop requested
        assert worker.evaluate(weights, 20)["TAR"] == uninterrupted["TAR"]
    finally:
        torch.set_num_threads(threads)


def test_the_evaluator_actor_evaluates_as_the_serial_trainer_whatever_came_before(tmp_path):
    """The evaluator actor drew a diffusion policy's chain noise from one running stream: the same networks got
    other returns under Ray than under the serial trainer, and other returns after other evaluations."""
    from gops_dsacd.create_pkg.create_alg import create_alg
    from gops_dsacd.create_pkg.create_evaluator import create_evaluator
    from gops_dsacd.trainer.evaluator.evaluator import run_seeded_evaluation
    from gops_dsacd.trainer.ray_actors import EvaluatorWorker, pack_state

    policy = {k: v for k, v in DIFFUSION.items() if not k.startswith("value_")}
    threads = torch.get_num_threads()
    try:
        kw = ray_kwargs("DACER", str(tmp_path / "eval"), num_eval_episode=2, max_episode_steps=20,
                        eval_deterministic=False, seed=3, **policy)
        env = create_env(**kw)
        args = init_args(env, make_folder=False, **kw)
        env.close()
        networks = create_alg(**args).networks
        serial = run_seeded_evaluation(create_evaluator(**args), networks, 20, args["seed"])
        worker = EvaluatorWorker(args)
        weights = pack_state(networks)
        first = worker.evaluate(weights, 20)
        worker.evaluate(weights, 10)  # another evaluation in between
        again = worker.evaluate(weights, 20)
        assert first["TAR"] == serial["TAR"] == again["TAR"]
        assert worker.evaluate(weights, 21)["TAR"] != first["TAR"]  # the chains draw noise: iterations differ
    finally:
        torch.set_num_threads(threads)


def test_a_resume_into_smaller_buffers_names_the_key_in_the_driver():
    """The buffer actor's own refusal reached the user as 300 characters of Ray's traceback preamble, naming the
    per-actor share instead of the key that was set."""
    from gops_dsacd.trainer.ray_support import RemoteBuffers

    buffers = RemoteBuffers.__new__(RemoteBuffers)  # the check runs before any actor is called
    buffers.actors, buffers.capacity, buffers.buffer_max_size = [None, None], 100, 200
    with pytest.raises(ValueError, match=r"hold 160 transitions \(150 in one of its 2\), more than "
                                         r"buffer_max_size=200 .*num_buffers=2.*allowed: buffer_max_size >= 300"):
        buffers.load_state_dict({"buffers": [{"size": 150}, {"size": 10}]})


def test_a_joined_cluster_short_of_cpus_warns_and_a_local_one_stops(monkeypatch):
    """A joined cluster may grow (autoscaling, machines still joining): the run must wait for it, not stop. It
    stopped, because the check asked whether this call had run ray.init, which joining does too."""
    from gops_dsacd.trainer import ray_support as rs

    monkeypatch.setattr(rs.ray, "cluster_resources", lambda: {"CPU": 2.0})
    cfg = {**RAY_DEFAULTS, "num_samplers": 16}
    with pytest.warns(UserWarning, match="16 CPUs but the Ray cluster has 2; .*actors wait"):
        rs.check_cluster_cpus({**cfg, "address": "auto"})
    for local in (None, "local"):
        with pytest.raises(ConfigError, match="16 CPUs but the Ray cluster has 2"):
            rs.check_cluster_cpus({**cfg, "address": local})
    # the arithmetic shown adds up (the single learner, the driver, reserves nothing) and names num_samplers
    with pytest.raises(ConfigError, match=r"num_samplers \* sampler_num_cpus = 5 \* 1 = 5 CPUs .*lower num_samplers"):
        rs.check_cluster_cpus({**cfg, "num_samplers": 5, "address": None})
    with pytest.raises(ConfigError, match=r"= 1 \* 1 \+ num_algs \* learner_num_cpus = 2 \* 2 = 5 CPUs"):
        rs.check_cluster_cpus({**cfg, "num_samplers": 1, "num_algs": 2, "learner_num_cpus": 2, "address": None})
    with pytest.raises(ConfigError, match=r"ray_num_cpus=4 with address='auto'.*allowed: address None"):
        validate_config({"trainer": "off_async_trainer", "address": "auto", "ray_num_cpus": 4})
    validate_config({"trainer": "off_async_trainer", "address": "local", "ray_num_cpus": 4})


def test_an_address_where_nothing_answers_stops_in_seconds_with_one_line(monkeypatch):
    """--address 127.0.0.1:1 hung for about 14 minutes of Ray's silent retries, then raised a ConnectionError naming
    an address the user never typed; 'auto' without a cluster gave a 12-frame traceback (Ray-user review). So did
    resuming a cluster run whose head was gone: config.json keeps its address."""
    import socket
    import time

    from gops_dsacd.trainer import ray_support as rs

    with socket.socket() as s:  # a port nothing listens on: bound, never listened
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        start = time.monotonic()
        with pytest.raises(ConfigError, match=rf"address='127.0.0.1:{port}': nothing answers there \(connection "
                                              r"refused\); start the head first .* --address local"):
            rs.check_reachable(f"127.0.0.1:{port}")
        assert time.monotonic() - start < rs.CONNECT_TIMEOUT_S
    with socket.socket() as s:  # one that listens passes
        s.bind(("127.0.0.1", 0))
        s.listen()
        rs.check_reachable(f"127.0.0.1:{s.getsockname()[1]}")
    for left_to_ray in ("auto", "ray://127.0.0.1:1", "local", "::1"):  # a bare IPv6 address: split as ':' and '1'
        rs.check_reachable(left_to_ray)
    with pytest.raises(ConfigError, match=r"address='no-such-host.invalid:6379': the host 'no-such-host.invalid' "
                                          r"does not resolve"):  # a typo: not 'start the head first'
        rs.check_reachable("no-such-host.invalid:6379")

    def no_cluster(**kwargs):
        raise ConnectionError("Could not find any running Ray instance.\nmore lines")

    monkeypatch.setattr(rs.ray, "is_initialized", lambda: False)
    monkeypatch.setattr(rs.ray, "init", lambda **kwargs: None)
    with pytest.warns(UserWarning, match=r"ray_num_cpus=64 is more than this machine's \d+ cores"):
        rs.init_ray({**RAY_DEFAULTS, "ray_num_cpus": 64})  # accepted silently on a 2-core machine (review)
    monkeypatch.setattr(rs.ray, "init", no_cluster)
    with pytest.raises(ConfigError, match=r"^address='auto': Ray could not join a cluster there \(Could not find any "
                                          r"running Ray instance.\); start the head first"):
        rs.init_ray({**RAY_DEFAULTS, "address": "auto"})


def test_resume_refuses_another_actor_layout_before_ray_starts(tmp_path):
    from gops_dsacd.utils.cli import check_resume_overrides

    folder = str(tmp_path / "run")
    run = {"trainer": "off_async_trainer", "num_buffers": 1}  # num_samplers left at its default, 2
    for key, value in (("num_samplers", 3), ("num_buffers", 2), ("num_algs", 2)):
        with pytest.raises(ConfigError, match=rf"{key}={value} \(the run has"):
            check_resume_overrides(run, {"resume_from": folder, "save_folder": folder, key: value})
    check_resume_overrides(run, {"resume_from": folder, "save_folder": folder, "num_samplers": 2})


def test_registry_snapshot_ships_only_the_entries_the_run_names():
    """An entry registered in the driver by a module the workers cannot import (a test module, a notebook) must not
    travel unless the run uses it: the whole-registry snapshot broke every actor once a test module had registered
    an env."""
    from gops_dsacd.create_pkg.create_env import ENV_REGISTRY, register
    from gops_dsacd.trainer.ray_actors import registry_snapshot

    register("only_in_this_driver", lambda **kw: None, overwrite=True)
    try:
        snap = registry_snapshot({"algorithm": "DSACT", "env_id": "gym_pendulum", "policy_func_type": "MLP",
                                  "policy_func_name": "StochaPolicy", "value_func_type": "MLP",
                                  "value_func_name": "ActionValueDistri"})
        assert set(snap["env"]) == {"gym_pendulum"} and set(snap["alg"]) == {"DSACT"}
        assert set(snap["apprfunc"]) == {"MLP/StochaPolicy", "MLP/ActionValueDistri"}
        assert "only_in_this_driver" in registry_snapshot()["env"]
    finally:
        ENV_REGISTRY._entries.pop("only_in_this_driver", None)


@pytest.mark.slow  # 34 s here; test_ctrl_c_saves_and_the_run_resumes keeps a Ray resume in the default suite
def test_sync_resume_of_a_diffusion_policy_evaluates_as_the_uninterrupted_run(cluster, tmp_path):
    """The evaluator actor's RNGs are in the checkpoint: a diffusion policy's chains draw from them even when it
    acts deterministically, so without them a resumed run's evaluation returns differed."""
    policy = {k: v for k, v in DIFFUSION.items() if not k.startswith("value_")}
    common = dict(log_save_interval=5, checkpoint_interval=10, eval_interval=5, apprfunc_save_interval=10, **policy)
    full = train(ray_kwargs("DACER", str(tmp_path / "full"), "off_sync_trainer", max_iteration=20, **common))
    want = [(r["iteration"], r["TAR"]) for r in rows(full["save_folder"], "evaluation.csv")]
    assert len(want) == 5
    # stopped on the checkpoint schedule (10), and at an iteration off the evaluation schedule (12: its final
    # evaluation must leave the evaluator's RNGs where the uninterrupted run has them)
    for stop in (10, 12):
        half = train(ray_kwargs("DACER", str(tmp_path / f"half{stop}"), "off_sync_trainer", max_iteration=stop,
                                **common))
        train(parse_args({}, ["--resume", half["save_folder"], "--max_iteration", "20"]))
        got = [(r["iteration"], r["TAR"]) for r in rows(half["save_folder"], "evaluation.csv")]
        assert [w for w in want if int(w[0]) > stop] == [g for g in got if int(g[0]) > stop], stop


def test_averaged_learner_statistics_keep_the_envelope_of_the_concatenated_batch():
    def update(lo, hi, mean):
        return {"x": 1.0}, {"iteration": 3, "grads": {}, "stats": {
            "q1.target_lo": torch.tensor(lo), "q1.target_hi": torch.tensor(hi), "q1.z_mean": torch.tensor(mean)}}

    _, out = average_updates([update(-2.0, 1.0, 0.0), update(-1.0, 3.0, 2.0)], {"target_lo": "min", "target_hi": "max"})
    assert [float(out["stats"][k]) for k in ("q1.target_lo", "q1.target_hi", "q1.z_mean")] == [-2.0, 3.0, 1.0]


def test_a_lost_batch_is_skipped_and_each_sampler_has_its_own_restart_budget(monkeypatch):
    # several machines: a sampler's node can die after its batch is done and before the buffer fetched it
    from ray.exceptions import ObjectLostError, RayActorError

    from gops_dsacd.trainer import ray_support as rs

    buffers = object.__new__(rs.RemoteBuffers)
    buffers.pending, buffers.sizes, buffers.lost_batches = {"add 0": 0, "add 1": 0}, [0], 0

    def get(ref):
        if ref == "add 0":
            raise ObjectLostError("00" * 28, "", "")
        return 7

    monkeypatch.setattr(rs.ray, "get", get)
    with pytest.warns(UserWarning, match="sampler batch for replay-buffer actor 0 was lost"):
        buffers.poll(block=True)
    assert buffers.sizes == [7] and not buffers.pending
    # a lost batch is not a stored one: the async schedule (its samples per update) makes it up
    from gops_dsacd.trainer.off_async_trainer import OffAsyncTrainer
    trainer = object.__new__(OffAsyncTrainer)
    trainer.buffers, trainer._batches, trainer._lost_at_warm_up = buffers, 2, 0
    assert buffers.lost_batches == 1 and trainer._stored_batches() == 1
    samplers = object.__new__(rs.RemoteSamplers)
    samplers.max_restarts, samplers.restarts, samplers.restarts_of = 1, 0, [0, 0]
    samplers.broken_since, samplers.version, samplers.retry_at = [None, None], [0, 0], [0.0, 0.0]
    with pytest.warns(UserWarning):
        for i in (0, 1):  # one restart each: within each sampler's budget of 1
            samplers._failed(i, RayActorError())
            samplers.broken_since[i] = None  # it came back
        with pytest.raises(rs.SamplerActorLostError, match="sampler actor 0 died"):
            samplers._failed(0, RayActorError())


def test_an_actor_outlives_a_sigterm_that_the_driver_handles(cluster):
    """A job-wide SIGTERM killed the replay-buffer actor while the driver finished its iteration to checkpoint
    (BufferActorLostError, no checkpoint): the actors now leave SIGTERM to the driver, which ends them itself."""
    import time

    from gops_dsacd.trainer.ray_actors import BufferWorker

    actor = ray.remote(num_cpus=0)(BufferWorker).remote(
        {"obsv_dim": 3, "action_dim": 1, "buffer_max_size": 10, "seed": 0}, 0)
    pid = ray.get(actor.__ray_call__.remote(lambda self: os.getpid()))
    os.kill(pid, signal.SIGTERM)
    time.sleep(1.0)
    assert ray.get(actor.__ray_call__.remote(lambda self: os.getpid()), timeout=30) == pid
    ray.kill(actor)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:  # ray.kill still ends it
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.2)
    else:
        pytest.fail(f"actor process {pid} still runs 30 s after ray.kill")


def test_a_sampler_restarted_between_batches_is_counted_and_gets_the_weights_again(cluster):
    """Ray restarted a sampler that died while idle; the driver, which thought it held the current weights, sent
    none, and it sampled with its random initial networks until the next publish, its restart not counted."""
    from gops_dsacd.trainer import ray_support
    from gops_dsacd.trainer.ray_actors import registry_snapshot

    kw = pendulum_kwargs("SAC", "/nonexistent")
    env = create_env(**kw)
    args = init_args(env, make_folder=False, **kw)
    env.close()
    samplers = ray_support.RemoteSamplers(args, {**RAY_DEFAULTS, "num_samplers": 1, "sampler_num_cpus": 0.5},
                                          registry_snapshot(args))
    try:
        packed = pack_state(create_alg(**args).networks)
        weights = (0, ray.put(packed))

        def holds_learner_weights() -> bool:
            held = ray.get(samplers.actors[0].__ray_call__.remote(lambda self: pack_state(self.networks)))
            return all(np.array_equal(held[k], packed[k]) for k in packed)

        samplers.launch(0, weights)
        assert len(samplers.wait_until_idle()) == 1 and holds_learner_weights()

        def pid() -> int | None:
            try:
                return ray.get(samplers.actors[0].__ray_call__.remote(lambda self: os.getpid()), timeout=30)
            except ray.exceptions.RayActorError:  # unavailable until Ray has it back
                return None

        before = pid()
        ray.kill(samplers.actors[0], no_restart=False)  # dies between two batches; Ray restarts it
        for _ in range(240):
            if pid() not in (None, before):  # the restarted process answers: the next batch goes to it
                break
            time.sleep(0.5)
        delivered = []
        with pytest.warns(UserWarning, match="sampler actor 0 died"):
            for _ in range(200):  # the relaunch waits out the restart back-off
                for i in samplers.idle():
                    samplers.launch(i, weights)
                delivered += samplers.collect(timeout=1.0)
                if delivered:
                    break
                if not samplers.num_in_flight:
                    time.sleep(0.1)
        assert len(delivered) == 1 and samplers.restarts == 1 and holds_learner_weights()
    finally:
        samplers.close()


def test_an_evaluator_that_cannot_restart_is_reported_lost_at_once(cluster, monkeypatch):
    """With sampler_max_restarts=0 a dead evaluator was called again for RESTART_TIMEOUT_S (2 minutes)."""
    import types

    from gops_dsacd.trainer import ray_support
    from gops_dsacd.trainer.ray_actors import ActorLostError, registry_snapshot

    kw = pendulum_kwargs("SAC", "/nonexistent")
    env = create_env(**kw)
    args = init_args(env, make_folder=False, **kw)
    env.close()
    evaluator = ray_support.RemoteEvaluator(args, {**RAY_DEFAULTS, "sampler_max_restarts": 0},
                                            registry_snapshot(args))
    try:
        ray_support.wait_ready([evaluator.actor])
        ray.kill(evaluator.actor, no_restart=True)
        waits = []  # the retry loop's back-off sleeps: none for an actor that Ray does not restart
        monkeypatch.setattr(ray_support, "time", types.SimpleNamespace(monotonic=time.monotonic,
                                                                       sleep=lambda s: waits.append(s)))
        from gops_dsacd.create_pkg.create_alg import create_alg
        from gops_dsacd.trainer.ray_actors import pack_state
        job = evaluator.submit(ray.put(pack_state(create_alg(**args).networks)), 0)
        with pytest.raises(ActorLostError, match="the evaluator actor is unreachable"):
            evaluator.result(job, block=True)
        assert waits == []
    finally:
        evaluator.close()


def test_an_actor_process_imports_the_run_s_plugins(tmp_path, monkeypatch):
    """The registry snapshot ships only the names the kwargs hold: a plugin algorithm's own default network was
    unknown in the actors (UnknownNameError 'MLP/...'), whose processes did not import the run's plugins."""
    from gops_dsacd.create_pkg.create_apprfunc import APPRFUNC_REGISTRY
    from gops_dsacd.trainer.ray_actors import _setup_process

    (tmp_path / "plugin_net_for_actors_xyz.py").write_text(
        "from gops_dsacd.create_pkg.create_apprfunc import register\n"
        "register('MLP', 'PluginNetForActorsXyz', 'gops_dsacd.apprfunc.mlp:ActionValue', overwrite=True)\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    threads, sigterm = torch.get_num_threads(), signal.getsignal(signal.SIGTERM)
    try:
        _setup_process(None, threads, ["plugin_net_for_actors_xyz"])  # as a fresh actor process does
        assert "MLP/PluginNetForActorsXyz" in APPRFUNC_REGISTRY
    finally:
        APPRFUNC_REGISTRY._entries.pop("MLP/PluginNetForActorsXyz", None)
        sys.modules.pop("plugin_net_for_actors_xyz", None)
        signal.signal(signal.SIGTERM, sigterm)  # _setup_process leaves SIGTERM to an actor's driver


def test_a_buffer_actor_refuses_a_non_finite_batch_and_the_run_stops_with_its_checkpoint_named(cluster,
                                                                                               monkeypatch):
    """The buffer actors stored NaN transitions, and every later checkpoint held them (a resume diverged again
    where one was drawn). They refuse them now; the driver stops the run naming the checkpoint it keeps."""
    from gops_dsacd.trainer import ray_support as rs
    from gops_dsacd.trainer.buffer.replay_buffer import NonFiniteTransitionError
    from gops_dsacd.trainer.off_async_trainer import OffAsyncTrainer
    from gops_dsacd.trainer.off_serial_trainer import NonFiniteError, OffSerialTrainer
    from gops_dsacd.trainer.ray_actors import BufferWorker

    buffers = object.__new__(rs.RemoteBuffers)
    buffers.actors = [ray.remote(num_cpus=0)(BufferWorker).remote(
        {"obsv_dim": 3, "action_dim": 1, "buffer_max_size": 10, "seed": 0}, 0)]
    buffers.pending, buffers.sizes = {}, [0]
    batch = {"obs": np.zeros((2, 3), np.float32), "act": np.zeros((2, 1), np.float32), "rew": np.zeros(2, np.float32),
             "obs2": np.zeros((2, 3), np.float32), "done": np.zeros(2, bool), "trunc": np.zeros(2, bool)}
    buffers.add(0, ray.put(batch))
    buffers.poll(block=True)
    batch["rew"][0] = np.nan
    buffers.add(0, ray.put(batch))
    with pytest.raises(NonFiniteTransitionError, match=r"^replay-buffer actor 0 refused a batch: field 'rew' holds"):
        buffers.poll(block=True)
    assert ray.get(buffers.actors[0].size.remote()) == 2  # nothing of the refused batch

    def refused(self):
        raise NonFiniteTransitionError("replay-buffer actor 0 refused a batch: field 'rew' ...")

    monkeypatch.setattr(OffSerialTrainer, "train", refused)
    trainer = object.__new__(OffAsyncTrainer)
    trainer.save_folder, trainer._checkpoint_iteration, trainer.iteration = "/runs/x", 20, 27
    with pytest.raises(NonFiniteError, match=r"by iteration 27: replay-buffer actor 0 refused .*last checkpoint kept "
                                             r"at /runs/x/checkpoint/checkpoint.pt \(iteration 20\)"):
        trainer.train()


def test_an_actor_lost_while_a_resume_loads_is_reported_as_lost_not_as_a_checkpoint_that_does_not_fit(
        tmp_path, monkeypatch):
    from gops_dsacd.trainer.checkpoint import save_checkpoint
    from gops_dsacd.trainer.off_async_trainer import OffAsyncTrainer
    from gops_dsacd.trainer.ray_actors import BufferActorLostError

    save_checkpoint(str(tmp_path), {"iteration": 10})

    def lost(self, state):
        raise BufferActorLostError("replay-buffer actor 0 was lost (RayActorError): its transitions are gone")

    monkeypatch.setattr(OffAsyncTrainer, "load_state", lost)
    trainer = object.__new__(OffAsyncTrainer)
    trainer.max_iteration = 20  # a budget past the checkpoint: a run to continue
    with pytest.raises(BufferActorLostError, match="replay-buffer actor 0 was lost"):
        trainer._resume(str(tmp_path))
    monkeypatch.setattr(OffAsyncTrainer, "load_state", lambda self, state: (_ for _ in ()).throw(
        KeyError("sampler")))  # a checkpoint of another config: still named as one
    with pytest.raises(ConfigError, match="its checkpoint does not load into what this config builds: KeyError"):
        trainer._resume(str(tmp_path))
