"""Every example_train script runs two iterations with command-line overrides; example_run runs a trained folder."""
import csv
import glob
import json
import os
import re
import runpy
import sys
import warnings

import numpy as np
import pytest
import torch

from tests.conftest import ROOT

SCRIPTS = sorted(glob.glob(os.path.join(ROOT, "example_train", "*", "*.py")))


def test_there_is_a_script_per_algorithm_and_task():
    names = {os.path.basename(p) for p in SCRIPTS}
    for alg, net in (("sac", "mlp"), ("td3", "mlp"), ("dsact", "mlp"), ("dacer", "diffusion"),
                     ("dsac_d", "diffusion")):
        for task in ("humanoid", "ant", "halfcheetah", "walker2d", "inverteddoublependulum", "hopper", "pusher",
                     "reacher", "swimmer", "pendulum"):
            assert f"{alg}_{net}_{task}_offserial.py" in names


def test_every_script_writes_out_the_algorithm_keys_that_config_json_does_not_record_from_defaults():
    """The scripts spell out the keys users edit most (config.json records the defaults of the others too)."""
    for script in SCRIPTS:
        kwargs = runpy.run_path(script)["KWARGS"]
        need = ["gamma", "tau", "delay_update"]
        if kwargs["algorithm"] in ("SAC", "DSACT", "DACER", "DSACD"):
            need += ["alpha", "auto_alpha"]
        if kwargs["algorithm"] in ("DSACT", "DACER", "DSACD"):
            need += ["next_action_policy"]
        if kwargs["algorithm"] in ("DACER", "DSACD") or kwargs.get("policy_func_type") == "DIFFUSION":
            need += ["explore_noise_scale", "target_entropy_scale", "delay_alpha_update", "entropy_num_samples",
                     "entropy_num_components"]
        assert [k for k in need if k not in kwargs] == [], os.path.relpath(script, ROOT)


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: os.path.relpath(p, ROOT))
def test_example_runs_two_iterations(script, tmp_path, monkeypatch):
    # the MuJoCo DSAC-D and DACER scripts compile their chains; two iterations would spend minutes compiling
    monkeypatch.setattr("gops_dsacd.apprfunc.diffusion_net.COMPILE_MIN_ROWS", 10 ** 9)
    folder = tmp_path / "run"
    # bias_time_limit "exclude": with "auto" the evaluator rolls each 15-step episode on for ~690 steps to
    # bootstrap the value bias, 3 to 6 s of batch-1 diffusion chains per script (tests/test_value_bias.py has it)
    monkeypatch.setattr(sys, "argv", [script, "--max_iteration", "2", "--buffer_warm_size", "40",
                                      "--replay_batch_size", "16", "--buffer_max_size", "1000",
                                      "--max_episode_steps", "15", "--num_eval_episode", "1", "--eval_interval", "1",
                                      "--bias_time_limit", "exclude", "--progress_bar", "false",
                                      "--save_folder", str(folder)])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        runpy.run_path(script, run_name="__main__")
    assert (folder / "config.json").is_file() and (folder / "apprfunc" / "apprfunc_2.pkl").is_file()
    assert (folder / "checkpoint" / "checkpoint.pt").is_file()


