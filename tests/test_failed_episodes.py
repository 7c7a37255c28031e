"""eval_failure_keys (failed evaluation episodes counted from step-info flags) and best_network_criterion."""
import csv
import glob
import os

import pytest
import torch

from gops_dsacd.trainer.checkpoint import load_checkpoint
from gops_dsacd.trainer.evaluator.evaluator import Evaluator
from gops_dsacd.train import train
from gops_dsacd.utils.cli import parse_args, parse_set_overrides
from gops_dsacd.utils.config import ConfigError, validate_config


class ConstantActions(torch.nn.Module):
    """Networks that always take one action (in the wrapper's [-1, 1] units)."""

    def __init__(self, action):
        super().__init__()
        self.action = torch.as_tensor(action, dtype=torch.float32)

    def act(self, obs, deterministic=True):
        return self.action.expand(obs.shape[0], -1)


def _evaluator(**over):
    kw = dict(env_id="veh_meeting_static_obstacle", num_eval_episode=3, seed=0, record_value_bias=False,
              eval_failure_keys=["collision", "off_road"])
    kw.update(over)
    return Evaluator(**kw)


def test_driving_straight_at_the_obstacle_fails_every_episode_by_collision():
    result = _evaluator().run_evaluation(ConstantActions([0.0, 0.0]), iteration=0)
    assert result["failed_episodes"] == result["collision_episodes"] == 3
    assert result["off_road_episodes"] == 0


def test_steering_hard_off_the_road_fails_by_leaving_it():
    result = _evaluator().run_evaluation(ConstantActions([1.0, 0.0]), iteration=0)
    assert result["failed_episodes"] == 3 and result["off_road_episodes"] >= 1


def test_without_failure_keys_the_result_has_no_counts():
    result = _evaluator(eval_failure_keys=[]).run_evaluation(ConstantActions([0.0, 0.0]), iteration=0)
    assert not [k for k in result if k.endswith("_episodes")]


def test_a_key_the_step_info_lacks_is_named_with_the_keys_it_has():
    with pytest.raises(KeyError, match="'colision'.*collision"):
        _evaluator(eval_failure_keys=["colision"]).run_evaluation(ConstantActions([0.0, 0.0]), iteration=0)


def test_fewest_failures_without_failure_keys_is_refused_naming_both():
    with pytest.raises(ConfigError, match="best_network_criterion='fewest_failures'.*eval_failure_keys"):
        validate_config({"best_network_criterion": "fewest_failures", "eval_failure_keys": []})
    with pytest.raises(ConfigError, match="best_network_criterion.*'fastest'"):
        validate_config({"best_network_criterion": "fastest"})
    with pytest.raises(ConfigError, match="eval_failure_keys.*each once"):
        validate_config({"eval_failure_keys": ["collision", "collision"]})
    with pytest.raises(ConfigError, match="eval_failure_keys.*a list of strings"):
        validate_config({"eval_failure_keys": "collision"})
    with pytest.raises(ConfigError, match="eval_failure_keys.*none named 'failed'"):
        validate_config({"eval_failure_keys": ["collision", "failed"]})  # its count would be the total's column


def test_the_relation_is_checked_on_the_whole_config_not_on_each_override(small_kwargs):
    """--set gives one key at a time: the criterion before its keys was refused, as if the keys were empty."""
    sets = parse_set_overrides(["best_network_criterion=fewest_failures", "eval_failure_keys=collision"], {})
    assert sets == {"best_network_criterion": "fewest_failures", "eval_failure_keys": ["collision"]}
    with pytest.raises(ConfigError, match="best_network_criterion='fewest_failures' with eval_failure_keys=\\[\\]"):
        train(small_kwargs("SAC", best_network_criterion="fewest_failures"))  # the default keys: none


def test_the_command_line_takes_a_comma_separated_list_of_keys():
    args = parse_args({"env_id": "gym_pendulum"}, ["--eval_failure_keys", "collision,off_road",
                                                   "--best_network_criterion", "fewest_failures"])
    assert args["eval_failure_keys"] == ["collision", "off_road"]
    assert args["best_network_criterion"] == "fewest_failures"


def test_a_misspelt_failure_key_stops_the_run_before_its_folder_exists(small_kwargs, tmp_path):
    kw = small_kwargs("SAC", eval_failure_keys=["colision"], save_folder=str(tmp_path / "run"))
    with pytest.raises(ConfigError, match=r"eval_failure_keys \['colision'\].*gym_pendulum.*raw_reward"):
        train(kw)
    assert not os.path.exists(tmp_path / "run")
    kw = small_kwargs("SAC", eval_failure_keys=["colision"], env_kwargs={"g": 9.0}, save_folder=str(tmp_path / "g"))
    with pytest.raises(ConfigError) as raised:
        train(kw)
    assert not getattr(raised.value, "__notes__", None)  # env_kwargs are not at fault: no note blames them


def test_an_evaluator_that_counts_no_failures_is_said_once(small_kwargs, monkeypatch):
    real = Evaluator.run_evaluation

    def uncounted(self, networks, iteration, device="cpu"):
        return {k: v for k, v in real(self, networks, iteration, device).items() if not k.endswith("_episodes")}

    monkeypatch.setattr(Evaluator, "run_evaluation", uncounted)
    with pytest.warns(RuntimeWarning, match="counts no failed_episodes") as caught:
        train(small_kwargs("SAC", best_network_criterion="fewest_failures", **RANKED))
    assert sum("counts no failed_episodes" in str(w.message) for w in caught) == 1


