import csv
import glob
import json
import os
import signal
import warnings

import numpy as np
import pytest
import torch

from gops_dsacd.trainer.checkpoint import checkpoint_path, load_checkpoint, save_checkpoint
from gops_dsacd.trainer.off_serial_trainer import NonFiniteError
from gops_dsacd.train import train
from gops_dsacd.utils.cli import parse_args
from gops_dsacd.utils.config import ConfigError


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


def test_a_run_closes_its_evaluation_env_as_it_closes_its_sampler(small_kwargs, monkeypatch):
    """The evaluator's env was left open at the end of a run (the sampler's envs were closed)."""
    from gops_dsacd.trainer.evaluator.evaluator import Evaluator
    closed = []
    real = Evaluator.close
    monkeypatch.setattr(Evaluator, "close", lambda self: (closed.append(self), real(self)))
    train(small_kwargs("SAC", max_iteration=2))
    assert len(closed) == 1


def test_a_resume_keeps_the_wall_times_of_the_tensorboard_points_it_writes_again(small_kwargs, tmp_path):
    """A resume wrote the kept rows into a fresh event file at the time of the resume: TensorBoard's relative and
    wall-time axes showed the whole history up to the checkpoint as one vertical line."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    kw = small_kwargs("SAC", max_iteration=10, log_save_interval=2, eval_interval=5, save_folder=str(tmp_path / "r"))
    train(kw)
    first = {int(r["iteration"]): float(r["wall_time"]) for r in _rows(kw["save_folder"])}
    first_eval = {int(r["iteration"]): float(r["wall_time"]) for r in _rows(kw["save_folder"], "evaluation.csv")}
    assert len(set(first.values())) == len(first) == 5  # one time per row, as logged
    train(parse_args({}, ["--resume", kw["save_folder"], "--max_iteration", "20"]))
    acc = EventAccumulator(kw["save_folder"])
    acc.Reload()
    loss = {e.step: e.wall_time for e in acc.Scalars("Loss/Critic loss-RL iter")}
    tar = {e.step: e.wall_time for e in acc.Scalars("Evaluation/1. TAR-RL iter")}
    assert sorted(loss) == list(range(2, 21, 2)) and sorted(tar) == [0, 5, 10, 15, 20]
    assert all(loss[it] == pytest.approx(t, abs=1e-3) for it, t in first.items())
    assert all(tar[it] == pytest.approx(t, abs=1e-3) for it, t in first_eval.items())
    assert min(loss[it] for it in (12, 14)) > max(first.values())  # the resumed part: later, in order


def test_the_progress_bar_in_a_log_file_has_no_repeated_lines(small_kwargs, capsys):
    """Redirected to a file, a run ending off the evaluation schedule printed its final bar twice, and a re-run of a
    finished run printed a '100%' bar twice."""
    kw = small_kwargs("SAC", max_iteration=7, eval_interval=5, progress_bar=True)
    train(kw)
    lines = [ln for ln in capsys.readouterr().err.splitlines() if "/7 [" in ln]
    assert lines and all(a != b for a, b in zip(lines, lines[1:]))
    assert sum("7/7 [" in ln for ln in lines) == 1, lines
    train(parse_args({}, ["--resume", kw["save_folder"]]))  # finished: nothing to do, no bar
    assert not [ln for ln in capsys.readouterr().err.splitlines() if "/7 [" in ln]


def test_a_trainer_that_fails_to_start_leaves_no_env_open(small_kwargs, monkeypatch):
    """A failure after the sampler and evaluator were made (a resume whose checkpoint does not fit, Ray actors that
    cannot start) left their envs open."""
    import gops_dsacd.train as train_module
    from gops_dsacd.trainer.evaluator.evaluator import Evaluator
    from gops_dsacd.trainer.sampler.off_sampler import OffSampler
    closed = []
    for cls in (Evaluator, OffSampler):
        real = cls.close
        monkeypatch.setattr(cls, "close", lambda self, real=real: (closed.append(type(self).__name__), real(self)))

    def failing(*args, **kwargs):
        raise RuntimeError("the trainer could not start")
    monkeypatch.setattr(train_module, "create_trainer", failing)
    kw = small_kwargs("SAC", max_iteration=2)
    with pytest.raises(RuntimeError, match="could not start"):
        train(kw)
    assert sorted(closed) == ["Evaluator", "OffSampler"] and not os.path.exists(kw["save_folder"])


def test_sessions_json_records_each_start_with_its_code_and_machine(small_kwargs):
    """Which code and machine trained which part of a run was kept nowhere (config.json says what was trained)."""
    import gops_dsacd
    kw = small_kwargs("SAC", max_iteration=4, checkpoint_interval=4)
    train(kw)
    train(parse_args({}, ["--resume", kw["save_folder"], "--max_iteration", "8", "--value_learning_rate", "0.01"]))
    with open(os.path.join(kw["save_folder"], "sessions.json")) as f:
        sessions = json.load(f)
    assert [s["from_iteration"] for s in sessions] == [0, 4]
    # what the resume changed (config.json keeps only the latest values)
    assert "changed" not in sessions[0]
    assert sessions[1]["changed"] == {"max_iteration": {"from": 4, "to": 8},
                                      "value_learning_rate": {"from": kw["value_learning_rate"], "to": 0.01}}
    first = sessions[0]
    assert first["gops_dsacd"] == gops_dsacd.__version__ and first["torch"] == torch.__version__
    assert first["device"] == "cpu" and first["python"].count(".") == 2 and first["cores"] >= 1
    assert first["git_commit"] is None or len(first["git_commit"].split("+")[0]) == 40  # a checkout: its commit


def test_git_commit_is_none_for_a_package_inside_another_repository(tmp_path, monkeypatch):
    """Installed into a project's .venv inside that project's git repository, the package reported the project's
    commit as its own."""
    import shutil
    import subprocess

    from gops_dsacd.utils import run_sessions
    if shutil.which("git") is None:
        pytest.skip("git is not installed")
    project = tmp_path / "project"
    site = project / ".venv" / "lib" / "site-packages" / "gops_dsacd" / "utils"
    site.mkdir(parents=True)
    subprocess.run(["git", "init", "-q", str(project)], check=True)
    (project / "a.txt").write_text("x")
    subprocess.run(["git", "-C", str(project), "add", "a.txt"], check=True)
    subprocess.run(["git", "-C", str(project), "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "x"],
                   check=True)
    monkeypatch.setattr(run_sessions, "__file__", str(site / "run_sessions.py"))
    run_sessions.git_commit.cache_clear()
    try:
        assert run_sessions.git_commit() is None
    finally:
        run_sessions.git_commit.cache_clear()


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
    same = [k for k in resumed_rows[0] if k not in ("total_time_s", "wall_time")]  # everything but the clocks
    assert all([full_cells[r["iteration"]][k] for k in same] == [r[k] for k in same]
               for r in resumed_rows if r["iteration"] in full_cells)
    assert [r["iteration"] for r in _rows(half["save_folder"])] == [r["iteration"] for r in _rows(full["save_folder"])]


def _nan_loss_at(monkeypatch, cls, iteration: int):
    """cls.local_update reports a NaN critic loss at `iteration` (the trainer's NaN guard must stop there); returns
    the original method, to put back for a resume."""
    original = cls.local_update

    def poisoned(self, data, it):
        info = original(self, data, it)
        if it == iteration:
            info["loss_critic"] = float("nan")
        return info

    monkeypatch.setattr(cls, "local_update", poisoned)
    return original


def test_nan_stops_with_named_loss_and_keeps_last_good(small_kwargs, monkeypatch):
    from gops_dsacd.algorithm.sac import SAC

    original = _nan_loss_at(monkeypatch, SAC, 27)
    kw = small_kwargs("SAC", checkpoint_interval=10, log_save_interval=5)
    with pytest.raises(NonFiniteError, match=r"loss_critic at iteration 27"):
        train(kw)
    state = load_checkpoint(kw["save_folder"])
    assert state["iteration"] == 25  # the last finite point, newer than the checkpoint of iteration 20
    assert not any(state["log_window"].values())  # its log window (empty after the log at 25), not 25 and 26's
    assert all(torch.isfinite(v).all() for v in state["alg"]["networks"].values() if v.is_floating_point())
    monkeypatch.setattr(SAC, "local_update", original)
    out = train(parse_args({}, ["--resume", kw["save_folder"]]))
    assert out["iteration"] == 40


def test_a_nan_stop_checkpoint_keeps_the_best_return_of_the_evaluations_it_keeps(small_kwargs, monkeypatch):
    """Evaluations after the last good state are cut from evaluation.csv on resume; their returns must not stay
    in the checkpoint's best_tar (it held back the resumed run's new best files)."""
    from gops_dsacd.algorithm.sac import SAC
    from gops_dsacd.trainer.evaluator.evaluator import Evaluator

    real = Evaluator.run_evaluation

    def rising(self, networks, iteration, device="cpu"):
        return {**real(self, networks, iteration, device), "TAR": float(iteration)}  # later is better

    monkeypatch.setattr(Evaluator, "run_evaluation", rising)
    original = _nan_loss_at(monkeypatch, SAC, 9)
    kw = small_kwargs("SAC", eval_interval=2, log_save_interval=5, checkpoint_interval=100, max_iteration=14)
    with pytest.raises(NonFiniteError):
        train(kw)
    state = load_checkpoint(kw["save_folder"])
    assert state["iteration"] == 5 and state["best_tar"] == 4.0 and state["last_tar"] == 4.0
    monkeypatch.setattr(SAC, "local_update", original)
    train(parse_args({}, ["--resume", kw["save_folder"]]))
    opt = glob.glob(os.path.join(kw["save_folder"], "apprfunc", "*_opt.pkl"))
    assert [os.path.basename(p) for p in opt] == ["apprfunc_14_opt.pkl"]
    assert [int(r["iteration"]) for r in _rows(kw["save_folder"], "evaluation.csv")] == [0, 2, 4, 6, 8, 10, 12, 14]


def test_after_a_nan_stop_the_best_file_is_that_of_the_evaluations_kept(small_kwargs, monkeypatch):
    """A new best after the last good state (iteration 8 here; the good state is 5) used to delete the best file of
    the evaluations a resume keeps (iteration 2), leaving one of a dropped evaluation as "best"."""
    from gops_dsacd.algorithm.sac import SAC
    from gops_dsacd.trainer.evaluator.evaluator import Evaluator
    from gops_dsacd.utils.policy_runner import find_apprfunc

    real, returns = Evaluator.run_evaluation, {0: -10.0, 2: -5.0, 4: -8.0, 6: -9.0, 8: 0.0}

    def scripted(self, networks, iteration, device="cpu"):
        return {**real(self, networks, iteration, device), "TAR": returns.get(iteration, -20.0)}

    monkeypatch.setattr(Evaluator, "run_evaluation", scripted)
    original = _nan_loss_at(monkeypatch, SAC, 9)
    kw = small_kwargs("SAC", eval_interval=2, log_save_interval=5, checkpoint_interval=100, max_iteration=14)
    with pytest.raises(NonFiniteError):
        train(kw)
    opt = sorted(os.path.basename(p) for p in glob.glob(os.path.join(kw["save_folder"], "apprfunc", "*_opt.pkl")))
    assert opt == ["apprfunc_2_opt.pkl"]  # the best of the evaluations up to 5; 8's was dropped with its row
    assert find_apprfunc(kw["save_folder"], "best").endswith("apprfunc_2_opt.pkl")
    monkeypatch.setattr(SAC, "local_update", original)
    returns.clear()  # every later evaluation returns -20: the best stays at 2
    train(parse_args({}, ["--resume", kw["save_folder"]]))
    opt = [os.path.basename(p) for p in glob.glob(os.path.join(kw["save_folder"], "apprfunc", "*_opt.pkl"))]
    assert opt == ["apprfunc_2_opt.pkl"]


def test_a_crash_keeps_the_best_file_of_the_evaluations_up_to_the_checkpoint(small_kwargs, monkeypatch):
    """Best files after the checkpoint stay beside the checkpoint's best until the next checkpoint; a resume
    drops those of the evaluations it drops."""
    import gops_dsacd.trainer.off_serial_trainer as trainer_module
    from gops_dsacd.trainer.evaluator.evaluator import Evaluator

    real = Evaluator.run_evaluation
    monkeypatch.setattr(Evaluator, "run_evaluation",
                        lambda self, networks, iteration, device="cpu":
                        {**real(self, networks, iteration, device), "TAR": float(iteration)})
    crash_at, real_save_apprfunc = 14, trainer_module.OffSerialTrainer._save_apprfunc

    def crashing(self):
        if self.iteration == crash_at:
            raise RuntimeError("simulated crash")
        return real_save_apprfunc(self)

    monkeypatch.setattr(trainer_module.OffSerialTrainer, "_save_apprfunc", crashing)
    kw = small_kwargs("SAC", eval_interval=2, checkpoint_interval=10, apprfunc_save_interval=2, max_iteration=20)
    with pytest.raises(RuntimeError, match="simulated crash"):
        train(kw)
    folder = os.path.join(kw["save_folder"], "apprfunc")
    names = sorted(os.path.basename(p) for p in glob.glob(os.path.join(folder, "*_opt.pkl")))
    assert names == ["apprfunc_10_opt.pkl", "apprfunc_12_opt.pkl", "apprfunc_14_opt.pkl"]
    monkeypatch.setattr(trainer_module.OffSerialTrainer, "_save_apprfunc", real_save_apprfunc)
    monkeypatch.setattr(Evaluator, "run_evaluation",
                        lambda self, networks, iteration, device="cpu":
                        {**real(self, networks, iteration, device), "TAR": -1.0})
    train(parse_args({}, ["--resume", kw["save_folder"]]))
    names = [os.path.basename(p) for p in glob.glob(os.path.join(folder, "*_opt.pkl"))]
    assert names == ["apprfunc_10_opt.pkl"]  # 12 and 14 went with their rows; nothing later beat 10


def test_a_nan_stop_after_a_checkpoint_newer_than_the_good_state_drops_the_later_best_files(small_kwargs,
                                                                                              monkeypatch):
    """The checkpoint (10) is at the good state, the NaN comes at 13: the best file of 12 belongs to an evaluation
    the resume drops, and must not stay as "best"."""
    from gops_dsacd.algorithm.sac import SAC
    from gops_dsacd.trainer.evaluator.evaluator import Evaluator
    from gops_dsacd.utils.policy_runner import find_apprfunc

    real = Evaluator.run_evaluation
    monkeypatch.setattr(Evaluator, "run_evaluation", lambda self, networks, iteration, device="cpu":
                        {**real(self, networks, iteration, device), "TAR": float(iteration)})
    _nan_loss_at(monkeypatch, SAC, 13)
    kw = small_kwargs("SAC", eval_interval=2, log_save_interval=10, checkpoint_interval=10, max_iteration=20)
    with pytest.raises(NonFiniteError, match="last good checkpoint kept"):
        train(kw)
    assert find_apprfunc(kw["save_folder"], "best").endswith("apprfunc_10_opt.pkl")


def test_a_folder_with_only_a_best_file_newer_than_its_checkpoint_keeps_it_on_resume(small_kwargs):
    """Folders written before best files were kept across checkpoints hold the newest best only; it may postdate
    the checkpoint. The resume must not delete the run's only best networks."""
    kw = small_kwargs("SAC", eval_interval=2, checkpoint_interval=10, max_iteration=10)
    train(kw)
    folder = os.path.join(kw["save_folder"], "apprfunc")
    for path in glob.glob(os.path.join(folder, "*_opt.pkl")):
        os.replace(path, os.path.join(folder, "apprfunc_14_opt.pkl"))  # as an interrupted older run left it
    train(parse_args({}, ["--resume", kw["save_folder"], "--max_iteration", "10"]))
    assert os.path.isfile(os.path.join(folder, "apprfunc_14_opt.pkl"))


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