def test_policy_runner_writes_plots_and_csv(tmp_path, small_kwargs, capsys):
    from gops_dsacd.train import train

    run = runpy.run_path(os.path.join(ROOT, "example_run", "run_policy.py"))
    folder = train(small_kwargs("DSACT"))["save_folder"]
    out = run["main"]([folder, "--episodes", "2", "--iteration", "last", "--out", str(tmp_path / "out")])
    # Pendulum's reward lies in [-16.3, 0] per step: 200 steps in [-3260, 0]; two seeded starts, two returns
    assert len(out["returns"]) == 2 and all(-3260 <= r <= 0 for r in out["returns"])
    assert out["returns"][0] != out["returns"][1]
    with open(tmp_path / "out" / "returns.csv") as f:
        assert [float(r["return"]) for r in csv.DictReader(f)] == pytest.approx(list(out["returns"]), rel=1e-6)
    for name in ("returns.csv", "returns.png", "states.png", "actions.png", "episode_1_states.csv",
                 "episode_1_actions.csv"):
        assert (tmp_path / "out" / name).is_file(), name
    with open(tmp_path / "out" / "episode_0_states.csv") as f:
        assert len(f.readlines()) == 201  # header + Pendulum's 200 steps
    with open(tmp_path / "out" / "episode_0_actions.csv") as f:
        rows = list(csv.DictReader(f))
    assert all(float(r["env_act_0"]) == pytest.approx(2.0 * float(r["act_0"]), abs=1e-5) for r in rows)  # [-2, 2]
    with pytest.raises(FileNotFoundError, match="saved iterations"):
        run["main"]([folder, "--iteration", "999"])
    assert (tmp_path / "out" / "returns.csv").read_text().splitlines()[1].startswith("0,")  # an integer episode
    det = run["main"]([folder, "--episodes", "1"])
    sto = run["main"]([folder, "--episodes", "1", "--stochastic"])
    assert sto["out_dir"] == det["out_dir"] + "_stochastic" and os.path.isdir(det["out_dir"])
    # a rerun with fewer episodes left episode_1_* beside a one-row returns.csv; --seed wrote over the default run
    run["main"]([folder, "--episodes", "1", "--iteration", "last", "--out", str(tmp_path / "out")])
    assert not (tmp_path / "out" / "episode_1_states.csv").exists()
    assert (tmp_path / "out" / "episode_0_states.csv").exists()
    # a rerun that fails after its first episode left the earlier run's returns.csv beside its own episode 0
    from gops_dsacd.utils import policy_runner
    real, calls = policy_runner.run_episode, []

    def fails_second(*a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError("a renderer that dies")
        return real(*a, **k)

    policy_runner.run_episode = fails_second
    try:
        with pytest.raises(RuntimeError, match="a renderer that dies"):
            run["main"]([folder, "--episodes", "2", "--iteration", "last", "--out", str(tmp_path / "out")])
    finally:
        policy_runner.run_episode = real
    assert not (tmp_path / "out" / "returns.csv").exists() and (tmp_path / "out" / "episode_0_states.csv").exists()
    assert run["main"]([folder, "--episodes", "1", "--seed", "4"])["out_dir"] == det["out_dir"] + "_seed4"
    for bad, needle in ((["--seed", "-1"], "--seed -1: allowed: an integer from 0"),  # a run's seed is >= 0
                        (["--out", os.path.join(folder, "config.json")], "is a file; allowed: a folder")):
        with pytest.raises(SystemExit):
            run["main"]([folder, "--episodes", "1", *bad])
        assert needle in capsys.readouterr().err
    # the run's own evaluation mode is the default (run_policy always ran the deterministic one)
    with open(os.path.join(folder, "config.json")) as f:
        config = json.load(f)
    with open(os.path.join(folder, "config.json"), "w") as f:
        json.dump({**config, "eval_deterministic": False}, f)
    assert run["main"]([folder, "--episodes", "1"])["out_dir"] == sto["out_dir"]
    assert run["main"]([folder, "--episodes", "1", "--deterministic"])["out_dir"] == det["out_dir"]
    from gops_dsacd.utils.policy_runner import find_apprfunc

    damaged = find_apprfunc(folder, "last")
    with open(damaged, "r+b") as f:  # cut in half: a bare OSError traceback that did not name the file
        f.truncate(os.path.getsize(damaged) // 2)
    with pytest.raises(ValueError, match=re.escape(damaged) + " cannot be read as saved networks"):
        run["main"]([folder, "--iteration", "last"])
    # a networks file or a folder inside the run, given for the run: the message says what to pass instead
    best, damaged_iteration = find_apprfunc(folder, "best"), re.findall(r"_(\d+)", os.path.basename(damaged))[0]
    for given, hint in ((damaged, f"pass {folder} --iteration {damaged_iteration}"),
                        (best, f"pass {folder} --iteration best"), (os.path.dirname(best), f"pass {folder}")):
        with pytest.raises(FileNotFoundError, match="not a results folder; .*" + re.escape(hint) + "$"):
            run["main"]([given])
    with pytest.raises(FileNotFoundError, match="does not exist; allowed: a results folder"):
        run["main"]([os.path.join(folder, "no_such_run")])
    for f in os.listdir(os.path.join(folder, "apprfunc")):  # only the best network left
        if not f.endswith("_opt.pkl"):
            os.remove(os.path.join(folder, "apprfunc", f))
    with pytest.raises(FileNotFoundError, match="only the best network.*use iteration 'best'"):
        run["main"]([folder, "--iteration", "last"])


def test_the_runner_says_when_best_is_not_a_best_file_or_is_the_untrained_networks(tmp_path):
    from gops_dsacd.utils.policy_runner import find_apprfunc, network_notes

    def notes(*files):
        folder = tmp_path / str(len(list(tmp_path.iterdir())))
        (folder / "apprfunc").mkdir(parents=True)
        for name in files:
            (folder / "apprfunc" / name).write_bytes(b"")
        return network_notes(str(folder), "best", find_apprfunc(str(folder), "best"))

    assert notes("apprfunc_10_opt.pkl", "apprfunc_20.pkl") == []
    assert "no best-network file" in notes("apprfunc_10.pkl", "apprfunc_20.pkl")[0]  # fell back to 20 silently
    assert notes("apprfunc_0_opt.pkl", "apprfunc_20.pkl") == [
        "the best evaluation was at iteration 0: these are the untrained networks (--iteration last runs the newest "
        "saved ones)"]
    assert notes("apprfunc_0_opt.pkl") == ["the best evaluation was at iteration 0: these are the untrained networks"]
    # a run stopped in its warm-up saved only the networks of iteration 0: they were run without a word
    assert notes("apprfunc_0.pkl")[1] == "these are the networks of iteration 0, before any training: the " \
        "untrained networks"
    # a warm-started run's iteration 0 holds the networks it loaded, not untrained ones
    folder = tmp_path / "warm"
    (folder / "apprfunc").mkdir(parents=True)
    (folder / "apprfunc" / "apprfunc_0_opt.pkl").write_bytes(b"")
    (folder / "config.json").write_text('{"ini_network_dir": "/runs/a/apprfunc/apprfunc_10.pkl"}')
    assert network_notes(str(folder), "best", find_apprfunc(str(folder), "best")) == [
        "the best evaluation was at iteration 0: these are the networks loaded from ini_network_dir "
        "(/runs/a/apprfunc/apprfunc_10.pkl), not trained in this run"]


def test_saved_iterations_include_a_best_network_saved_between_save_intervals(tmp_path):
    """`--iteration all` skipped the best network where its evaluation fell between two save intervals."""
    from gops_dsacd.utils.policy_runner import find_apprfunc, saved_iterations
    (tmp_path / "apprfunc").mkdir()
    for name in ("apprfunc_0.pkl", "apprfunc_20.pkl", "apprfunc_15_opt.pkl", "apprfunc_20_opt.pkl", "notes.txt"):
        (tmp_path / "apprfunc" / name).write_bytes(b"")
    assert saved_iterations(str(tmp_path)) == [0, 15, 20]
    assert find_apprfunc(str(tmp_path), 15).endswith("apprfunc_15_opt.pkl")
    assert find_apprfunc(str(tmp_path), 20).endswith("apprfunc_20.pkl")


def test_a_recorded_episode_ends_on_the_frame_of_its_final_state():
    """The GIF stopped one frame before a collision: frames were drawn before each step only."""
    from gops_dsacd.trainer.evaluator.evaluator import run_episode

    class Env:
        t = 0

        def reset(self, seed=None):
            self.t = 0
            return np.zeros(1, np.float32), {}

        def step(self, action):
            self.t += 1
            return np.zeros(1, np.float32), 0.0, self.t == 3, False, {"raw_reward": 0.0}

        def render(self):
            return np.full((2, 2, 3), self.t, np.uint8)

    class Networks:
        def act(self, obs, deterministic=True):
            return torch.zeros(len(obs), 1)

    ep = run_episode(Env(), Networks(), True, record_frames=True)
    assert [int(f[0, 0, 0]) for f in ep["frames"]] == [0, 1, 2, 3] and len(ep["rew"]) == 3


def test_policy_runner_gives_the_evaluation_returns_of_a_diffusion_policy_again(small_kwargs):
    """A diffusion policy's chain samples when it acts deterministically: the runner seeded it otherwise than the
    trainer's evaluation, so run_policy printed -370.1 for a network evaluation.csv logs at -350.1."""
    import csv

    from gops_dsacd.train import train
    from gops_dsacd.utils.policy_runner import run_policy

    kw = small_kwargs("DACER", max_iteration=20, eval_interval=10, num_eval_episode=2, max_episode_steps=30,
                      policy_num_steps=3, entropy_num_samples=20, apprfunc_save_interval=10)
    folder = train(kw)["save_folder"]
    with open(os.path.join(folder, "evaluation.csv")) as f:
        logged = {int(r["iteration"]): float(r["TAR"]) for r in csv.DictReader(f)}
    for iteration in (10, 20):
        out = run_policy(folder, iteration, episodes=2)
        assert out["mean_return"] == pytest.approx(logged[iteration], rel=1e-6), iteration
    assert run_policy(folder, 20, episodes=2, seed=5)["mean_return"] != pytest.approx(logged[20], rel=1e-6)


def test_best_network_of_the_highest_iteration_when_a_crash_left_two(tmp_path):
    from gops_dsacd.utils.policy_runner import find_apprfunc

    (tmp_path / "apprfunc").mkdir()
    for name in ("apprfunc_12_opt.pkl", "apprfunc_3_opt.pkl", "apprfunc_20.pkl"):
        (tmp_path / "apprfunc" / name).write_bytes(b"")
    assert find_apprfunc(str(tmp_path), "best").endswith("apprfunc_12_opt.pkl")
    # a numbered iteration whose only file is its best one (iteration 0's networks, typically): that file
    assert find_apprfunc(str(tmp_path), 3).endswith("apprfunc_3_opt.pkl")
    assert find_apprfunc(str(tmp_path), "20").endswith("apprfunc_20.pkl")
    with pytest.raises(FileNotFoundError, match=r"no apprfunc_7.pkl .*saved iterations: \[20\] \(and the best "
                                                r"networks, of iteration 12: 'best'\)"):
        find_apprfunc(str(tmp_path), 7)


def _fake_run(folder, reward_scale, q_means):
    os.makedirs(folder)
    with open(os.path.join(folder, "config.json"), "w") as f:
        f.write('{"reward_scale": %r}' % reward_scale)
    with open(os.path.join(folder, "train_log.csv"), "w") as f:
        f.write("iteration,q_mean,loss_critic\n")
        for i, q in enumerate(q_means):
            f.write(f"{100 * i},{'' if q is None else q},1.0\n")  # an empty cell: a row that did not log q_mean


def _fake_evaluations(folder: str, algorithm: str, tars: list[float], env_id: str = "gym_pendulum",
                      biases: list[float] | None = None, **config) -> str:
    os.makedirs(folder)
    with open(os.path.join(folder, "config.json"), "w") as f:
        json.dump({"algorithm": algorithm, "env_id": env_id, **config}, f)
    with open(os.path.join(folder, "evaluation.csv"), "w") as f:
        f.write("TAR,iteration,total_time_s,collected_samples,value_bias\n")
        for i, tar in enumerate(tars):
            f.write(f"{tar},{i * 100},{i * 2.5},{200 + i * 200},{(biases or [0.0] * len(tars))[i]}\n")
    return folder


def test_compare_runs_averages_the_seeds_of_a_setting_and_refuses_other_envs(tmp_path, capsys):
    tool = runpy.run_path(os.path.join(ROOT, "example_run", "compare_runs.py"))
    t = str(tmp_path)
    a0 = _fake_evaluations(t + "/a0", "SAC", [-900, -500, -300, -200, -250, -100, -150, -120, -130, -140, -160],
                           biases=[0.0] * 10 + [2.0])
    a1 = _fake_evaluations(t + "/a1", "SAC", [-800, -400, -350, -300, -200, -210, -190, -180, -170, -110, -300],
                           biases=[0.0] * 10 + [4.0])
    b0 = _fake_evaluations(t + "/b0", "DSACT", [-700, -300, -200])  # a shorter run: its own final 10 %
    png = t + "/cmp.png"
    rows = tool["main"]([a0, a1, b0, "--out", png])  # grouped by algorithm by default
    assert os.path.getsize(png) > 1000
    sac, dsact = rows
    # final 10 % of iterations 0..1000: 900 and 1000; best of those per run: -140 and -110, mean -125, std 15
    assert (sac["label"], sac["runs"], sac["best_final_tar"], sac["std"]) == ("SAC", 2, -125.0, 15.0)
    assert sac["last_tar"] == -230.0 and sac["value_bias"] == 3.0
    assert (dsact["runs"], dsact["best_final_tar"]) == (1, -200.0)  # iterations >= 180: only the last
    out = capsys.readouterr().out
    assert "| SAC | 2 | -125.0 +- 15.0 | -230.0 | 3.00 |" in out and "note:" not in out
    # an unfinished run (config.json plans more than it evaluated) and a label whose runs end apart: notes
    u0 = _fake_evaluations(t + "/u0", "SAC", [-900, -500, -300], max_iteration=1000)
    tool["main"]([a0, u0, "--out", png])
    out = capsys.readouterr().out
    assert (f"note: {u0} has evaluated up to iteration 200 of its max_iteration 1000 (still running, or stopped)"
            in out)
    assert f"note: the curve of 'SAC' stops at iteration 200, where its shortest run ({u0}) ends; its runs reach 1000" \
        in out
    relabelled = tool["main"]([a0, a1, b0, "--label", "x", "--label", "y", "--label", "x", "--x", "time",
                               "--out", png])
    assert [(r["label"], r["runs"]) for r in relabelled] == [("x", 2), ("y", 1)]
    other = _fake_evaluations(t + "/c0", "SAC", [-1.0], env_id="gym_hopper")
    with pytest.raises(ValueError, match=r'runs of different envs or env settings: env_id \("gym_pendulum" / '
                                         r'"gym_hopper"\)'):
        tool["main"]([a0, other, "--out", png])
    # the same env under other settings: averaged as seeds before, silently (200- against 50-step episodes)
    e0 = _fake_evaluations(t + "/e0", "SAC", [-9.0, -8.0], max_episode_steps=200, env_kwargs={"g": 10.0})
    e1 = _fake_evaluations(t + "/e1", "SAC", [-3.0, -2.0], max_episode_steps=50, env_kwargs={"g": 10.0})
    e2 = _fake_evaluations(t + "/e2", "SAC", [-3.0, -2.0], max_episode_steps=200, env_kwargs={"g": 9.8})
    e3 = _fake_evaluations(t + "/e3", "SAC", [-3.0, -2.0], max_episode_steps=None, env_kwargs={})
    with pytest.raises(ValueError, match=r"max_episode_steps \(200 / 50\); their returns do not compare"):
        tool["main"]([e0, e1, "--out", png])
    with pytest.raises(ValueError, match=r"env_kwargs.g \(10.0 / 9.8\)"):
        tool["main"]([e0, e2, "--label", "a", "--label", "b", "--out", png])
    # a Gymnasium env's default is not recorded: {} against g = 9.8 passed; Pendulum's own limit (None) is its 200
    with pytest.raises(ValueError, match=r'env_kwargs.g \(9.8 / "not recorded"\)'):
        tool["main"]([e2, e3, "--out", png])
    assert "max_episode_steps" not in str(tool["env_differences"]([json.load(open(e2 + "/config.json")),
                                                                  json.load(open(e3 + "/config.json"))]))
    capsys.readouterr()
    tool["main"]([e0, e3, "--allow_env_differences", "--out", png])  # the same setting in fact: g = 10 is the default
    assert 'note: the runs differ in env_kwargs.g (10.0 / "not recorded")' in capsys.readouterr().out
    # other hyperparameters under one label: averaged, with a note naming them; under two labels: no note
    capsys.readouterr()
    h0 = _fake_evaluations(t + "/h0", "SAC", [-9.0, -8.0], seed=0, value_learning_rate=1e-3)
    h1 = _fake_evaluations(t + "/h1", "SAC", [-3.0, -2.0], seed=1, value_learning_rate=3e-4)
    tool["main"]([h0, h1, "--out", png])
    assert ("note: the 2 runs labelled 'SAC' differ in value_learning_rate (0.001 / 0.0003); they are averaged as "
            "seeds of one setting (give --label per folder") in capsys.readouterr().out
    # two keys' values pair up by run (each key's values were sorted: DetermPolicy read across to DIFFUSION)
    pair = [{"policy_func_name": "DetermPolicy", "policy_func_type": "MLP"},
            {"policy_func_name": "DiffusionNet", "policy_func_type": "DIFFUSION"}]
    assert tool["differences"](pair, ["policy_func_name", "policy_func_type"]) == [
        'policy_func_name ("DetermPolicy" / "DiffusionNet")', 'policy_func_type ("MLP" / "DIFFUSION")']
    assert tool["differences"]([{"a": i % 2} for i in range(9)], ["a"]) == ["a (0 / 1)"]  # many runs: once each
    tool["main"]([h0, h1, "--label", "fast", "--label", "slow", "--out", png])
    assert "note:" not in capsys.readouterr().out
    tool["main"]([h0, h1])  # by default beside the runs, not in the current directory
    assert f"figure: {os.path.join(t, 'compare_runs.png')}" in capsys.readouterr().out
    assert os.path.getsize(os.path.join(t, "compare_runs.png")) > 1000
    with pytest.raises(ValueError, match="--label given 1 times for 2 folders"):
        tool["main"]([a0, a1, "--label", "x", "--out", png])
    os.makedirs(t + "/new")
    with open(t + "/new/config.json", "w") as f:
        f.write("{}")
    with pytest.raises(FileNotFoundError, match="no evaluation.csv yet"):
        tool["main"]([a0, t + "/new", "--out", png])
    with open(t + "/new/evaluation.csv", "w") as f:  # a bare KeyError: 'TAR' before
        f.write("iteration,return\n0,-1\n")
    with pytest.raises(ValueError, match="has no TAR column"):
        tool["main"]([a0, t + "/new", "--out", png])
    shifted = _fake_evaluations(t + "/a2", "SAC", [-1.0, -2.0])
    with open(shifted + "/evaluation.csv", "w") as f:  # evaluated at other iterations than a0
        f.write("TAR,iteration,total_time_s,collected_samples\n-5,50,1,100\n")
    with pytest.raises(ValueError, match="the runs of 'SAC' share no evaluated iteration"):
        tool["main"]([a0, shifted, "--out", png])


def test_train_log_plot_compares_runs_in_reward_units(tmp_path):
    plot = runpy.run_path(os.path.join(ROOT, "example_run", "plot_train_logs.py"))
    _fake_run(str(tmp_path / "a"), 1.0, [-4.0, None, -2.0, 0.0])
    _fake_run(str(tmp_path / "b"), 10.0, [-40.0, -20.0, -10.0, 20.0])
    png = str(tmp_path / "q.png")
    out = plot["main"]([str(tmp_path / "a"), str(tmp_path / "b"), "--label", "a", "--label", "b", "--reward_units", "--hline", "0",
                        "--out", png])
    assert os.path.getsize(png) > 1000
    assert list(out["a"][0]) == [0, 200, 300] and list(out["a"][1]) == [-4.0, -2.0, 0.0]  # the empty cell skipped
    assert list(out["b"][1]) == [-4.0, -2.0, -1.0, 2.0]  # divided by its reward_scale of 10
    smoothed = plot["main"]([str(tmp_path / "b"), "--smooth", "2", "--out", png])["b"][1]
    plot["main"]([str(tmp_path / "b")])  # without --out: into the (first) run's folder, not the working directory
    assert (tmp_path / "b" / "train_log_q_mean.png").is_file()
    assert list(smoothed) == [-40.0, -30.0, -15.0, 5.0]  # trailing means over 2 rows, the first over 1
    with pytest.raises(ValueError, match="'q_max' is not in .*its columns: iteration, loss_critic, q_mean"):
        plot["main"]([str(tmp_path / "a"), "--column", "q_max", "--out", png])
    with pytest.raises(ValueError, match="--reward_units with column 'loss_critic'.*allowed: q_mean"):
        plot["main"]([str(tmp_path / "b"), "--column", "loss_critic", "--reward_units", "--out", png])  # (and
    # train_return, in reward units already, was divided again)
    with pytest.raises(ValueError, match="--label given 2 times for 1 folders"):
        plot["main"]([str(tmp_path / "a"), "--label", "x", "--label", "y", "--out", png])
    with pytest.raises(FileNotFoundError, match="train_log.csv does not exist: give results folders"):
        plot["main"]([str(tmp_path), "--out", png])
    (tmp_path / "young").mkdir()
    (tmp_path / "young" / "config.json").write_text('{"log_save_interval": 1000}')
    with pytest.raises(FileNotFoundError, match="logged no row yet .one every log_save_interval = 1000"):
        plot["main"]([str(tmp_path / "young"), "--out", png])
    # two runs of the same name in different folders: each its own curve, told apart by the parent folder
    _fake_run(str(tmp_path / "s1" / "run"), 1.0, [1.0, 2.0])
    _fake_run(str(tmp_path / "s2" / "run"), 1.0, [3.0, 4.0])
    both = plot["main"]([str(tmp_path / "s1" / "run"), str(tmp_path / "s2" / "run"), "--out", png])
    assert sorted(both) == ["s1/run", "s2/run"] and list(both["s2/run"][1]) == [3.0, 4.0]
    with pytest.raises(ValueError, match="--label 'x' given for more than one folder"):
        plot["main"]([str(tmp_path / "a"), str(tmp_path / "b"), "--label", "x", "--label", "x", "--out", png])


def test_return_distribution_plot_compares_the_same_states_whatever_else_is_asked(tmp_path, small_kwargs, capsys):
    """The episode's states must not depend on which other steps are compared or on how many rollouts: each
    comparison draws from its own seed (a Gaussian policy's sampled episode exposed the shared RNG)."""
    from gops_dsacd.train import train

    plot = runpy.run_path(os.path.join(ROOT, "example_run", "plot_return_distribution.py"))
    folder = train(small_kwargs("DSACT"))["save_folder"]
    common = ["--iteration", "last", "--critic-samples", "20", "--max-steps", "20"]
    alone = plot["main"]([folder, "--steps", "3", "--mc", "2", *common, "--out", str(tmp_path / "a")])
    # Pendulum never terminates: every 20-step rollout is cut there, and the output says so (not only the CSV)
    assert "note: 2 of 2 rollouts were stopped by --max_steps 20: their returns leave out the rewards after it, " \
           "weighted gamma^20 = " in capsys.readouterr().out and alone[0]["mc_cut"] == 2
    with_more = plot["main"]([folder, "--steps", "0,3", "--mc", "3", *common, "--out", str(tmp_path / "b")])
    assert alone[0]["step"] == with_more[1]["step"] == 3
    assert alone[0]["critic_mean"] == pytest.approx(with_more[1]["critic_mean"], rel=1e-12)
    default = plot["main"]([folder, "--steps", "0", "--mc", "1", *common, "--seed", "2"])
    assert os.path.isfile(os.path.join(folder, f"return_distribution_{default[0]['network']}_seed2",
                                       "return_distribution.csv"))
    with pytest.raises(SystemExit):
        plot["main"]([folder, "--mc", "0"])
    with pytest.raises(SystemExit, match="no state to compare at"):  # past the episode's end: no empty folder
        plot["main"]([folder, "--steps", "5000", "--mc", "1", *common, "--out", str(tmp_path / "none")])
    assert not (tmp_path / "none").exists()


def test_a_failed_render_leaves_the_episode_as_without_video(tmp_path, small_kwargs, monkeypatch):
    # a diffusion policy's chain draws noise even acting deterministically: the retry without a renderer must start
    # from the RNG state the first try had, or --video on a machine without OpenGL changes the reported return
    from gops_dsacd.train import train
    from gops_dsacd.utils import policy_runner

    folder = train(small_kwargs("DACER", max_iteration=10, policy_num_steps=3, entropy_num_samples=20))["save_folder"]
    plain = policy_runner.run_policy(folder, "last", episodes=1, out_dir=str(tmp_path / "plain"))
    real = policy_runner.run_episode

    def no_renderer(env, networks, deterministic, seed, record_frames=False):
        if record_frames:
            torch.randn(100)  # what the chain drew before the renderer failed
            raise RuntimeError("no OpenGL context")
        return real(env, networks, deterministic, seed)

    monkeypatch.setattr(policy_runner, "run_episode", no_renderer)
    failed = policy_runner.run_policy(folder, "last", episodes=1, out_dir=str(tmp_path / "failed"), video=True)
    assert "rendering failed" in failed["notes"][0] and failed["returns"] == plain["returns"]


def test_video_of_an_env_that_cannot_draw_is_a_note_not_a_crash(tmp_path, small_kwargs):
    """The toy envs refuse render_mode="rgb_array" when built; run_policy --video then runs without the video."""
    from gops_dsacd.train import train
    from gops_dsacd.utils import policy_runner

    kw = small_kwargs("DSACT", env_id="toy_bimodal_bandit", max_iteration=4, buffer_warm_size=40, eval_interval=2,
                      apprfunc_save_interval=2, action_high_limit=None, action_low_limit=None)
    folder = train({k: v for k, v in kw.items() if v is not None})["save_folder"]
    out = policy_runner.run_policy(folder, "last", episodes=1, out_dir=str(tmp_path / "out"), video=True)
    assert out["notes"] and "no video: render_mode='rgb_array'" in out["notes"][0] and len(out["returns"]) == 1
    assert not (tmp_path / "out" / "episode_0.gif").exists()


def test_policy_runner_names_state_columns_by_the_envs_observation_names():
    from gops_dsacd.create_pkg.create_env import create_env
    from gops_dsacd.env.env_vehicle.meeting_common import OBS_NAMES
    from gops_dsacd.utils.policy_runner import observation_columns

    env = create_env(env_id="veh_meeting_static_obstacle")  # wrapped: the names are read off env.unwrapped
    assert observation_columns(env, env.observation_space.shape[0]) == list(OBS_NAMES)
    assert observation_columns(env, 3) == ["obs_0", "obs_1", "obs_2"]  # names that do not fit are not used
    pendulum = create_env(env_id="gym_pendulum")
    assert observation_columns(pendulum, 3) == ["obs_0", "obs_1", "obs_2"]


def test_the_example_run_tools_show_their_defaults_in_help_once(capsys):
    """analyze_crossroad's --transient 3 s failed on a run with 2-s episodes, and --help said nothing of 3."""
    for tool, needle in (("analyze_crossroad.py", r"--transient TRANSIENT\s+seconds left out of the steady-state "
                                                  r"error \(default:\s+3.0\)"),
                         ("run_policy.py", r"--episodes EPISODES\s+evaluation episodes to run \(default: 5\)"),
                         ("plot_return_distribution.py", r"not the run's\s+own seed\) \(default:\s+0\)")):
        with pytest.raises(SystemExit):
            runpy.run_path(os.path.join(ROOT, "example_run", tool))["main"](["--help"])
        text = capsys.readouterr().out
        assert re.search(needle, text), (tool, text)
        assert "(default: None)" not in text and not re.search(r"default[^()]*\)\s*\(default", text), tool


def test_action_samples_name_the_networks_and_say_when_best_is_the_untrained_ones(tmp_path, small_kwargs, capsys):
    from gops_dsacd.train import train

    plot = runpy.run_path(os.path.join(ROOT, "example_run", "plot_action_samples.py"))
    kw = small_kwargs("SAC", max_iteration=4, eval_interval=100, apprfunc_save_interval=4, buffer_warm_size=64)
    folder = train(kw)["save_folder"]  # its one evaluation is at iteration 0: the best networks are untrained
    plot["action_samples"](folder, 5, iteration="best")
    out = capsys.readouterr().out
    assert f"{folder}: networks apprfunc_0_opt.pkl" in out
    assert "note: the best evaluation was at iteration 0: these are the untrained networks" in out


def test_action_samples_take_modes_with_a_leading_minus_after_a_space(tmp_path, small_kwargs, capsys):
    """`--modes -0.6,0.6`, the help's example, failed with "expected one argument" (only --modes=-0.6,0.6 ran)."""
    from gops_dsacd.train import train

    plot = runpy.run_path(os.path.join(ROOT, "example_run", "plot_action_samples.py"))
    folder = train(small_kwargs("SAC", max_iteration=2, eval_interval=100, buffer_warm_size=64))["save_folder"]
    out = str(tmp_path / "samples.png")
    plot["main"]([folder, "--samples", "20", "--modes", "-0.6,0.6", "--out", out])
    assert os.path.isfile(out) and "within 0.3 of -0.6" in capsys.readouterr().out


@pytest.mark.parametrize("script, kind", [
    ("run_policy", "folder"), ("analyze_static_obstacle", "folder"), ("analyze_crossroad", "folder"),
    ("plot_return_distribution", "folder"), ("evaluate_vehicle_episodes", "file"), ("plot_action_samples", "file"),
    ("plot_train_logs", "file"), ("compare_runs", "file")])
def test_every_example_run_tool_refuses_a_bad_out_before_any_work(script, kind, tmp_path, capsys):
    """evaluate_vehicle_episodes --out <folder> failed with IsADirectoryError after all its episodes had run, the
    analyses with a FileExistsError traceback (control-engineer review). The run folder here does not even exist:
    the check comes first."""
    tool = runpy.run_path(os.path.join(ROOT, "example_run", f"{script}.py"))
    a_file = tmp_path / "a_file.csv"
    a_file.write_text("x")
    bad = [str(a_file)] if kind == "folder" else [str(tmp_path), str(tmp_path / "missing" / "x.csv")]
    needles = (["is a file; allowed: a folder"] if kind == "folder" else
               ["is a folder; allowed: a file name", "its folder"])
    for out, needle in zip(bad, needles):
        with pytest.raises(SystemExit):
            tool["main"]([str(tmp_path / "no_run"), "--out", out])
        assert needle in capsys.readouterr().err


def test_iteration_all_ranks_the_clean_networks_by_return_or_by_lateral_error():
    """The return does not rank by tracking: on the crossroads a 1.8 cm network lost to a 15.6 cm one by return."""
    tool = runpy.run_path(os.path.join(ROOT, "example_run", "evaluate_vehicle_episodes.py"))
    rows = [{"iteration": 5, "mean_return": -20.0, "collisions": 1, "off_road": 0, "steady_lateral_error_cm": 0.5},
            {"iteration": 10, "mean_return": -32.7, "collisions": 0, "off_road": 0, "steady_lateral_error_cm": 1.8},
            {"iteration": 15, "mean_return": -24.1, "collisions": 0, "off_road": 0, "steady_lateral_error_cm": 15.6},
            {"iteration": 20, "mean_return": -50.0, "collisions": 0, "off_road": 0,
             "steady_lateral_error_cm": float("nan")},  # no clean episode past the transient
            {"iteration": 25, "mean_return": -30.0, "collisions": 0, "off_road": 0, "steady_lateral_error_cm": 1.8},
            {"iteration": 30, "mean_return": -10.0, "collisions": 0, "off_road": 0, "stalled": 3,
             "steady_lateral_error_cm": 0.9}]  # stops in the road in 3 episodes: neither the best nor clean
    assert tool["clean_best"](rows)["iteration"] == 15
    assert tool["clean_best"](rows, "lateral_error")["iteration"] == 25  # the tie goes to the higher return
    assert tool["clean_best"](rows[:1], "lateral_error") is None and tool["clean_best"](rows[3:4], "lateral_error") is None
    with pytest.raises(ValueError, match="rank='tracking'; allowed: return, lateral_error"):
        tool["clean_best"](rows, "tracking")
    with pytest.raises(SystemExit):  # argparse: one network has nothing to rank
        tool["main"](["/nonexistent", "--rank", "lateral_error"])
    with pytest.raises(SystemExit):
        tool["main"](["/nonexistent", "--iteration", "all", "--rank", "tracking"])
