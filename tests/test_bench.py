"""benchmarks/bench_update.py runs end to end with --quick and writes the expected table rows."""
from __future__ import annotations

import importlib.util
import json
import math
import os

import pytest

from tests.conftest import ROOT


def load_bench():
    spec = importlib.util.spec_from_file_location("bench_update", os.path.join(ROOT, "benchmarks", "bench_update.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def rows(text: str) -> list[list[str]]:
    """The data rows of every markdown table (header and separator rows dropped)."""
    cells = [[c.strip() for c in line.strip().strip("|").split("|")] for line in text.splitlines()
             if line.startswith("|") and not line.startswith("|---")]
    return [r for r in cells if r[0] not in ("algorithm", "vector_env_num")]


def test_quick_run_writes_expected_rows(tmp_path):
    out = tmp_path / "bench.md"
    text = load_bench().main(["--quick", "--algorithms", "SAC", "--out", str(out)])
    assert out.read_text() == text
    assert "CPU:" in text and "torch " in text and "date:" in text
    got = rows(text)
    update_rows = [r[:2] for r in got if r[0] == "SAC"]
    assert update_rows == [["SAC", "Hopper (11/3)"], ["SAC", "HalfCheetah (17/6)"], ["SAC", "Humanoid (348/17)"]]
    sampler_rows = [r[:3] for r in got if r[0] != "SAC"]
    assert sampler_rows == [["1", "10", "random"], ["1", "10", "DSAC-T policy"],
                            ["20", "200", "random"], ["20", "200", "DSAC-T policy"]]
    assert all(float(r[-1]) > 0 for r in got)  # updates/s and env steps/s


def test_unknown_algorithm_stops_with_its_name():
    with pytest.raises(SystemExit, match="NOPE"):
        load_bench().main(["--quick", "--algorithms", "NOPE"])


def _load(name: str):
    spec = importlib.util.spec_from_file_location(name, os.path.join(ROOT, "benchmarks", f"{name}.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_dsac_d_benchmark_reports_parts_whole_updates_and_throughput(tmp_path):
    # --peak-size as the other benchmarks spell their options (--max-load); --peak_size still works
    text = _load("bench_dsac_d").main(["--quick", "--bf16", "--peak-size", "128", "--out", str(tmp_path / "b.md")])
    got = {r[0]: r[1:] for r in rows(text)}
    assert "matmul 128 x 128 x 128 (peak)" in got
    for part in ("target (inference)", "DVN loss, fwd + bwd", "actor chain, fwd + bwd",
                 "mixture entropy (one estimate)", "DSACD", "DACER", "DSACT", "actor chain, fwd + bwd (bf16 policy)",
                 "DACER (bf16 policy)", "DSACD (bf16 policy)"):
        assert float(got[part][0]) > 0, part
    assert float(got["matrix-product FLOPs, update with policy step"][0].split()[0]) > \
        float(got["matrix-product FLOPs, critic-only update"][0].split()[0]) > 0
    assert 0 < float(got["DSACD: fraction of peak"][0]) and "Memory of DSAC-D at these sizes" in text
    assert "DSACD (bf16 policy): fraction of peak" not in got  # no single-dtype peak for a mixed update


def test_dsac_d_benchmark_leaves_what_it_measured_when_a_time_limit_stops_it(tmp_path, monkeypatch):
    """The report was written only at the end: a device run's `timeout` during the compilations (the compiled step has
    120 s, cold compiles took 160 s on a CPU) left nothing. An odd --iterations timed fewer policy steps than the
    FLOP count assumes."""
    import os
    import signal

    bench = _load("bench_dsac_d")
    with pytest.raises(SystemExit):
        bench.parse(["--quick", "--iterations", "3"])
    real = bench.dsacd_memory_mib

    def then_a_time_limit(*args):
        out = real(*args)
        os.kill(os.getpid(), signal.SIGTERM)  # as `timeout` sends it, once the first measurement is done
        return out

    monkeypatch.setattr(bench, "dsacd_memory_mib", then_a_time_limit)
    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(SystemExit) as stopped:
        bench.main(["--quick", "--out", str(tmp_path / "partial.md")])
    assert stopped.value.code == 124 and signal.getsignal(signal.SIGTERM) is before
    # not an Exception: the compiled chain's fallback (except Exception: go eager) would swallow a time limit there
    assert not issubclass(bench._TimeLimit, Exception)
    text = (tmp_path / "partial.md").read_text()
    assert text.startswith("### Machine") and "### Incomplete: stopped by SIGTERM (a time limit)" in text
    assert "It stopped while measuring memory." in text and "First two updates so far" in text


def _cut_evaluations(folder, up_to: int) -> list[dict]:
    """evaluation.csv of a run folder cut back to the rows up to iteration `up_to`, as a time limit leaves it."""
    import csv

    with open(folder / "evaluation.csv") as f:
        rows = [r for r in csv.DictReader(f) if int(r["iteration"]) <= up_to]
    with open(folder / "evaluation.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return rows


def test_learning_benchmark_writes_runs_summary_and_curves(tmp_path):
    summary = _load("learning").main(["--algorithms", "SAC,DSACD", "--tasks", "inverteddoublependulum",
                                      "--seeds", "0", "--iterations", "30", "--out", str(tmp_path)])
    assert [(r["algorithm"], r["seeds"], r["paper_1.5M"]) for r in summary] == [("SAC", 1, 9360), ("DSACD", 1, 9360)]
    assert (tmp_path / "learning_runs.csv").is_file()
    assert (tmp_path / "curves_inverteddoublependulum_30it.png").is_file()  # the budget in the name: not overwritten
    assert "not the paper's 1.5 M" in (tmp_path / "learning_summary.md").read_text()
    assert [r["compiled"] for r in summary] == ["off", "off"]
    # the same call again continues the benchmark: the finished SAC run is reused, the DSAC-D one (cut back to its
    # checkpoint at 15 as by a time limit) resumed
    import csv
    import shutil

    from gops_dsacd.trainer.checkpoint import load_checkpoint, save_checkpoint
    dsacd = tmp_path / "runs" / "inverteddoublependulum" / "DSACD_seed0"
    rows = _cut_evaluations(dsacd, 15)
    save_checkpoint(str(dsacd), {**load_checkpoint(str(dsacd)), "iteration": 15})
    again = _load("learning").main(["--algorithms", "SAC,DSACD", "--tasks", "inverteddoublependulum",
                                    "--seeds", "0", "--iterations", "30", "--out", str(tmp_path)])
    with open(tmp_path / "learning_runs.csv") as f:
        runs = {r["algorithm"]: r for r in csv.DictReader(f)}
    assert runs["SAC"]["run"] == "reused" and runs["DSACD"]["run"] == "resumed" and len(again) == 2
    with open(dsacd / "evaluation.csv") as f:  # its training time over both calls; it was left blank
        assert float(runs["DSACD"]["wall_s"]) == round(float(list(csv.DictReader(f))[-1]["total_time_s"]), 1) > 0
    assert runs["SAC"]["compiled"] == "off"  # the call that trained it said so; "n/a (reused)" lost that
    assert (dsacd / "checkpoint").is_dir()
    shutil.rmtree(dsacd / "checkpoint")  # a run stopped before its first checkpoint is started again
    _cut_evaluations(dsacd, int(rows[0]["iteration"]))
    _load("learning").main(["--algorithms", "DSACD", "--tasks", "inverteddoublependulum", "--seeds", "0",
                            "--iterations", "30", "--out", str(tmp_path)])
    with open(tmp_path / "learning_runs.csv") as f:  # the SAC row of the earlier call is kept beside it
        assert [(r["algorithm"], r["run"]) for r in csv.DictReader(f)] == [("SAC", "reused"), ("DSACD", "trained")]
    # a folder trained with other settings stops the call before any training, naming the keys
    sac_call = ["--algorithms", "SAC", "--tasks", "inverteddoublependulum", "--seeds", "0", "--out", str(tmp_path)]
    for other, key in ((["--iterations", "60"], "max_iteration"), (["--iterations", "30", "--set", "tau=0.02"], "tau")):
        with pytest.raises(SystemExit, match=f"other settings.*{key}"):
            _load("learning").main([*sac_call, *other])
    # a --set of the call that trained a run, dropped by a later call: refused too (the run's config keeps it)
    ablation = ["--algorithms", "SAC", "--tasks", "inverteddoublependulum", "--seeds", "0", "--iterations", "30",
                "--out", str(tmp_path / "ablation")]
    _load("learning").main([*ablation, "--set", "bias_time_limit=extend"])  # a key the script leaves out
    with pytest.raises(SystemExit, match="other settings.*bias_time_limit"):
        _load("learning").main(ablation)
    # another seed without that --set, into the same --out: its own row, not averaged with the ablation; the
    # curves are drawn from the same rows as the tables (they held only the last call's runs)
    learning, drawn = _load("learning"), {}
    learning.curves = lambda files, png, title: drawn.update(files)
    other = learning.main([*ablation[:5], "1", *ablation[6:]])
    assert [(r["seeds"], r["settings"]) for r in other] == [(1, "cpu mode; bias_time_limit='extend'"), (1, "cpu mode")]
    assert sorted(drawn) == ["SAC (cpu mode)", "SAC (cpu mode; bias_time_limit='extend')"]
    # a run another call is training now: refused before any training (nothing stopped two calls on one run)
    import fcntl

    with open(str(tmp_path / "runs" / "inverteddoublependulum" / "SAC_seed1") + ".lock", "w") as busy:
        fcntl.flock(busy, fcntl.LOCK_EX | fcntl.LOCK_NB)
        with pytest.raises(SystemExit, match="another call is training .*SAC_seed1 now"):
            _load("learning").main(["--algorithms", "SAC", "--tasks", "inverteddoublependulum", "--seeds", "1",
                                    "--iterations", "60", "--out", str(tmp_path)])
    # trained past its first checkpoint, checkpoint removed by hand: refused, not deleted
    sac = tmp_path / "runs" / "inverteddoublependulum" / "SAC_seed0"
    shutil.rmtree(sac / "checkpoint")
    _cut_evaluations(sac, 15)
    with pytest.raises(SystemExit, match="no checkpoint"):
        _load("learning").main(["--algorithms", "SAC", "--tasks", "inverteddoublependulum", "--seeds", "0",
                                "--iterations", "30", "--out", str(tmp_path)])
    assert (sac / "config.json").is_file()
    with pytest.raises(SystemExit):
        _load("learning").main(["--algorithms", "PPO"])
    for bad in ("no_such_key=1", "value_learning_rate=fast", "gamma", "seed=5", "max_iteration=100",
                "tau=-0.1", "value_chain_target=bogus"):  # the last two: the type is right, the value is not
        with pytest.raises(SystemExit):  # refused before any run starts
            _load("learning").main(["--set", bad, "--out", str(tmp_path / "never")])
        assert not (tmp_path / "never").exists()
    import torch

    for bad in (["--iterations", "0"], ["--seeds", "0,0"], ["--seeds", "0,00"], ["--seeds", "a"],
                ["--tasks", "hopper,nosuchtask"], ["--threads", "0"],
                *([["--device", "cuda"]] if not torch.cuda.is_available() else [])):
        with pytest.raises(SystemExit):
            _load("learning").main([*bad, "--out", str(tmp_path / "never")])
        assert not (tmp_path / "never").exists()
    a = _load("learning").parse(["--set", "value_mean_head_target=sample", "--set", "tau=0.01"])
    kw = _load("learning").run_kwargs("DSACD", "hopper", 0, a, str(tmp_path / "x"))
    assert kw["value_mean_head_target"] == "sample" and kw["tau"] == 0.01


def test_learning_run_status_accepts_the_env_defaults_config_json_adds(tmp_path):
    """config.json's env_kwargs hold the env's own defaults and its tables merged with what was given: every reuse
    or resume of a vehicle or toy env's benchmark run was refused as 'a run with other settings'."""
    learning = _load("learning")
    folder = tmp_path / "run"
    folder.mkdir()
    recorded = {"env_kwargs": {"v_ref": 8.0, "reward_weights": {"lateral": 1.0, "speed": 0.04}}, "seed": 0,
                "max_iteration": 30, "checkpoint_interval": 30}
    (folder / "config.json").write_text(json.dumps(recorded))
    asked = {"env_kwargs": {"reward_weights": {"lateral": 1.0}}, "seed": 0, "max_iteration": 30,
             "checkpoint_interval": 30}
    assert learning.run_status(str(folder), asked) == "stopped before its first checkpoint"
    for other in ({"reward_weights": {"lateral": 0.5}}, {"v_ref": 7.0}, {"no_such": 1}):
        with pytest.raises(SystemExit, match="other settings.*env_kwargs"):
            learning.run_status(str(folder), {**asked, "env_kwargs": other})
    empty = tmp_path / "gym"
    empty.mkdir()
    (empty / "config.json").write_text(json.dumps({"env_kwargs": {}, "max_iteration": 30, "checkpoint_interval": 30}))
    assert learning.run_status(str(empty), {"env_kwargs": None, "max_iteration": 30, "checkpoint_interval": 30}) \
        == "stopped before its first checkpoint"


def test_learning_final_metric_averages_the_bias_of_the_second_half(tmp_path):
    path = tmp_path / "evaluation.csv"
    rows = [(0, 10.0, 50.0), (500, 30.0, 40.0), (1000, 20.0, -10.0), (1500, 25.0, 30.0), (2000, 22.0, 10.0)]
    path.write_text("iteration,TAR,value_bias,value_relative_bias\n" +
                    "".join(f"{i},{t},{b},0.1\n" for i, t, b in rows))
    got = _load("learning").final_metric(str(path), 2000)
    assert got["best_final_tar"] == 22.0 and got["value_bias"] == 10.0  # only 2000 is in the final 10 %
    assert got["value_bias_second_half"] == pytest.approx((-10.0 + 30.0 + 10.0) / 3)


def test_learning_summary_says_over_how_many_runs_a_relative_bias_mean_is():
    """The evaluator omits the relative bias of a run whose critic is a thousand times its returns: the cross-seed
    mean must not drop that seed silently."""
    mean_or_blank = _load("learning")._mean_or_blank
    nan = float("nan")
    assert mean_or_blank([0.2, nan, 0.4], 3, count_missing=True) == "0.3 (2 of 3)"
    assert mean_or_blank([0.2, 0.4], 3, count_missing=True) == 0.3
    assert mean_or_blank([nan, nan], 3, count_missing=True) == "" and mean_or_blank([0.2, nan], 1) == 0.2


def test_dvn_location_slope_weights_the_centre_and_reports_every_row():
    m = _load("dvn_location_slope")
    assert m.centre_weight(1.0) == 0.0  # no shrinkage: the centre has no pull
    assert m.centre_weight(0.973) == pytest.approx(0.99 * 0.027 / (1 - 0.99 * 0.973))
    assert m.centre_weight(0.9) > m.centre_weight(0.99) > 0 > m.centre_weight(1.01)  # stretching pushes away
    text = m.main(["--steps", "20", "--norms=-60:40,-20:10", "--chain-targets", "return,residual"])
    body = [line for line in text.splitlines() if line.startswith("| re")]
    assert [line.split("|")[1].strip() for line in body] == ["return"] * 2 + ["residual"] * 2
    assert all(float(line.split("|")[4]) == float(line.split("|")[4]) for line in body)  # no NaN


def test_dvn_sampling_variance_checks_its_set_keys_before_training(capsys):
    m = _load("dvn_sampling_variance")
    for item, says in (("nope=1", "nope"), ("value_spread_calibration=maybe", "value_spread_calibration"),
                       ("value_spread_calibration", "expected KEY=VALUE"),
                       ("value_spread_calibration_rows=0", "allowed: an integer >= 1"),
                       ("value_num_steps=5", "use --value_num_steps"), ("seed=3", "use --seeds")):
        with pytest.raises(SystemExit):
            m.main(["--horizons", "2", "--seeds", "0", "--set", item])
        assert says in capsys.readouterr().err


@pytest.mark.parametrize("variance", ["posterior", "dsact"])
def test_dvn_sampling_variance_rows_for_the_dvn_and_the_dsact_baseline(tmp_path, variance):
    """A few iterations end to end: the row's fields, the gain of a calibrated DVN, none for DSAC-T's Gaussian
    (whose critic has no statistics(): the row once failed there, after the training)."""
    m = _load("dvn_sampling_variance")
    row = m.train_and_compare(2, variance, 0, 300, str(tmp_path / variance),
                              overrides={"value_spread_calibration": True})
    assert 0.0 <= row["low_mass"] <= 1.0 and math.isfinite(row["w1"])
    if variance == "dsact":
        assert math.isnan(row["spread_gain"]) and row["settings"] == ""
    else:
        assert 0.25 <= row["spread_gain"] <= 4.0 and row["settings"] == "value_spread_calibration=True"


@pytest.mark.parametrize("algorithm", ["DSACT", "TD3"])
def test_probe_critic_actions_reports_the_critic_beside_the_returns(small_kwargs, algorithm):
    from gops_dsacd.train import train

    spec = importlib.util.spec_from_file_location("probe", os.path.join(ROOT, "benchmarks", "probe_critic_actions.py"))
    probe = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(probe)
    folder = train(small_kwargs(algorithm, max_iteration=20))["save_folder"]
    out = probe.main([folder, "20", "--episodes", "1"])
    assert out["states"] == 200  # one Pendulum episode
    assert all(math.isfinite(v) for v in out.values())
    # Pendulum's rewards are all <= 0: the Monte-Carlo returns are too
    assert out["monte_carlo"] <= 0
    # the critics learned returns in units of reward_scale: the probe reports Q in reward units, beside the returns
    config_path = os.path.join(folder, "config.json")
    with open(config_path) as f:
        config = json.load(f)
    with open(config_path, "w") as f:
        json.dump({**config, "reward_scale": 10.0 * config.get("reward_scale", 1.0)}, f)
    scaled = probe.main([folder, "20", "--episodes", "1"])
    assert scaled["monte_carlo"] == pytest.approx(out["monte_carlo"])
    assert scaled["q_policy"] == pytest.approx(out["q_policy"] / 10.0, rel=1e-5)


def test_dsac_d_benchmark_says_when_compiled_chains_fell_back(monkeypatch):
    """Its "(compiled chains)" rows would be eager ones after a torch.compile failure, with nothing in the file."""
    from gops_dsacd.apprfunc import diffusion_net, diffusion_value_net

    report = _load("bench_dsac_d").compile_report
    monkeypatch.setattr(diffusion_net.COMPILED_CHAIN, "compiled", lambda *a: None)
    monkeypatch.setattr(diffusion_net.COMPILED_CHAIN, "error", None)
    monkeypatch.setattr(diffusion_value_net.COMPILED_DVN_LOSS, "error", "InductorError: InvalidCxxCompiler")
    assert report() == ["reverse chains: compiled", "DVN loss: FELL BACK to eager (InductorError: InvalidCxxCompiler)"]


def test_learning_benchmark_says_when_compiled_chains_fell_back(monkeypatch):
    from gops_dsacd.apprfunc import diffusion_net

    status = _load("learning").compile_status
    assert status({"policy_compile_chain": False}) == "off"
    monkeypatch.setattr(diffusion_net.COMPILED_CHAIN, "error", None)
    monkeypatch.setattr(diffusion_net.COMPILED_CHAIN, "compiled", None)
    assert status({"policy_compile_chain": True}) == "not reached"
    monkeypatch.setattr(diffusion_net.COMPILED_CHAIN, "compiled", lambda *a: None)
    assert status({"policy_compile_chain": True}) == "yes"
    monkeypatch.setattr(diffusion_net.COMPILED_CHAIN, "error", "InductorError: InvalidCxxCompiler")
    assert status({"policy_compile_chain": True}) == "fell back: InductorError: InvalidCxxCompiler"


@pytest.mark.slow
def test_device_check_script_runs_every_step_on_the_cpu_and_leaves_eight_files(tmp_path):
    """benchmarks/device_check.sh is what a session with a GPU runs in its few minutes: its dry mode runs the same
    steps at tiny sizes (the learning benchmark in its GPU mode, eager), so a broken step shows here and not on the
    device (about 4 minutes)."""
    import subprocess
    import sys
    env = dict(os.environ, OUT=str(tmp_path / "out"), WORK=str(tmp_path / "work"), PYTHON=sys.executable)
    done = subprocess.run(["bash", os.path.join(ROOT, "benchmarks", "device_check.sh"), "dry"], env=env,
                          capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-2000:]
    files = sorted(os.listdir(tmp_path / "out"))
    assert files == sorted(["environment.txt", "train_smoke.log", "bench_dsac_d.md", "bench_dsac_d_compiled.md",
                            "bench_update.md", "bench_gmm_entropy.md", "learning.log", "curves_hopper.png"])
    learning = (tmp_path / "out" / "learning.log").read_text()
    assert "| hopper | DSACT |" in learning and "| hopper | DSACD |" in learning  # the summary, printed at the end
    smoke = (tmp_path / "out" / "train_smoke.log").read_text()
    assert "== train on cpu: rc 0" in smoke and "== resume on cpu: rc 0" in smoke
    assert "| 17 |" in (tmp_path / "out" / "bench_gmm_entropy.md").read_text()


def test_the_entropy_of_clipped_noise_at_the_bound_never_reaches_the_1d_target():
    """docs/results.md's claim: with the policy at the bound the estimate peaks and falls again, below -0.9."""
    rows = _load("clipped_noise_entropy").main(["--dims", "1", "--means", "1.0", "--stds", "0.1", "1", "3"])
    h = [rows[0][f"H_{s}"] for s in ("0.1", "1", "3")]
    assert max(h) < -0.9 - 0.3 and h[1] > h[0] + 0.5 and h[1] > h[2] + 0.5, h


def test_the_learning_benchmark_s_gpu_mode_defaults_to_a_grid_sized_for_ten_minutes_and_labels_its_settings():
    """The gpu mode's defaults were 30 000 iterations on a 24-run grid (hours, against a 10-minute requirement), and
    rows of a CUDA or compiled call were averaged with eager CPU rows of the same --out."""
    learning = _load("learning")
    a = learning.parse(["--mode", "gpu", "--out", "/nonexistent"])
    assert (a.tasks, a.seeds, a.iterations, a.algorithms) == ("hopper", "0", 5000, "DSACD,DACER,DSACT,SAC")
    assert learning.MODES["gpu"]["compile"] is False and learning.settings_label(a) == "gpu mode"
    b = learning.parse(["--out", "/nonexistent", "--compile"])
    assert (b.tasks, b.seeds, b.iterations) == ("inverteddoublependulum,hopper", "0,1,2", 3000)
    assert learning.settings_label(b) == "cpu mode; compiled chains"
    # SAC, DSAC-T and TD3 have no chains: their rows of a --compile call are the eager ones
    assert learning.settings_label(b, "SAC") == "cpu mode" and learning.settings_label(b, "DACER") == \
        "cpu mode; compiled chains"


def test_the_learning_benchmark_refuses_a_set_key_an_algorithm_of_its_grid_does_not_read(tmp_path):
    """--set policy_clip_gradient=inward with SAC trained ordinary SAC runs (the UnreadKeyWarning is muted during
    the benchmark's training) and labelled their rows 'inward'."""
    with pytest.raises(SystemExit, match=r"--set policy_clip_gradient: SAC does not read it"):
        _load("learning").main(["--algorithms", "DACER,SAC", "--tasks", "inverteddoublependulum", "--seeds", "0",
                                "--iterations", "4", "--set", "policy_clip_gradient=inward", "--out", str(tmp_path)])
    assert not (tmp_path / "runs").exists()  # refused before any run trained


def test_wait_for_quiet_warns_only_where_the_load_stays_high(monkeypatch, capsys):
    """It warned after its last wait without reading the load again, and always with max_wait_min 0."""
    from gops_dsacd.utils import machine

    monkeypatch.setattr(machine.os, "getloadavg", lambda: (0.4, 0.4, 0.4))
    machine.wait_for_quiet(1.0, 0)
    assert capsys.readouterr().out == ""
    monkeypatch.setattr(machine.os, "getloadavg", lambda: (3.0, 3.0, 3.0))
    machine.wait_for_quiet(1.0, 0)
    assert "WARNING: load still 3.00" in capsys.readouterr().out


@pytest.mark.parametrize("argv, match", [(["--rows", "eager"], "allowed: 'jax'"),
                                         (["--rows", "jax,fast"], "unknown: fast"),
                                         (["--iterations", "3"], "even number"),
                                         (["--hidden", "16,x"], "comma-separated layer widths of at least 1")])
def test_the_jax_comparison_refuses_bad_rows_and_odd_iterations_before_starting(argv, match, capsys):
    with pytest.raises(SystemExit):
        _load("bench_dacer_vs_jax").main(argv)
    assert match in capsys.readouterr().err


def test_the_jax_dacer_peer_steps_its_critics_every_update_and_its_policy_every_second():
    jax = pytest.importorskip("jax")  # the peer's only need; not installed by make test
    import numpy as np

    peer = _load("jax_dacer_peer")
    rng = np.random.default_rng(0)
    batch = {"obs": rng.standard_normal((8, 3)), "act": rng.uniform(-1, 1, (8, 2)), "rew": rng.standard_normal(8),
             "obs2": rng.standard_normal((8, 3)), "done": np.zeros(8)}
    batch = {k: jax.numpy.asarray(v, jax.numpy.float32) for k, v in batch.items()}
    update = peer.make_update(act=2, steps=3)
    states = [peer.init_state(jax.random.PRNGKey(0), 3, 2, [16, 16])]
    for _ in range(3):
        state, losses = update(jax.random.PRNGKey(1), states[-1], batch)
        assert np.all(np.isfinite(np.asarray(losses)))
        states.append(state)
    leaves = lambda tree: [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]  # noqa: E731
    same = lambda a, b: all(np.array_equal(x, y) for x, y in zip(leaves(a), leaves(b)))  # noqa: E731
    for before, after, policy_step in zip(states[:-1], states[1:], (True, False, True)):
        assert not same(before.params.q1, after.params.q1) and not same(before.params.q2, after.params.q2)
        assert same(before.params.policy, after.params.policy) is not policy_step
        assert same(before.params.target_q1, after.params.target_q1) is not policy_step
    a = peer.sample_action(jax.random.PRNGKey(2), states[-1].params.policy, states[-1].params.log_alpha,
                           batch["obs"], peer.vp_schedule(3), 2)
    assert a.shape == (8, 2) and float(abs(a).max()) <= 1.0


def test_the_jax_comparison_reports_the_peer_and_ours_with_their_ratio(tmp_path, monkeypatch):
    pytest.importorskip("jax")
    monkeypatch.syspath_prepend(os.path.join(ROOT, "benchmarks"))  # its workers are spawned by module name
    out = tmp_path / "vs_jax.md"
    bench = importlib.import_module("bench_dacer_vs_jax")
    text = bench.main(["--obs", "3", "--act", "2", "--hidden", "16,16", "--steps", "3", "--batch", "8", "--repeats",
                       "1", "--iterations", "2", "--rows", "jax,eager", "--out", str(out)])
    assert out.read_text() == text + "\n"
    with pytest.raises(SystemExit, match=r"worker stopped \(exit code 1\)"):  # it waited for it forever
        bench.main(["--obs", "3", "--act", "2", "--hidden", "16", "--steps",
                    "0", "--batch", "8", "--rows", "jax,eager"])
    got = {r[0]: r for r in rows(text) if r[0] not in ("configuration", "---")}
    assert set(got) == {"JAX DACER peer (jit, policy gradient every update)", "ours, eager"}
    assert float(got["ours, eager"][3].rstrip("x")) > 0 and float(got["ours, eager"][1]) > 0


def test_trained_policy_benchmark_times_both_paths_on_a_run_it_builds(tmp_path):
    out = tmp_path / "tp.md"
    text = _load("bench_trained_policy").main(["--quick", "--out", str(out)])
    assert out.read_text() == text + "\n"
    got = {r[0]: r for r in rows(text) if r[0] in ("networks.act", "TrainedPolicy")}
    assert set(got) == {"networks.act", "TrainedPolicy"} and got["networks.act"][2] == "1.000"
    assert all(float(r[1].split()[0]) > 0 for r in got.values()) and "obs 17, act 6" in text