def _sigint_after(monkeypatch, cls, iteration, presses=1, sig=signal.SIGINT):
    """Ctrl-C (a real SIGINT to this process, or `sig`) `presses` times right after the update of `iteration`."""
    original = cls.local_update

    def interrupted(self, data, it):
        info = original(self, data, it)
        if it == iteration:
            for _ in range(presses):
                os.kill(os.getpid(), sig)
        return info

    monkeypatch.setattr(cls, "local_update", interrupted)


def test_ctrl_c_stops_after_the_iteration_and_the_resumed_run_is_identical(small_kwargs, tmp_path, monkeypatch):
    from gops_dsacd.algorithm.sac import SAC

    common = dict(max_iteration=30, log_save_interval=5, eval_interval=10)  # iteration 12 sits inside a log window
    full = train(small_kwargs("SAC", save_folder=str(tmp_path / "full"), **common))
    _sigint_after(monkeypatch, SAC, 12)
    cut = small_kwargs("SAC", save_folder=str(tmp_path / "cut"), **common)
    with pytest.raises(KeyboardInterrupt):
        train(cut)
    assert load_checkpoint(cut["save_folder"])["iteration"] == 13  # the step it was in finished first
    monkeypatch.undo()
    train(parse_args({}, ["--resume", cut["save_folder"]]))
    keys = ("iteration", "loss_critic", "loss_actor", "alpha")
    assert [[r[k] for k in keys] for r in _rows(cut["save_folder"])] == \
        [[r[k] for k in keys] for r in _rows(full["save_folder"])]  # the row at 15 averages 10..14 in both
    same = ("iteration", "TAR", "collected_samples")
    assert [[r[k] for k in same] for r in _rows(cut["save_folder"], "evaluation.csv")] == \
        [[r[k] for k in same] for r in _rows(full["save_folder"], "evaluation.csv")]