def _scripted(monkeypatch, outcomes):
    """Evaluator.run_evaluation gives the scripted (return, failed episodes) of each iteration."""
    real = Evaluator.run_evaluation

    def scripted(self, networks, iteration, device="cpu"):
        tar, failed = outcomes.get(iteration, (-50.0, 1))
        return {**real(self, networks, iteration, device), "TAR": tar, "failed_episodes": failed}

    monkeypatch.setattr(Evaluator, "run_evaluation", scripted)


def _best_files(folder):
    return sorted(os.path.basename(p) for p in glob.glob(os.path.join(folder, "apprfunc", "*_opt.pkl")))


# any step-info key will do for the trainer's ranking: the scripted evaluations set the counts
RANKED = dict(eval_failure_keys=["raw_reward"], eval_interval=10, max_iteration=40)
OUTCOMES = {0: (-90.0, 3), 10: (-10.0, 2), 20: (-30.0, 0), 30: (-20.0, 0), 40: (-5.0, 1)}


def test_by_return_the_best_networks_are_those_of_the_highest_return(small_kwargs, monkeypatch):
    _scripted(monkeypatch, OUTCOMES)
    out = train(small_kwargs("SAC", **RANKED))
    assert _best_files(out["save_folder"]) == ["apprfunc_40_opt.pkl"] and out["best_TAR"] == -5.0
    assert out["best_failed_episodes"] is None


def test_by_fewest_failures_the_best_are_the_highest_return_of_the_fewest_failures(small_kwargs, monkeypatch,
                                                                                   capsys):
    _scripted(monkeypatch, OUTCOMES)
    out = train(small_kwargs("SAC", best_network_criterion="fewest_failures", **RANKED))
    assert _best_files(out["save_folder"]) == ["apprfunc_30_opt.pkl"]
    assert out["best_TAR"] == -20.0 and out["best_failed_episodes"] == 0
    assert "best evaluation return -20 (of the fewest failed episodes: 0)" in capsys.readouterr().out
    with open(os.path.join(out["save_folder"], "evaluation.csv")) as f:
        assert [int(r["failed_episodes"]) for r in csv.DictReader(f)] == [3, 2, 0, 0, 1]


def test_the_progress_bar_shows_the_best_networks_failed_episodes(small_kwargs, monkeypatch, capfd, tmp_path):
    _scripted(monkeypatch, OUTCOMES)
    train(small_kwargs("SAC", best_network_criterion="fewest_failures", progress_bar=True, **RANKED))
    assert "best=-20.0 (0 failed)" in capfd.readouterr().err
    by_return = small_kwargs("SAC", progress_bar=True, save_folder=str(tmp_path / "by_return"), **RANKED)
    train(by_return)  # no count beside the best
    err = capfd.readouterr().err
    assert "best=-5.0" in err and "failed)" not in err


def test_a_resumed_run_ranks_its_new_evaluations_against_the_checkpoints_fewest_failures(small_kwargs, monkeypatch):
    _scripted(monkeypatch, {0: (-90.0, 3), 10: (-40.0, 0), 20: (-60.0, 2)})
    kw = small_kwargs("SAC", best_network_criterion="fewest_failures", **{**RANKED, "max_iteration": 20})
    train(kw)
    state = load_checkpoint(kw["save_folder"])
    assert state["best_tar"] == -40.0 and state["best_failures"] == 0
    _scripted(monkeypatch, {30: (-1.0, 1), 40: (-45.0, 0)})  # a higher return with a failure is no better
    train(parse_args({}, ["--resume", kw["save_folder"], "--max_iteration", "40"]))
    assert _best_files(kw["save_folder"]) == ["apprfunc_10_opt.pkl"]


def test_a_nan_stop_keeps_the_fewest_failures_of_the_evaluations_it_keeps(small_kwargs, monkeypatch):
    """The last good state's best is ranked again over the kept rows, by the run's criterion."""
    from gops_dsacd.algorithm.sac import SAC
    from gops_dsacd.trainer.off_serial_trainer import NonFiniteError

    _scripted(monkeypatch, {0: (-90.0, 3), 2: (-10.0, 2), 4: (-30.0, 0), 6: (-5.0, 0), 8: (-1.0, 0)})
    original = SAC.local_update

    def poisoned(self, data, it):
        info = original(self, data, it)
        if it == 9:
            info["loss_critic"] = float("nan")
        return info

    monkeypatch.setattr(SAC, "local_update", poisoned)
    kw = small_kwargs("SAC", best_network_criterion="fewest_failures", eval_failure_keys=["raw_reward"],
                      eval_interval=2, log_save_interval=5, checkpoint_interval=100, max_iteration=14)
    with pytest.raises(NonFiniteError):
        train(kw)
    state = load_checkpoint(kw["save_folder"])  # the good state is at 5: evaluations 0, 2 and 4 are kept
    assert state["iteration"] == 5 and state["best_tar"] == -30.0 and state["best_failures"] == 0
    assert _best_files(kw["save_folder"]) == ["apprfunc_4_opt.pkl"]


def test_the_failure_counts_reach_tensorboard(small_kwargs, monkeypatch):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    _scripted(monkeypatch, OUTCOMES)
    out = train(small_kwargs("SAC", **RANKED))
    acc = EventAccumulator(out["save_folder"])
    acc.Reload()
    points = acc.Scalars("Evaluation/7. Failed episodes-RL iter")
    assert [(p.step, p.value) for p in points] == [(0, 3), (10, 2), (20, 0), (30, 0), (40, 1)]
