"""Every example_train script runs two iterations with command-line overrides; example_run runs a trained folder."""
import glob
import os
import runpy
import sys
import warnings

import pytest

from tests.conftest import ROOT

SCRIPTS = sorted(glob.glob(os.path.join(ROOT, "example_train", "*", "*.py")))


def test_there_is_a_script_per_algorithm_and_task():
    names = {os.path.basename(p) for p in SCRIPTS}
    for alg, net in (("sac", "mlp"), ("td3", "mlp"), ("dsact", "mlp"), ("dacer", "diffusion"),
                     ("dsac_d", "diffusion")):
        for task in ("humanoid", "ant", "halfcheetah", "walker2d", "inverteddoublependulum", "hopper", "pusher",
                     "reacher", "swimmer", "pendulum"):
            assert f"{alg}_{net}_{task}_offserial.py" in names


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: os.path.relpath(p, ROOT))
def test_example_runs_two_iterations(script, tmp_path, monkeypatch):
    # the MuJoCo DSAC-D and DACER scripts compile their chains; two iterations would spend minutes compiling
    monkeypatch.setattr("gops_dsacd.apprfunc.diffusion_net.COMPILE_MIN_ROWS", 10 ** 9)
    folder = tmp_path / "run"
    monkeypatch.setattr(sys, "argv", [script, "--max_iteration", "2", "--buffer_warm_size", "40",
                                      "--replay_batch_size", "16", "--buffer_max_size", "1000",
                                      "--max_episode_steps", "15", "--num_eval_episode", "1", "--eval_interval", "1",
                                      "--progress_bar", "false", "--save_folder", str(folder)])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        runpy.run_path(script, run_name="__main__")
    assert (folder / "config.json").is_file() and (folder / "apprfunc" / "apprfunc_2.pkl").is_file()
    assert (folder / "checkpoint" / "checkpoint.pt").is_file()


def test_policy_runner_writes_plots_and_csv(tmp_path, small_kwargs):
    from gops_dsacd.train import train

    run = runpy.run_path(os.path.join(ROOT, "example_run", "run_policy.py"))
    folder = train(small_kwargs("DSACT"))["save_folder"]
    out = run["main"]([folder, "--episodes", "2", "--iteration", "last", "--out", str(tmp_path / "out")])
    assert len(out["returns"]) == 2 and all(r < 0 for r in out["returns"])
    for name in ("returns.csv", "returns.png", "states.png", "actions.png", "episode_1_states.csv",
                 "episode_1_actions.csv"):
        assert (tmp_path / "out" / name).is_file(), name
    with open(tmp_path / "out" / "episode_0_states.csv") as f:
        assert len(f.readlines()) == 201  # header + Pendulum's 200 steps
    with pytest.raises(FileNotFoundError, match="saved iterations"):
        run["main"]([folder, "--iteration", "999"])