def test_a_stop_during_an_evaluation_drops_it_checkpoints_and_the_resume_runs_it(small_kwargs, tmp_path,
                                                                                  monkeypatch):
    """A stop request used to wait for every evaluation episode (minutes for a slow policy: past a scheduler's
    grace period). Now the evaluation stops after its current episode, the checkpoint follows, and the resumed run
    evaluates that iteration first: the logs end as the uninterrupted run's."""
    from gops_dsacd.trainer.evaluator import evaluator as ev

    common = dict(max_iteration=30, log_save_interval=5, eval_interval=10, num_eval_episode=3)
    full = train(small_kwargs("SAC", save_folder=str(tmp_path / "full"), **common))
    real, episodes = ev.run_episode, []

    def interrupted(env, networks, deterministic, seed=None, device="cpu", record_frames=False, **kw):
        episodes.append(seed)
        if len(episodes) == 5:  # the 2nd episode of the evaluation at iteration 10 (3 at iteration 0 before it)
            os.kill(os.getpid(), signal.SIGINT)
        return real(env, networks, deterministic, seed, device, record_frames, **kw)

    monkeypatch.setattr(ev, "run_episode", interrupted)
    cut = small_kwargs("SAC", save_folder=str(tmp_path / "cut"), **common)
    with pytest.raises(KeyboardInterrupt):
        train(cut)
    assert len(episodes) == 5  # the third episode never ran
    assert load_checkpoint(cut["save_folder"])["iteration"] == 10
    assert [int(r["iteration"]) for r in _rows(cut["save_folder"], "evaluation.csv")] == [0]
    assert os.path.isfile(os.path.join(cut["save_folder"], "apprfunc", "apprfunc_10.pkl"))  # the stop's networks
    monkeypatch.undo()
    train(parse_args({}, ["--resume", cut["save_folder"]]))
    same = ("iteration", "TAR", "collected_samples")
    assert [[r[k] for k in same] for r in _rows(cut["save_folder"], "evaluation.csv")] == \
        [[r[k] for k in same] for r in _rows(full["save_folder"], "evaluation.csv")]
    keys = ("iteration", "loss_critic", "alpha")
    assert [[r[k] for k in keys] for r in _rows(cut["save_folder"])] == \
        [[r[k] for k in keys] for r in _rows(full["save_folder"])]


def test_a_stop_during_the_final_evaluation_is_a_stop_and_the_resume_runs_it(small_kwargs, tmp_path, monkeypatch,
                                                                              capsys):
    """A SIGTERM during the evaluation after the last iteration (off the schedule) cut it short, and the run then
    said "finished", exited 0 and left evaluation.csv without its last row: a scheduler would never resume it."""
    from gops_dsacd.trainer.evaluator import evaluator as ev

    common = dict(max_iteration=25, log_save_interval=5, eval_interval=10, num_eval_episode=3)
    full = train(small_kwargs("SAC", save_folder=str(tmp_path / "full"), **common))
    real, episodes = ev.run_episode, []

    def interrupted(env, networks, deterministic, seed=None, device="cpu", record_frames=False, **kw):
        episodes.append(seed)
        if len(episodes) == 10:  # the 1st episode of the evaluation at iteration 25 (3 each at 0, 10, 20)
            os.kill(os.getpid(), signal.SIGTERM)
        return real(env, networks, deterministic, seed, device, record_frames, **kw)

    monkeypatch.setattr(ev, "run_episode", interrupted)
    cut = small_kwargs("SAC", save_folder=str(tmp_path / "cut"), **common)
    capsys.readouterr()  # the full run's lines
    with pytest.raises(KeyboardInterrupt) as stopped:
        train(cut)
    assert stopped.value.signum == signal.SIGTERM
    out = capsys.readouterr()
    assert "stopped by SIGTERM at iteration 25" in out.out + out.err and "finished at" not in out.out
    assert load_checkpoint(cut["save_folder"])["iteration"] == 25
    assert [int(r["iteration"]) for r in _rows(cut["save_folder"], "evaluation.csv")] == [0, 10, 20]
    monkeypatch.undo()
    train(parse_args({}, ["--resume", cut["save_folder"]]))
    same = ("iteration", "TAR", "collected_samples")
    assert [[r[k] for k in same] for r in _rows(cut["save_folder"], "evaluation.csv")] == \
        [[r[k] for k in same] for r in _rows(full["save_folder"], "evaluation.csv")]


def test_a_second_ctrl_c_stops_at_once_without_a_checkpoint(small_kwargs, monkeypatch):
    from gops_dsacd.algorithm.sac import SAC

    _sigint_after(monkeypatch, SAC, 12, presses=2)
    kw = small_kwargs("SAC")
    with pytest.raises(KeyboardInterrupt):
        train(kw)
    assert not os.path.exists(checkpoint_path(kw["save_folder"]))  # none at 12: a mid-step state is not saved


def test_a_sigterm_long_after_the_first_stops_at_once(monkeypatch):
    from gops_dsacd.trainer.off_serial_trainer import StopRequest

    stop = StopRequest()
    clock = iter([100.0, 100.5, 103.0])
    monkeypatch.setattr("gops_dsacd.trainer.off_serial_trainer.time.monotonic", lambda: next(clock))
    stop._handle(signal.SIGTERM, None)
    stop._handle(signal.SIGTERM, None)  # 0.5 s later: the same request
    assert stop.presses == 1
    with pytest.raises(KeyboardInterrupt):
        stop._handle(signal.SIGTERM, None)  # 3 s later: a second request


def test_an_error_from_diverged_parameters_is_reported_as_non_finite(small_kwargs, monkeypatch):
    # torch.normal refuses a NaN std before the loss is ever NaN: the NaN guard must still name it and keep the
    # last good state
    from gops_dsacd.algorithm.sac import SAC

    original = SAC.local_update

    def diverging(self, data, iteration):
        if iteration == 27:
            with torch.no_grad():
                next(self.networks.policy.parameters()).fill_(float("nan"))
            raise RuntimeError("normal expects all elements of std >= 0.0")
        return original(self, data, iteration)

    monkeypatch.setattr(SAC, "local_update", diverging)
    kw = small_kwargs("SAC")
    with pytest.raises(NonFiniteError, match="parameter policy.* at iteration 27 .RuntimeError: normal expects"):
        train(kw)
    state = load_checkpoint(kw["save_folder"])
    assert state["iteration"] == 25 and all(torch.isfinite(v).all() for v in state["alg"]["networks"].values()
                                            if torch.is_tensor(v) and v.is_floating_point())


def test_an_error_with_finite_parameters_is_not_relabelled(small_kwargs, monkeypatch):
    from gops_dsacd.algorithm.sac import SAC

    def broken(self, data, iteration):
        raise RuntimeError("a bug, not a divergence")

    monkeypatch.setattr(SAC, "local_update", broken)
    with pytest.raises(RuntimeError, match="a bug, not a divergence"):
        train(small_kwargs("SAC"))


@pytest.mark.parametrize("algorithm", ["SAC", pytest.param("DSACT", marks=pytest.mark.slow)])  # DSACT: 34 s here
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


def test_resume_is_exact_with_async_vector_envs(small_kwargs, tmp_path):
    # the envs live in worker processes: their states travel through the env_state attribute (get_attr/set_attr)
    common = dict(max_iteration=30, log_save_interval=1, checkpoint_interval=15, eval_interval=10,
                  vector_env_type="async")
    full = train(small_kwargs("SAC", save_folder=str(tmp_path / "full"), **common))
    half = train(small_kwargs("SAC", save_folder=str(tmp_path / "half"), **{**common, "max_iteration": 15}))
    state = load_checkpoint(half["save_folder"])
    assert state["sampler"]["envs"] is not None and len(state["sampler"]["envs"]) == 2
    train(parse_args({}, ["--resume", half["save_folder"], "--max_iteration", "30"]))
    keys = ("iteration", "loss_critic", "loss_actor", "alpha")
    assert [[r[k] for k in keys] for r in _rows(half["save_folder"])] == \
        [[r[k] for k in keys] for r in _rows(full["save_folder"])]


