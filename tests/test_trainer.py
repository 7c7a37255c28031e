import csv
import json
import os

import numpy as np
import pytest
import torch

from gops_dsacd.trainer.checkpoint import checkpoint_path, load_checkpoint
from gops_dsacd.trainer.off_serial_trainer import NonFiniteError
from gops_dsacd.train import train
from gops_dsacd.utils.cli import parse_args


def _rows(folder, name="train_log.csv"):
    with open(os.path.join(folder, name)) as f:
        return list(csv.DictReader(f))


def test_results_folder_layout(small_kwargs):
    kw = small_kwargs("DSACT")
    out = train(kw)
    folder = out["save_folder"]
    cfg = json.load(open(os.path.join(folder, "config.json")))
    assert cfg["obsv_dim"] == 3 and cfg["action_dim"] == 1 and cfg["action_high_limit"] == [2.0]
    files = os.listdir(os.path.join(folder, "apprfunc"))
    assert "apprfunc_20.pkl" in files and "apprfunc_40.pkl" in files and any(f.endswith("_opt.pkl") for f in files)
    assert os.path.isfile(os.path.join(folder, "learning_curve.png"))
    assert any(f.startswith("events.out.tfevents") for f in os.listdir(folder))
    evals = _rows(folder, "evaluation.csv")
    assert [int(float(r["iteration"])) for r in evals] == [0, 20, 40]
    state = load_checkpoint(folder)
    assert state["iteration"] == 40 and {"alg", "buffer", "sampler", "rng"} <= set(state)
    assert set(state["alg"]["optimizers"]) and state["buffer"]["size"] == 200 + 40 * 2


def test_same_seed_same_losses(small_kwargs, tmp_path):
    a = train(small_kwargs("SAC", log_save_interval=1, max_iteration=10, save_folder=str(tmp_path / "a")))
    b = train(small_kwargs("SAC", log_save_interval=1, max_iteration=10, save_folder=str(tmp_path / "b")))
    ra, rb = _rows(a["save_folder"]), _rows(b["save_folder"])
    assert [r["loss_critic"] for r in ra] == [r["loss_critic"] for r in rb]
    c = train(small_kwargs("SAC", log_save_interval=1, max_iteration=10, seed=1, save_folder=str(tmp_path / "c")))
    assert [r["loss_critic"] for r in _rows(c["save_folder"])] != [r["loss_critic"] for r in ra]


@pytest.mark.parametrize("algorithm", ["SAC", "TD3", "DSACT"])
def test_resume_gives_the_same_losses(small_kwargs, tmp_path, algorithm):
    common = dict(log_save_interval=1, checkpoint_interval=15, eval_interval=10)
    full = train(small_kwargs(algorithm, max_iteration=30, save_folder=str(tmp_path / "full"), **common))
    half = train(small_kwargs(algorithm, max_iteration=15, save_folder=str(tmp_path / "half"), **common))
    resumed = train(parse_args({}, ["--resume", half["save_folder"], "--max_iteration", "30"]))
    assert resumed["save_folder"] == half["save_folder"]
    keys = ("loss_critic", "q_mean", "alpha")
    want = [[r.get(k) for k in keys] for r in _rows(full["save_folder"])]
    got = [[r.get(k) for k in keys] for r in _rows(half["save_folder"])]
    assert len(got) == 30 and got == want
    assert _rows(full["save_folder"], "evaluation.csv")[-1]["TAR"] == _rows(half["save_folder"], "evaluation.csv")[-1]["TAR"]
    # rows read back and rewritten on resume keep their text: integers stay integers (the half run's own final
    # evaluation at 15 stays in its history, so compare the rows the two files share)
    full_cells = {r["iteration"]: r for r in _rows(full["save_folder"], "evaluation.csv")}
    resumed_rows = _rows(half["save_folder"], "evaluation.csv")
    assert all(r["iteration"].isdigit() and r["collected_samples"].isdigit() for r in resumed_rows)
    same = [k for k in resumed_rows[0] if k != "total_time_s"]  # everything but the wall clock
    assert all([full_cells[r["iteration"]][k] for k in same] == [r[k] for k in same]
               for r in resumed_rows if r["iteration"] in full_cells)
    assert [r["iteration"] for r in _rows(half["save_folder"])] == [r["iteration"] for r in _rows(full["save_folder"])]


def test_nan_stops_with_named_loss_and_keeps_last_good(small_kwargs, monkeypatch):
    from gops_dsacd.algorithm.sac import SAC

    original = SAC.local_update

    def poisoned(self, data, iteration):
        info = original(self, data, iteration)
        if iteration == 27:
            info["loss_critic"] = float("nan")
        return info

    monkeypatch.setattr(SAC, "local_update", poisoned)
    kw = small_kwargs("SAC", checkpoint_interval=10, log_save_interval=5)
    with pytest.raises(NonFiniteError, match=r"loss_critic at iteration 27"):
        train(kw)
    state = load_checkpoint(kw["save_folder"])
    assert state["iteration"] == 25  # the last finite point, newer than the checkpoint of iteration 20
    assert all(torch.isfinite(v).all() for v in state["alg"]["networks"].values() if v.is_floating_point())
    monkeypatch.setattr(SAC, "local_update", original)
    out = train(parse_args({}, ["--resume", kw["save_folder"]]))
    assert out["iteration"] == 40


def test_nan_parameter_is_caught(small_kwargs, monkeypatch):
    from gops_dsacd.algorithm.td3 import TD3

    original = TD3.local_update

    def poisoned(self, data, iteration):
        info = original(self, data, iteration)
        if iteration == 3:
            with torch.no_grad():
                next(self.networks.policy.parameters()).fill_(float("inf"))
        return info

    monkeypatch.setattr(TD3, "local_update", poisoned)
    with pytest.raises(NonFiniteError, match="parameter policy.* at iteration 3"):
        train(small_kwargs("TD3"))


def test_ctrl_c_saves_checkpoint(small_kwargs, monkeypatch):
    from gops_dsacd.algorithm.sac import SAC

    original = SAC.local_update

    def interrupted(self, data, iteration):
        if iteration == 12:
            raise KeyboardInterrupt
        return original(self, data, iteration)

    monkeypatch.setattr(SAC, "local_update", interrupted)
    kw = small_kwargs("SAC")
    with pytest.raises(KeyboardInterrupt):
        train(kw)
    assert load_checkpoint(kw["save_folder"])["iteration"] == 12


@pytest.mark.parametrize("algorithm", ["SAC", "DSACT"])
def test_short_run_improves_past_random(tmp_path, algorithm):
    """Seeded Pendulum runs: random policies score about -1200 to -1500; learning reaches well above -450.
    DSAC-T updates its policy and targets every second update, so it gets more iterations."""
    from tests.conftest import pendulum_kwargs

    kw = pendulum_kwargs(algorithm, str(tmp_path / algorithm), value_hidden_sizes=[64, 64],
                         policy_hidden_sizes=[64, 64], max_iteration=5000 if algorithm == "DSACT" else 3000,
                         buffer_warm_size=500,
                         replay_batch_size=128, sample_batch_size=1, vector_env_num=1, eval_interval=500,
                         num_eval_episode=5, log_save_interval=500, apprfunc_save_interval=5000,
                         reward_scale=0.1)
    out = train(kw)
    evals = [float(r["TAR"]) for r in _rows(out["save_folder"], "evaluation.csv")]
    assert evals[0] < -900  # untrained
    assert max(evals[-3:]) > -450, evals