def test_extending_a_finished_diffusion_run_continues_it_exactly(small_kwargs, tmp_path):
    # 25 is off the evaluation schedule (10): the extra final evaluation samples the diffusion chain, and must not
    # move the RNG that the longer run continues from
    common = dict(log_save_interval=1, eval_interval=10, apprfunc_save_interval=50)
    full = train(small_kwargs("DACER", max_iteration=30, save_folder=str(tmp_path / "full"), **common))
    short = train(small_kwargs("DACER", max_iteration=25, save_folder=str(tmp_path / "short"), **common))
    train(parse_args({}, ["--resume", short["save_folder"], "--max_iteration", "30"]))
    keys = ("iteration", "loss_critic", "loss_actor")
    assert [[r[k] for k in keys] for r in _rows(short["save_folder"])] == \
        [[r[k] for k in keys] for r in _rows(full["save_folder"])]


def test_tensorboard_keeps_every_point_before_the_checkpoint_after_a_resume(small_kwargs):
    """A crashed run's points after its checkpoint go; the earlier ones stay in every tag, also in those stepped in
    collected samples and seconds (TensorBoard's purge_step dropped them)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from gops_dsacd.utils.tensorboard_tags import tb_tag

    kw = small_kwargs("SAC", max_iteration=40, checkpoint_interval=20, eval_interval=10, log_save_interval=10)
    train(kw)
    folder = kw["save_folder"]
    # as if the run had crashed after logging up to 40 with its last checkpoint at 20
    save_checkpoint(folder, {**load_checkpoint(folder), "iteration": 20})
    out = train(parse_args({}, ["--resume", folder, "--max_iteration", "30"]))
    assert out["iteration"] == 30
    events = [f for f in os.listdir(folder) if f.startswith("events.out.tfevents")]
    assert len(events) == 1
    acc = EventAccumulator(folder)
    acc.Reload()
    evals = _rows(folder, "evaluation.csv")
    assert [int(r["iteration"]) for r in evals] == [0, 10, 20, 30]
    assert [e.step for e in acc.Scalars(tb_tag("TAR"))] == [0, 10, 20, 30]
    assert [e.step for e in acc.Scalars(tb_tag("TAR_samples"))] == [int(r["collected_samples"]) for r in evals]
    assert len(acc.Scalars(tb_tag("TAR_time"))) == 4
    assert [e.step for e in acc.Scalars(tb_tag("loss_critic"))] == [10, 20, 30]


def test_resuming_without_a_saved_buffer_warns(small_kwargs):
    kw = small_kwargs("SAC", max_iteration=20, save_buffer_in_checkpoint=False)
    train(kw)
    assert load_checkpoint(kw["save_folder"])["buffer"] is None
    with pytest.warns(UserWarning, match="holds no replay buffer"):
        out = train(parse_args({}, ["--resume", kw["save_folder"], "--max_iteration", "25"]))
    assert out["iteration"] == 25


def test_sigterm_stops_with_a_checkpoint_like_ctrl_c(small_kwargs, monkeypatch, capsys):
    """A time limit (SIGTERM from a scheduler or `timeout`) keeps the work: checkpoint at the end of the iteration."""
    from gops_dsacd.algorithm.sac import SAC

    # twice: `timeout` signals the process and then its process group (a stop "at once" lost the checkpoint)
    _sigint_after(monkeypatch, SAC, 12, presses=2, sig=signal.SIGTERM)
    kw = small_kwargs("SAC", checkpoint_interval=1000)
    before = signal.getsignal(signal.SIGTERM)  # Python's default, or Ray's if a test started Ray earlier
    with pytest.raises(KeyboardInterrupt) as stopped:
        train(kw)
    assert load_checkpoint(kw["save_folder"])["iteration"] == 13
    assert signal.getsignal(signal.SIGTERM) is before  # the earlier handler is back after the run
    assert stopped.value.signum == signal.SIGTERM  # the scripts exit with 128 + 15, not Ctrl-C's 130
    out = capsys.readouterr()
    assert f"results in {kw['save_folder']}" in out.out and "stopped by SIGTERM at iteration 13" in out.out + out.err


def test_a_folder_without_checkpoint_says_how_to_start_again_and_a_cut_write_leaves_no_stray_file(
        small_kwargs, tmp_path, monkeypatch):
    from gops_dsacd.trainer import checkpoint as ckpt

    folder = tmp_path / "young"
    (folder / "apprfunc").mkdir(parents=True)
    (folder / "config.json").write_text("{}")
    (folder / "sessions.json").write_text("[]")  # a run that started writes it as it is built
    with pytest.raises(ConfigError, match=r"stopped before its first checkpoint.*rm -r"):
        train(small_kwargs("SAC", save_folder=str(folder)))
    # what init_args alone writes (GOPS's calling sequence, then create_alg refused the combination): no run
    # started there, yet the retry was refused with the advice to remove the folder (user review)
    from gops_dsacd.create_pkg.create_alg import create_alg
    from gops_dsacd.create_pkg.create_env import create_env
    from gops_dsacd.utils.init_args import init_args

    gops = small_kwargs("SAC", max_iteration=2, save_folder=str(tmp_path / "gops"), policy_func_type="DIFFUSION",
                        policy_func_name="DiffusionNet")
    args = init_args(create_env(**gops), **gops)
    assert sorted(os.listdir(args["save_folder"])) == ["apprfunc", "config.json"]
    with pytest.raises(ValueError, match="SAC needs log pi"):
        create_alg(**args)
    fixed = {k: v for k, v in gops.items() if not k.startswith("policy_func")}
    assert train(fixed)["iteration"] == 2
    mine = tmp_path / "mine"  # a config.json of the user's (not init_args' for this folder) is refused still
    mine.mkdir()
    (mine / "config.json").write_text('{"my": "hand-edited settings"}')
    with pytest.raises(ConfigError, match="stopped before its first checkpoint"):
        train(small_kwargs("SAC", save_folder=str(mine)))
    assert (mine / "config.json").read_text() == '{"my": "hand-edited settings"}'
    (folder / "sessions.json").unlink()
    (folder / "apprfunc" / "apprfunc_0.pkl").write_bytes(b"")  # networks of a run: refused still
    with pytest.raises(ConfigError, match=r"stopped before its first checkpoint.*rm -r"):
        train(small_kwargs("SAC", save_folder=str(folder)))
    scripts = tmp_path / "scripts"  # a folder of the user's own files is no run: no advice to remove it
    scripts.mkdir()
    for name in ("a.py", "b.py", "c.py", "d.py", "notes.txt"):
        (scripts / name).write_text("")
    with pytest.raises(ConfigError, match=r"save_folder '.*scripts' is not empty and holds no run \(a.py, b.py, "
                                          r"c.py, d.py, ...\); allowed: a new or empty folder, such as "
                                          r".*scripts/<run name>$"):
        train(small_kwargs("SAC", save_folder=str(scripts)))
    assert sorted(os.listdir(scripts)) == ["a.py", "b.py", "c.py", "d.py", "notes.txt"]
    with pytest.raises(ConfigError, match=r"no checkpoint.*rm -r"):
        parse_args({}, ["--resume", str(folder)])
    kw = small_kwargs("SAC", max_iteration=10)
    train(kw)
    path = ckpt.checkpoint_path(kw["save_folder"])
    with pytest.raises(ConfigError, match="is the checkpoint file.*--resume " + kw["save_folder"]):
        parse_args({}, ["--resume", path])

    def cut(*a, **k):
        raise KeyboardInterrupt  # a second Ctrl-C during the write

    monkeypatch.setattr(ckpt.torch, "save", cut)
    with pytest.raises(KeyboardInterrupt):
        ckpt.save_checkpoint(kw["save_folder"], {"iteration": 99})
    assert os.listdir(os.path.dirname(path)) == ["checkpoint.pt"] and load_checkpoint(kw["save_folder"])["iteration"] == 10


def test_evaluation_settings_do_not_change_a_diffusion_policy_run(small_kwargs, tmp_path):
    """DACER's chain samples even when it acts deterministically; its evaluation draws must not come from the
    training run's RNG (they did: one more evaluation episode changed the first logged critic loss)."""
    kw = dict(max_iteration=10, log_save_interval=5, eval_interval=5, policy_num_steps=3, entropy_num_samples=20)
    one = train(small_kwargs("DACER", num_eval_episode=1, save_folder=str(tmp_path / "one"), **kw))
    two = train(small_kwargs("DACER", num_eval_episode=2, record_value_bias=False, save_folder=str(tmp_path / "two"),
                             **kw))
    assert [r["loss_critic"] for r in _rows(one["save_folder"])] == [r["loss_critic"] for r in _rows(two["save_folder"])]


def test_running_a_finished_run_again_adds_no_evaluation_row(small_kwargs, tmp_path):
    folder = str(tmp_path / "run")
    train(small_kwargs("SAC", max_iteration=30, save_folder=folder))  # 30 is off the 20-iteration schedule
    train(small_kwargs("SAC", max_iteration=30, save_folder=folder, resume_from=folder))
    assert [int(r["iteration"]) for r in _rows(folder, "evaluation.csv")] == [0, 20, 30]


def test_resume_between_log_rows_keeps_the_episodes_that_ended_and_warm_up_episodes_are_not_logged(
        small_kwargs, tmp_path):
    """Episodes that end after a log row and before the checkpoint belong to the next row (they were lost on
    resume); the random warm-up episodes belong to no row (the first row averaged them)."""
    kw = dict(max_episode_steps=7, log_save_interval=10, eval_interval=20, buffer_warm_size=100)
    whole = train(small_kwargs("SAC", max_iteration=40, save_folder=str(tmp_path / "whole"), **kw))
    part = str(tmp_path / "part")
    train(small_kwargs("SAC", max_iteration=27, checkpoint_interval=27, save_folder=part, **kw))
    train(small_kwargs("SAC", max_iteration=40, save_folder=part, resume_from=part, **kw))
    rows_whole, rows_part = _rows(whole["save_folder"]), _rows(part)
    assert [r["train_return"] for r in rows_whole] == [r["train_return"] for r in rows_part]
    from gops_dsacd.train import build
    trainer = build(small_kwargs("SAC", save_folder=str(tmp_path / "warm"), **kw))
    try:
        trainer._warm_up()  # 100 random samples over 2 envs: 14 episodes of 7 steps end
        assert trainer.sampler.total_steps >= 100 and trainer.sampler.finished_returns == []
    finally:
        trainer.log.close()
        trainer._close()


def test_a_run_checkpointed_at_iteration_zero_is_not_evaluated_twice_there(small_kwargs, tmp_path, monkeypatch):
    from gops_dsacd.trainer.evaluator.evaluator import Evaluator

    real = Evaluator.run_evaluation

    def ctrl_c_during_the_first_evaluation(self, *args, **kwargs):
        out = real(self, *args, **kwargs)
        os.kill(os.getpid(), signal.SIGINT)  # the trainer's handler: stop with a checkpoint, at iteration 0
        return out

    monkeypatch.setattr(Evaluator, "run_evaluation", ctrl_c_during_the_first_evaluation)
    folder = str(tmp_path / "run")
    with pytest.raises(KeyboardInterrupt):
        train(small_kwargs("SAC", max_iteration=20, save_folder=folder))
    assert load_checkpoint(folder)["iteration"] == 0
    monkeypatch.undo()
    train(small_kwargs("SAC", max_iteration=20, save_folder=folder, resume_from=folder))
    assert [int(r["iteration"]) for r in _rows(folder, "evaluation.csv")] == [0, 20]



def test_a_stop_by_signal_is_a_plain_keyboard_interrupt():
    # uncaught, Python exits 130 for a KeyboardInterrupt and 1 (with a traceback) for a subclass of it: scripts that
    # call train() directly (the benchmarks) kept the usual status only with a plain one
    import subprocess
    import sys

    from gops_dsacd.trainer.off_serial_trainer import training_stopped

    exc = training_stopped(signal.SIGTERM)
    assert type(exc) is KeyboardInterrupt and exc.signum == signal.SIGTERM
    code = "from gops_dsacd.trainer.off_serial_trainer import training_stopped; raise training_stopped(15)"
    # Python ends itself with SIGINT: a shell shows 130, subprocess -2
    assert subprocess.run([sys.executable, "-c", code], capture_output=True).returncode in (130, -signal.SIGINT)


def test_a_non_finite_running_statistic_stops_the_run_and_the_checkpoint_stays_finite(small_kwargs, monkeypatch):
    """The NaN guard read parameters only: an inf in DSAC-T's mean_std buffer reached the 'last good' checkpoint,
    which then could not resume. It also keeps this session's training time (it was saved as 0)."""
    from gops_dsacd.algorithm.dsact import DSACT

    original = DSACT.local_update

    def poisoned(self, data, iteration):
        info = original(self, data, iteration)
        if iteration == 24:
            self.networks.mean_std1.fill_(float("inf"))
        return info

    monkeypatch.setattr(DSACT, "local_update", poisoned)
    kw = small_kwargs("DSACT", checkpoint_interval=10, log_save_interval=5)
    with pytest.raises(NonFiniteError, match=r"non-finite .*mean_std1"):
        train(kw)
    state = load_checkpoint(kw["save_folder"])
    assert state["iteration"] <= 24 and state["elapsed_s"] > 0.01
    assert all(torch.isfinite(v).all() for v in state["alg"]["networks"].values() if v.is_floating_point())
    monkeypatch.setattr(DSACT, "local_update", original)
    assert train(parse_args({}, ["--resume", kw["save_folder"]]))["iteration"] == 40


def test_a_resume_from_a_checkpoint_of_iteration_zero_logs_no_row_twice(small_kwargs, monkeypatch):
    """A NaN before the first checkpoint leaves the good state of iteration 0; its resume used to append every
    evaluation row after 0 again (RunLog took a start at 0 for a fresh run)."""
    from gops_dsacd.algorithm.sac import SAC

    original = _nan_loss_at(monkeypatch, SAC, 5)
    kw = small_kwargs("SAC", eval_interval=2, log_save_interval=10, checkpoint_interval=20, max_iteration=10)
    with pytest.raises(NonFiniteError):
        train(kw)
    assert load_checkpoint(kw["save_folder"])["iteration"] == 0
    monkeypatch.setattr(SAC, "local_update", original)
    train(parse_args({}, ["--resume", kw["save_folder"]]))
    assert [int(r["iteration"]) for r in _rows(kw["save_folder"], "evaluation.csv")] == [0, 2, 4, 6, 8, 10]


def test_sigterm_in_the_warm_up_stops_there_with_a_checkpoint(small_kwargs, monkeypatch):
    """A long warm-up (300 000 samples for Humanoid) outlasted a scheduler's SIGTERM grace period."""
    from gops_dsacd.trainer.sampler.off_sampler import OffSampler

    original, calls = OffSampler.sample, []

    def sample(self, *args, **kwargs):
        calls.append(kwargs.get("random_action", False))
        if len(calls) == 3:
            os.kill(os.getpid(), signal.SIGTERM)
        return original(self, *args, **kwargs)

    monkeypatch.setattr(OffSampler, "sample", sample)
    kw = small_kwargs("SAC", buffer_warm_size=2000)
    with pytest.raises(KeyboardInterrupt):
        train(kw)
    assert len(calls) == 3 and load_checkpoint(kw["save_folder"])["iteration"] == 0
    monkeypatch.undo()
    assert train(parse_args({}, ["--resume", kw["save_folder"]]))["iteration"] == 40


def test_a_failed_write_of_new_best_networks_keeps_the_old_ones(small_kwargs, monkeypatch):
    import gops_dsacd.trainer.off_serial_trainer as trainer_module
    from gops_dsacd.trainer.evaluator.evaluator import Evaluator

    real_eval, real_save, returns = Evaluator.run_evaluation, trainer_module.torch_save_atomic, iter([-5.0, -1.0])

    def improving(self, *args, **kwargs):
        out = real_eval(self, *args, **kwargs)
        return {**out, "TAR": next(returns)}

    def save(obj, path):
        if path.endswith("apprfunc_20_opt.pkl"):
            raise OSError(28, "No space left on device")
        return real_save(obj, path)

    monkeypatch.setattr(Evaluator, "run_evaluation", improving)
    monkeypatch.setattr(trainer_module, "torch_save_atomic", save)
    kw = small_kwargs("SAC", max_iteration=20)
    with pytest.raises(OSError, match="No space"):
        train(kw)
    best = os.path.join(kw["save_folder"], "apprfunc", "apprfunc_0_opt.pkl")
    assert os.path.isfile(best) and torch.load(best, weights_only=False)  # the previous best is there and loads


def test_a_damaged_checkpoint_and_a_gone_warm_start_file(small_kwargs, tmp_path, monkeypatch):
    from gops_dsacd.utils.policy_runner import find_apprfunc

    first = small_kwargs("SAC", max_iteration=20)
    train(first)
    warm = str(tmp_path / "warm.pkl")
    os.replace(find_apprfunc(first["save_folder"], "last"), warm)
    kw = small_kwargs("SAC", max_iteration=20, ini_network_dir=warm, save_folder=str(tmp_path / "warm_run"))
    train(kw)
    os.remove(warm)  # the resume takes its checkpoint's networks: the warm-start file is not needed any more
    assert train(parse_args({}, ["--resume", kw["save_folder"], "--max_iteration", "30"]))["iteration"] == 30
    with open(checkpoint_path(kw["save_folder"]), "rb") as f:
        whole = f.read()
    with open(checkpoint_path(kw["save_folder"]), "wb"):
        pass  # what a power loss could leave before checkpoints were flushed
    with pytest.raises(ConfigError, match="cannot be read .*the file is damaged") as err:
        load_checkpoint(kw["save_folder"])
    apprfunc = os.path.join(kw["save_folder"], "apprfunc")  # where the run's networks still are, and how to use them
    assert f"networks are in {apprfunc}: a new run can start from them with ini_network_dir=" in str(err.value)
    with open(checkpoint_path(kw["save_folder"]), "wb") as f:
        f.write(whole[:len(whole) // 2])  # a copy cut short: torch's reader raised a bare OSError (EINVAL)
    with pytest.raises(ConfigError, match=r"cannot be read \(\w+: [^\n]+\); the file is damaged"):
        load_checkpoint(kw["save_folder"])
    import errno

    def io_error(*args, **kwargs):  # the disk or an NFS mount, not the file: not called damaged (diff review)
        raise OSError(errno.EIO, "Input/output error")

    monkeypatch.setattr(torch, "load", io_error)
    with pytest.raises(OSError, match="Input/output error"):
        load_checkpoint(kw["save_folder"])


def test_a_non_finite_evaluation_return_warns(small_kwargs, monkeypatch):
    from gops_dsacd.trainer.evaluator.evaluator import Evaluator

    real = Evaluator.run_evaluation
    monkeypatch.setattr(Evaluator, "run_evaluation",
                        lambda self, *a, **k: {**real(self, *a, **k), "TAR": float("nan")})
    with pytest.warns(RuntimeWarning, match=r"evaluation at iteration 0: the average return is nan"):
        train(small_kwargs("SAC", max_iteration=20))


def test_a_failing_learning_curve_plot_does_not_hide_the_error_that_stopped_training(small_kwargs, monkeypatch):
    import gops_dsacd.trainer.off_serial_trainer as trainer_module
    from gops_dsacd.algorithm.sac import SAC

    def full_disk(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(trainer_module, "plot_learning_curve", full_disk)
    _nan_loss_at(monkeypatch, SAC, 7)
    with pytest.warns(RuntimeWarning, match="could not write the logs or learning_curve.png"):
        with pytest.raises(NonFiniteError, match="loss_critic at iteration 7"):
            train(small_kwargs("SAC"))


def test_a_full_disk_ends_the_script_with_one_line_naming_the_file(small_kwargs, monkeypatch, capsys):
    import gops_dsacd.trainer.off_serial_trainer as trainer_module
    from gops_dsacd.train import main

    real = trainer_module.torch_save_atomic

    def save(obj, path):
        if os.path.basename(path) == "apprfunc_20.pkl":
            raise OSError(28, "No space left on device", path)
        return real(obj, path)

    monkeypatch.setattr(trainer_module, "torch_save_atomic", save)
    kw = small_kwargs("SAC", max_iteration=40, checkpoint_interval=10)
    with pytest.raises(SystemExit, match=r"cannot write .*apprfunc_20.pkl \(No space left on device\); the "
                                         r"checkpoint on disk is from iteration 10"):
        main(kw, [])


def test_a_lost_ray_actor_ends_the_script_with_its_one_line_not_rays_traceback(small_kwargs, monkeypatch):
    """The trainer's message (which actor, the iteration, the checkpoint kept) came under Ray's chained traceback."""
    import gops_dsacd.train as train_module
    from gops_dsacd.trainer.ray_actors import BufferActorLostError

    class Lost:
        def train(self):
            try:
                raise RuntimeError("ray's own error")
            except RuntimeError as ray_error:
                raise BufferActorLostError("replay-buffer actor 0 was lost (RayActorError) at iteration 30; the last "
                                           "checkpoint is kept at x/checkpoint.pt (iteration 20)") from ray_error

    monkeypatch.setattr(train_module, "build", lambda args: Lost())
    with pytest.raises(SystemExit, match=r"^training stopped: replay-buffer actor 0 was lost .* \(iteration 20\)$") \
            as stop:
        train_module.main(small_kwargs("SAC"), [])
    assert stop.value.__cause__ is None and stop.value.__suppress_context__

    def lost_on_resume(args):  # a Ray trainer's actor lost while its checkpoint loads: inside build (diff review)
        raise BufferActorLostError("replay-buffer actor 0 was lost (RayActorError): its transitions are gone")

    monkeypatch.setattr(train_module, "build", lost_on_resume)
    with pytest.raises(SystemExit, match=r"^error: replay-buffer actor 0 was lost") as stop:
        train_module.main(small_kwargs("SAC"), [])
    assert stop.value.__suppress_context__


def test_in_a_log_file_the_progress_bar_writes_lines_and_ends_on_the_last_evaluation(small_kwargs, capfd):
    """Not a terminal: tqdm's carriage returns kept the whole run on one line, set_postfix redrew at every log row
    (not per 30 s), and the bar ended on an older evaluation than evaluation.csv's last (the off-schedule one)."""
    import csv

    kw = small_kwargs("SAC", max_iteration=25, eval_interval=10, progress_bar=True)
    train(kw)
    err = capfd.readouterr().err
    bars = [line for line in err.splitlines() if "25/25" in line or "/25 [" in line]
    assert "\r" not in err and bars, err[-500:]
    with open(os.path.join(kw["save_folder"], "evaluation.csv")) as f:
        last = list(csv.DictReader(f))[-1]
    assert last["iteration"] == "25" and f"TAR={float(last['TAR']):.1f}" in bars[-1]
    assert len(bars) <= 3  # the first line, the final one (30 s apart at most once here)


def test_in_a_log_file_the_bar_is_redrawn_no_more_often_than_every_30_s():
    """tqdm's monitor thread redrew a bar after its default maxinterval of 10 s, so a log file got a line every 10
    to 20 s against the README's 30 (measured: lines at 30, 50, 60, 80, 90 s). In a terminal it redraws in place."""
    from gops_dsacd.trainer.off_serial_trainer import progress_bar

    log, terminal = progress_bar(10, 0, "t", tty=False), progress_bar(10, 0, "t", tty=True)
    try:
        assert log.mininterval == log.maxinterval == 30.0
        assert terminal.mininterval == 0.1 and terminal.maxinterval == 10.0
    finally:
        log.close()
        terminal.close()


def test_checkpoint_rng_keeps_only_the_training_gpus_state_and_resumes_where_fewer_gpus_are_visible(monkeypatch):
    """A checkpoint saved every visible GPU's RNG state; resumed where fewer were visible, set_rng_state_all raised
    IndexError (no GPU here: torch.cuda's calls are stood in for). A CPU run on a GPU host does not start CUDA."""
    from gops_dsacd.trainer import checkpoint as ck

    calls = []
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "is_initialized", lambda: False)
    monkeypatch.setattr(torch.cuda, "get_rng_state", lambda *a: calls.append(("get", a)) or torch.tensor([7]))
    monkeypatch.setattr(torch.cuda, "get_rng_state_all", lambda: calls.append(("get_all",)) or [torch.tensor([7])] * 2)
    monkeypatch.setattr(torch.cuda, "set_rng_state", lambda state, *a: calls.append(("set", int(state[0]), a)))
    monkeypatch.setattr(torch.cuda, "current_device", lambda: 1)
    assert "cuda_device" not in ck.rng_states() and calls == []  # CUDA unused: not touched
    monkeypatch.setattr(torch.cuda, "is_initialized", lambda: True)
    states = ck.rng_states()
    assert torch.equal(states["cuda_device"], torch.tensor([7])) and calls == [("get", ())]
    calls.clear()
    ck.set_rng_states(states)
    assert calls == [("set", 7, ())]
    calls.clear()
    old = {k: v for k, v in states.items() if k != "cuda_device"}
    ck.set_rng_states({**old, "cuda": [torch.tensor([3]), torch.tensor([4])]})  # saved on a 2-GPU host
    assert calls == [("set", 4, ())]
    calls.clear()
    monkeypatch.setattr(torch.cuda, "current_device", lambda: 2)  # that device's state was never saved
    ck.set_rng_states({**old, "cuda": [torch.tensor([3]), torch.tensor([4])]})
    assert calls == []

    def starts_cuda():
        raise AssertionError("current_device() starts CUDA")

    monkeypatch.setattr(torch.cuda, "is_initialized", lambda: False)  # a CPU run resuming an old GPU-host checkpoint
    monkeypatch.setattr(torch.cuda, "current_device", starts_cuda)
    ck.set_rng_states({**old, "cuda": [torch.tensor([3]), torch.tensor([4])]})
    assert calls == [("set", 3, ())]  # set_rng_state itself is lazy


def test_saved_network_files_hold_detached_cpu_tensors():
    from gops_dsacd.trainer.checkpoint import cpu_state_dict

    layer = torch.nn.Linear(2, 3)
    out = cpu_state_dict({**layer.state_dict(keep_vars=True), "note": "kept"})
    assert out["note"] == "kept" and all(out[k].device.type == "cpu" and not out[k].requires_grad
                                         for k in ("weight", "bias"))


def test_a_non_finite_transition_from_the_env_is_not_stored_and_the_clean_checkpoint_resumes(small_kwargs,
                                                                                             monkeypatch):
    """A NaN reward the env returned at iteration 23 sat in the buffer unsampled; the checkpoint of iteration 30
    was written with it, and every resume diverged again where it was drawn. Now the buffer refuses it and the
    run stops there, the checkpoint of iteration 20 kept (its buffer all finite) and resumable."""
    from gops_dsacd.trainer.sampler.off_sampler import OffSampler

    real = OffSampler.sample
    calls = {"n": 0}

    def poisoned(self, networks=None, random_action=False, device="cpu"):
        batch, info = real(self, networks, random_action=random_action, device=device)
        calls["n"] += not random_action  # the training loop's calls, one per iteration
        if calls["n"] == 24:  # iteration 23
            batch["rew"][1] = float("nan")
        return batch, info

    monkeypatch.setattr(OffSampler, "sample", poisoned)
    kw = small_kwargs("SAC", checkpoint_interval=10, log_save_interval=5)
    with pytest.raises(NonFiniteError, match=r"non-finite transition at iteration 23: field 'rew' holds a "
                                             r"non-finite value in row 1 .*last checkpoint kept .*iteration 20"):
        train(kw)
    state = load_checkpoint(kw["save_folder"])
    assert state["iteration"] == 20
    size = state["buffer"]["size"]
    assert all(np.isfinite(np.asarray(v)[:size]).all() for k, v in state["buffer"]["data"].items())
    monkeypatch.setattr(OffSampler, "sample", real)
    assert train(parse_args({}, ["--resume", kw["save_folder"]]))["iteration"] == 40


def test_the_buffer_refuses_a_non_finite_transition_and_stores_nothing_of_its_batch():
    from gops_dsacd.trainer.buffer.replay_buffer import NonFiniteTransitionError, ReplayBuffer

    buf = ReplayBuffer(obsv_dim=2, action_dim=1, buffer_max_size=10, seed=0)
    batch = {"obs": np.zeros((3, 2), np.float32), "act": np.zeros((3, 1), np.float32),
             "rew": np.zeros(3, np.float32), "obs2": np.zeros((3, 2), np.float32), "done": np.zeros(3, bool),
             "trunc": np.zeros(3, bool)}
    buf.add_batch(batch)
    bad = {**batch, "obs2": batch["obs2"].copy()}
    bad["obs2"][2, 1] = np.inf
    with pytest.raises(NonFiniteTransitionError, match=r"field 'obs2' .* row 2 .*\[0.0, inf\]"):
        buf.add_batch(bad)
    assert len(buf) == 3 and buf.ptr == 3


def test_a_nan_evaluation_return_before_a_nan_stop_is_no_best_of_the_resumed_run(small_kwargs, monkeypatch):
    """The good state's best_tar was max() of the kept returns, NaN when the first was NaN: no later return
    exceeds NaN, so the resumed run never wrote a new best file."""
    from gops_dsacd.algorithm.sac import SAC
    from gops_dsacd.trainer.evaluator.evaluator import Evaluator

    real = Evaluator.run_evaluation

    def first_nan(self, networks, iteration, device="cpu"):
        return {**real(self, networks, iteration, device), "TAR": float("nan") if iteration == 0 else
                float(iteration)}

    monkeypatch.setattr(Evaluator, "run_evaluation", first_nan)
    original = _nan_loss_at(monkeypatch, SAC, 9)
    kw = small_kwargs("SAC", eval_interval=2, log_save_interval=5, checkpoint_interval=100, max_iteration=14)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the NaN evaluation's own warning
        with pytest.raises(NonFiniteError):
            train(kw)
        assert load_checkpoint(kw["save_folder"])["best_tar"] == 4.0
        monkeypatch.setattr(SAC, "local_update", original)
        train(parse_args({}, ["--resume", kw["save_folder"]]))
    opt = glob.glob(os.path.join(kw["save_folder"], "apprfunc", "*_opt.pkl"))
    assert [os.path.basename(p) for p in opt] == ["apprfunc_14_opt.pkl"]


def test_an_infinite_adam_moment_stops_the_run_before_a_checkpoint_keeps_it(small_kwargs, monkeypatch):
    """Gradients of 1e21 (finite) overflow Adam's exp_avg_sq to inf while loss and parameters stay finite: the
    checkpoint kept the infinite moments and the weights they touch never moved again."""
    from gops_dsacd.algorithm.sac import SAC

    original = SAC.compute_gradients

    def huge(self, data, iteration):
        info, stats = original(self, data, iteration)
        if iteration == 12:
            for p in self.networks.q1.parameters():
                p.grad.mul_(1e21)
        return info, stats

    monkeypatch.setattr(SAC, "compute_gradients", huge)
    kw = small_kwargs("SAC", checkpoint_interval=10, log_save_interval=5)
    with pytest.raises(NonFiniteError, match=r"non-finite optimizer state of 'q1' at iteration 15"):
        train(kw)
    state = load_checkpoint(kw["save_folder"])
    assert state["iteration"] == 10
    for opt in state["alg"]["optimizers"].values():
        for s in opt["state"].values():
            assert all(torch.isfinite(v).all() for v in s.values() if torch.is_tensor(v))
    monkeypatch.setattr(SAC, "compute_gradients", original)
    assert train(parse_args({}, ["--resume", kw["save_folder"]]))["iteration"] == 40


def test_a_checkpoint_write_removes_the_temporary_files_of_killed_writers(tmp_path):
    folder = str(tmp_path)
    path = checkpoint_path(folder)
    os.makedirs(os.path.dirname(path))
    for name in (f"{path}.tmp999999", f"{path}.tmp12"):  # left by SIGKILLed writers
        open(name, "wb").write(b"x" * 10)
    open(f"{path}.tmpnotes", "w").write("a user's file")
    save_checkpoint(folder, {"iteration": 3})
    assert sorted(os.listdir(os.path.dirname(path))) == ["checkpoint.pt", "checkpoint.pt.tmpnotes"]
    assert load_checkpoint(folder)["iteration"] == 3


def test_resuming_a_finished_run_with_its_own_max_iteration_changes_nothing(small_kwargs, tmp_path, capsys):
    """It rewrote config.json with the overrides, the event files, the checkpoint and sessions.json, and trained no
    iteration (and a raised buffer_warm_size would have added random-action transitions)."""
    import hashlib
    kw = small_kwargs("SAC", max_iteration=6, eval_interval=3, save_folder=str(tmp_path / "r"))
    first = train(kw)

    def snapshot():
        out = {}
        for path in sorted(glob.glob(os.path.join(kw["save_folder"], "**"), recursive=True)):
            if os.path.isfile(path):
                with open(path, "rb") as f:
                    out[os.path.relpath(path, kw["save_folder"])] = hashlib.md5(f.read()).hexdigest()
        return out

    before = snapshot()
    again = train(parse_args({}, ["--resume", kw["save_folder"], "--value_learning_rate", "0.1"]))
    assert snapshot() == before
    assert again == first
    assert "finished; nothing was changed" in capsys.readouterr().err
    longer = train(parse_args({}, ["--resume", kw["save_folder"], "--max_iteration", "9"]))
    assert longer["iteration"] == 9  # a larger budget still continues it


def test_a_second_process_cannot_train_in_a_folder_that_one_trains_in(small_kwargs, tmp_path):
    """Two resumes of one run both trained, each wrote its own checkpoint and the TensorBoard history twice."""
    import subprocess
    import sys
    import textwrap
    kw = small_kwargs("SAC", max_iteration=4, save_folder=str(tmp_path / "r"))
    train(kw)
    holder = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import sys, time
        from gops_dsacd.utils.run_lock import RunFolderLock
        lock = RunFolderLock({kw['save_folder']!r})
        print("held", flush=True)
        sys.stdin.readline()
    """)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        events = sorted(os.listdir(kw["save_folder"]))
        with pytest.raises(ConfigError, match=rf"is being trained by another process \(pid {holder.pid}\)"):
            train(parse_args({}, ["--resume", kw["save_folder"], "--max_iteration", "8"]))
        assert sorted(os.listdir(kw["save_folder"])) == events
    finally:
        holder.communicate("\n", timeout=60)
    out = train(parse_args({}, ["--resume", kw["save_folder"], "--max_iteration", "8"]))  # free again: it ended
    assert out["iteration"] == 8
    again = train(parse_args({}, ["--resume", kw["save_folder"], "--max_iteration", "10"]))  # and after a run here
    assert again["iteration"] == 10


def test_a_new_run_into_a_folder_another_process_trains_in_is_refused_and_leaves_its_files(small_kwargs, tmp_path):
    """The loser of two new runs into one folder removed the winner's folder (its failure cleanup), after writing
    its own config.json over the winner's; a second new run was told to rm -r the folder of a running one."""
    import subprocess
    import sys
    import textwrap
    folder = str(tmp_path / "shared")
    holder = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import os, sys
        from gops_dsacd.utils.run_lock import RunFolderLock
        os.makedirs({folder!r})
        lock = RunFolderLock({folder!r})
        open(os.path.join({folder!r}, "config.json"), "w").write("{{}}")
        print("held", flush=True)
        sys.stdin.readline()
    """)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(ConfigError, match=rf"is being trained by another process \(pid {holder.pid}\)"):
            train(small_kwargs("SAC", max_iteration=2, save_folder=folder))
        assert open(os.path.join(folder, "config.json")).read() == "{}"  # the holder's, untouched
    finally:
        holder.communicate("\n", timeout=60)


def test_a_folder_this_process_holds_is_named_so_and_a_filesystem_without_flock_only_warns(small_kwargs, tmp_path,
                                                                                           monkeypatch):
    import errno
    import fcntl
    from gops_dsacd.utils.run_lock import RunFolderLock
    kw = small_kwargs("SAC", max_iteration=2, save_folder=str(tmp_path / "r"))
    train(kw)
    lock = RunFolderLock(kw["save_folder"])
    with pytest.raises(ConfigError, match="being trained by this process itself"):
        train(parse_args({}, ["--resume", kw["save_folder"], "--max_iteration", "4"]))
    lock.release()

    def no_flock(*a, **k):
        raise OSError(errno.ENOSYS, "Function not implemented")

    monkeypatch.setattr(fcntl, "flock", no_flock)  # Lustre without -o flock: the run must still train
    with pytest.warns(RuntimeWarning, match="cannot be locked .*nothing stops a second process"):
        out = train(parse_args({}, ["--resume", kw["save_folder"], "--max_iteration", "4"]))
    assert out["iteration"] == 4


def test_a_refused_or_failed_new_run_leaves_an_earlier_run_and_an_empty_folder_as_they_were(small_kwargs, tmp_path,
                                                                                            monkeypatch):
    """A Ctrl-C during the check of a folder that holds an earlier run sent that run to the failure cleanup (its
    files removed); a refused new run wrote its lock file into the earlier run's folder."""
    import gops_dsacd.train as train_module
    from gops_dsacd.trainer import checkpoint
    from gops_dsacd.utils.run_lock import LOCK_FILE
    kw = small_kwargs("SAC", max_iteration=2, save_folder=str(tmp_path / "earlier"))
    train(kw)
    os.remove(os.path.join(kw["save_folder"], LOCK_FILE))  # a run made before the lock existed
    before = sorted(os.listdir(kw["save_folder"]))
    with pytest.raises(ConfigError, match="already holds an earlier run"):
        train({**kw, "seed": 3})
    with monkeypatch.context() as m:
        m.setattr(checkpoint, "checkpoint_path", lambda folder: (_ for _ in ()).throw(KeyboardInterrupt()))
        with pytest.raises(KeyboardInterrupt):
            train({**kw, "seed": 3})
    assert sorted(os.listdir(kw["save_folder"])) == before  # nothing removed, no lock file added

    def plugin_error(*a, **k):
        raise ValueError("a plugin trainer that fails")

    for name, make in (("new", False), ("empty", True)):
        folder = str(tmp_path / name)
        if make:
            os.makedirs(folder)
        with monkeypatch.context() as m:
            m.setattr(train_module, "create_trainer", plugin_error)
            with pytest.raises(ValueError, match="a plugin trainer that fails"):
                train(small_kwargs("SAC", max_iteration=2, save_folder=folder))
        assert os.path.isdir(folder) is make and (not make or set(os.listdir(folder)) <= {LOCK_FILE})
        assert train(small_kwargs("SAC", max_iteration=2, save_folder=folder))["iteration"] == 2  # a rerun trains


def test_a_run_whose_networks_compile_says_so_before_its_progress_bar(small_kwargs, tmp_path, capsys, monkeypatch):
    """The bar read 1/300 [01:26<7:10:14] while the chain compiled, with nothing saying why (researcher review).
    Said only where something compiles: the flag on, a batch of COMPILE_MIN_ROWS rows or more, a working compiler
    (it was said for a batch of 32 with compiling off; diff review). The compile itself is stood in for."""
    import gops_dsacd.apprfunc.diffusion_net as dn

    monkeypatch.setattr(dn.COMPILED_CHAIN, "compiled", dn._chain, raising=False)  # eager: no minutes of compiling
    monkeypatch.setattr(dn, "COMPILE_MIN_ROWS", 32)
    small = dict(max_iteration=2, policy_hidden_sizes=[16], policy_num_steps=3, entropy_num_samples=8)
    train(small_kwargs("DACER", policy_compile_chain=True, save_folder=str(tmp_path / "compiled"), **small))
    assert ("DACER on gym_pendulum: the first updates compile the diffusion chains (torch.compile: a minute or "
            "more on a CPU") in capsys.readouterr().out
    for name, over in (("off", dict(policy_compile_chain=False)), ("small", dict(replay_batch_size=16)),
                       ("broken", {})):
        if name == "broken":
            monkeypatch.setattr(dn.COMPILED_CHAIN, "error", "no compiler here")
        train(small_kwargs("DACER", **{"policy_compile_chain": True, **over}, save_folder=str(tmp_path / name),
                           **small))
        assert "the first updates compile" not in capsys.readouterr().out, name


def test_a_budget_below_the_evaluation_and_save_intervals_says_so(small_kwargs, capsys):
    """A script's max_iteration cut on the command line below eval_interval gave a learning curve of two points
    (iteration 0 and the end), without a word (review finding)."""
    train(small_kwargs("SAC", max_iteration=20, eval_interval=50, apprfunc_save_interval=10))
    out = capsys.readouterr().out
    assert ("SAC on gym_pendulum: no evaluations (eval_interval 50) between iteration 0 and the end, max_iteration "
            "20; lower the interval for more") in out and "apprfunc_save_interval" not in out
    assert "no training-log row" not in out  # its log rows are written
    kw = small_kwargs("SAC", max_iteration=20, eval_interval=10, apprfunc_save_interval=10)
    kw["save_folder"] += "_2"
    train(kw)
    assert "lower the interval" not in capsys.readouterr().out
    # a resume within the last interval: not said (it came on nearly every resume; diff review)
    train(parse_args({}, ["--resume", kw["save_folder"], "--max_iteration", "25"]))
    assert "lower the interval" not in capsys.readouterr().out
    # no log row at all wrote no train_log.csv, unsaid (plot_train_logs then failed; user review)
    kw = small_kwargs("SAC", max_iteration=20, eval_interval=10, log_save_interval=25)
    kw["save_folder"] += "_3"
    train(kw)
    assert ("SAC on gym_pendulum: no training-log row (log_save_interval 25 > max_iteration 20): train_log.csv and "
            "the TensorBoard losses stay empty; lower log_save_interval for some") in capsys.readouterr().out
    assert not os.path.exists(os.path.join(kw["save_folder"], "train_log.csv"))
