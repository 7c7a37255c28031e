"""Keys the chosen algorithm and networks do not read: the run names them in a warning, and each declaration is
checked against behaviour (a key an algorithm says it does not read changes nothing in its updates or its actions,
and a key it says it reads changes something)."""
from __future__ import annotations

import glob
import json
import os
import runpy
import warnings
from typing import Any

import pytest
import torch

from gops_dsacd.create_pkg.create_alg import create_alg
from gops_dsacd.train import UnreadKeyWarning, build
from gops_dsacd.utils.config import KEYS, register_keys, unread_algorithm_keys
from tests.test_algorithms import make_batch, make_kwargs

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SMALL = dict(value_hidden_sizes=[8], policy_hidden_sizes=[8])
DIFFUSION_POLICY = dict(policy_func_type="DIFFUSION", policy_func_name="DiffusionNet", policy_num_steps=3,
                        policy_hidden_activation="mish", entropy_num_samples=20, delay_alpha_update=1)
CONFIGS: dict[str, tuple[str, dict[str, Any]]] = {
    "SAC": ("SAC", {}),
    "TD3": ("TD3", {}),
    "TD3, DiffusionNet": ("TD3", DIFFUSION_POLICY),
    "DSACT": ("DSACT", {}),
    "DSACT, DiffusionNet": ("DSACT", DIFFUSION_POLICY),
    "DACER": ("DACER", DIFFUSION_POLICY),
    # a fixed alpha: the regulator's estimate and target keys counted as read and changed nothing
    "DACER, fixed alpha": ("DACER", {**DIFFUSION_POLICY, "auto_alpha": False}),
    "DSACD, fixed alpha, constant bonus": ("DSACD", {**DIFFUSION_POLICY, "value_num_steps": 3,
                                                      "value_hidden_activation": "mish", "auto_alpha": False,
                                                      "alpha": 0.05, "target_entropy_term": "constant"}),
    "DSACD": ("DSACD", {**DIFFUSION_POLICY, "value_num_steps": 3, "value_hidden_activation": "mish"}),
    # unread without a warning (user review): the chain's clip gradient under the weighted-denoising loss, which
    # sends no gradient through the chain; the target entropy's scale where target_entropy is given; Pop-Art on
    # the mean head under fixed return statistics
    "DSACD, weighted denoising, given target entropy, fixed statistics": (
        "DSACD", {**DIFFUSION_POLICY, "value_num_steps": 3, "value_hidden_activation": "mish",
                  "actor_loss": "weighted_denoising", "target_entropy": -1.5, "value_norm_mode": "fixed"}),
}
# A valid value, away from the default, for every algorithm key (extra keys it needs in the second entry)
ALTERNATIVE: dict[str, Any] = {
    "value_hidden_sizes": [5], "value_hidden_activation": "tanh", "value_output_activation": "tanh",
    "value_min_log_std": 0.2, "value_max_log_std": -0.5, "policy_act_distribution": "GaussDistribution",
    "policy_hidden_sizes": [5], "policy_hidden_activation": "tanh", "policy_output_activation": "tanh",
    "policy_min_log_std": 0.2, "policy_max_log_std": -0.5, "policy_std_type": "parameter",
    "value_learning_rate": 0.02, "policy_learning_rate": 0.02, "alpha_learning_rate": 0.3, "gamma": 0.5, "tau": 0.3,
    "tau_b": 0.4, "auto_alpha": (False, True), "alpha": 0.7, "target_entropy": 3.0, "delay_update": 3,
    "policy_update_start": 1, "next_action_policy": ("online", "target", "target_noisy"), "explore_noise_std": 0.5,
    "target_noise_std": 0.6,
    "target_noise_clip": 0.05, "delay_alpha_update": 2, "entropy_num_samples": 7, "entropy_num_components": 2,
    "target_entropy_scale": 0.2, "explore_noise_scale": 0.4, "value_norm_mode": ("fixed", "running"),
    "value_norm_rate": 0.3,
    "value_norm_scale": 7.0, "value_norm_shift": 2.0, "value_norm_min_std": 3.0,
    "value_mean_estimator": "x0_one_step", "value_mean_head_body": "shared", "value_mean_head_weight": 3.0,
    "value_mean_head_popart": True, "value_chain_target": "residual", "value_spread_calibration": True,
    "value_spread_calibration_rows": 5, "value_mean_samples": 3, "value_ddim_steps": 2,
    "value_sample_clip": 0.5, "value_norm_source": "target", "value_target_statistics": "copy",
    "value_mean_head_target": "sample", "target_selection": "min_shared_noise", "bounded_target": True,
    "target_entropy_term": ("constant", "none"), "actor_loss": ("weighted_denoising", "reparameterised"),
    "actor_candidates": 3,
    "actor_uniform_candidates": 5, "actor_weight_temperature": 3.0, "mirror_target_policy": True,
    "actor_weight_scale": "batch", "actor_entropy_weight": 0.5, "actor_entropy_samples": 3,
    "actor_entropy_bandwidth": 0.3, "policy_clip_gradient": "inward", "value_compile_loss": True,
    **{f"{net}_{k}": v for net in ("policy", "value") for k, v in {
        "num_steps": 2, "schedule": "linear", "beta_min": 0.5, "beta_max": 4.0, "beta_start": 2e-3, "beta_end": 0.3,
        "cosine_s": 0.05, "time_dim": 6, "time_hidden": 6, "compile_chain": True, "matmul_dtype": "bfloat16",
        "sampling_variance": "beta"}.items()},
}
NEEDS = {"mirror_target_policy": dict(buffer_mirror_obs_signs=[1, -1, 1], buffer_mirror_act_signs=[-1, 1])}
NOT_TESTED = {"value_func_type", "value_func_name", "policy_func_type", "policy_func_name",  # they choose the class
              "enable_cuda"}  # needs a GPU


def fingerprint(name: str, **over: Any) -> list[torch.Tensor]:
    """Everything a key could change: the state after three updates on fixed batches, and exploring and
    deterministic actions drawn from one seed."""
    algorithm, config = CONFIGS[name]
    torch.manual_seed(0)
    alg = create_alg(**make_kwargs(algorithm, **{**SMALL, **config, **over}))
    torch.manual_seed(1)
    for it in range(3):
        alg.local_update(make_batch(it, n=16), it)
    torch.manual_seed(2)
    obs = make_batch(9, n=4)["obs"]
    acts = [alg.networks.act(obs, deterministic=False), alg.networks.act(obs, deterministic=True)]
    return [t.detach().clone() for t in alg.networks.state_dict().values()] + acts


def fingerprints_with(name: str, key: str) -> list[list[torch.Tensor]]:
    """The fingerprint with each alternative value of `key` (a tuple in ALTERNATIVE lists several) that the
    algorithm accepts; a value it refuses with an error is not ignored silently, so it counts for neither test.
    The refusal must name the key (or its network argument): one for another reason would drop the key from both
    tests unseen."""
    values = ALTERNATIVE[key] if isinstance(ALTERNATIVE[key], tuple) else (ALTERNATIVE[key],)
    out = []
    for value in values:
        try:
            out.append(fingerprint(name, **{key: value}, **NEEDS.get(key, {})))
        except ValueError as exc:
            bare = key.split("_", 1)[1] if key.startswith(("value_", "policy_")) else key
            assert bare in str(exc), f"{name}: {key}={value!r} refused for another reason: {exc}"
    return out


def identical(a: list[torch.Tensor], b: list[torch.Tensor]) -> bool:
    return len(a) == len(b) and all(x.shape == y.shape and torch.equal(x, y) for x, y in zip(a, b))


def declared(name: str) -> tuple[set[str], set[str]]:
    """(keys read, keys not read) among the testable algorithm keys, as the built algorithm declares them."""
    algorithm, config = CONFIGS[name]
    torch.manual_seed(0)
    alg = create_alg(**make_kwargs(algorithm, **{**SMALL, **config}))
    keys = {k for k, s in KEYS.items() if s.algorithm_key} - NOT_TESTED
    read = keys & alg.keys_read
    return read, keys - read


def test_every_algorithm_key_has_an_alternative_value():
    keys = {k for k, s in KEYS.items() if s.algorithm_key} - NOT_TESTED
    assert keys - set(ALTERNATIVE) == set(), "add the new keys to ALTERNATIVE"


CONFIG_PARAMS = list(CONFIGS)


@pytest.mark.parametrize("name", CONFIG_PARAMS)
def test_a_key_declared_unread_changes_nothing(name):
    """Or is refused with an error: either way it is never ignored silently while the declaration says read."""
    base = fingerprint(name)
    _, unread = declared(name)
    changed = [key for key in sorted(unread)
               if any(not identical(base, after) for after in fingerprints_with(name, key))]
    assert changed == [], f"{name}: declared unread, yet they change the run: {changed}"


# Read, but their alternative changes nothing in three updates of this small setup (why, per key)
READ_WITHOUT_VISIBLE_EFFECT = {
    "value_matmul_dtype": "bfloat16 is used only from 64 rows up",
    "policy_matmul_dtype": "bfloat16 is used only from 64 rows up",
    "value_compile_chain": "compiles only chains of 64 rows and more",
    "policy_compile_chain": "compiles only chains of 64 rows and more",
    "value_compile_loss": "compiles only batches of 64 rows and more",
    "bounded_target": "clips only targets beyond 3 spreads from the mean: none in three small updates",
}


@pytest.mark.parametrize("name", CONFIG_PARAMS)
def test_a_key_declared_read_changes_something(name):
    base = fingerprint(name)
    read, _ = declared(name)
    unchanged = []
    for key in sorted(read - set(READ_WITHOUT_VISIBLE_EFFECT)):
        accepted = fingerprints_with(name, key)
        if accepted and all(identical(base, after) for after in accepted):
            unchanged.append(key)
    assert unchanged == [], f"{name}: declared read, yet they change nothing: {unchanged}"


def _script_kwargs(path: str, tmp_path, **over: Any) -> dict[str, Any]:
    kw = dict(runpy.run_path(path, run_name="not_main")["KWARGS"])
    return {**kw, "save_folder": str(tmp_path / "run"), "progress_bar": False, **over}


def test_another_algorithm_on_a_script_names_the_keys_it_does_not_read(tmp_path):
    script = os.path.join(ROOT, "example_train/dsact/dsact_mlp_veh_meeting_crossroad_offserial.py")
    kw = _script_kwargs(script, tmp_path, algorithm="TD3", value_func_name="ActionValue",
                        policy_func_name="DetermPolicy", policy_num_steps=5)
    with pytest.warns(UnreadKeyWarning) as record:
        build(kw)
    message = str(record[0].message)
    assert message.startswith("TD3 with value network MLP/ActionValue and policy MLP/DetermPolicy does not read ")
    unread = message.split(" does not read ")[1].split(":")[0].split(", ")
    assert {"alpha", "auto_alpha", "policy_num_steps", "policy_min_log_std"} <= set(unread)
    assert not {"tau", "gamma", "value_hidden_sizes", "policy_learning_rate"} & set(unread)


def test_example_scripts_hold_no_key_their_algorithm_does_not_read(tmp_path):
    scripts = sorted(glob.glob(os.path.join(ROOT, "example_train", "*", "*.py")))
    assert len(scripts) > 50
    for i, script in enumerate(scripts):
        with warnings.catch_warnings():
            warnings.simplefilter("error", UnreadKeyWarning)
            build(_script_kwargs(script, tmp_path / str(i)))


def test_an_algorithm_that_declares_nothing_is_not_checked():
    assert unread_algorithm_keys(["tau_b", "alpha"], None) == []
    assert unread_algorithm_keys(["tau_b", "alpha", "seed"], {"alpha"}) == ["tau_b"]  # seed: not an alg key


def test_a_registered_algorithm_key_is_checked():
    register_keys({"my_plugin_alg_rate": KEYS["tau"]}, algorithm_keys=True)
    try:
        assert KEYS["my_plugin_alg_rate"].algorithm_key
        assert unread_algorithm_keys(["my_plugin_alg_rate"], {"tau"}) == ["my_plugin_alg_rate"]
    finally:
        del KEYS["my_plugin_alg_rate"]


def test_a_resumed_run_warns_of_nothing(tmp_path):
    """config.json records the networks' arguments, but not those without effect (another schedule's): resuming
    a DSAC-D run gives no warning."""
    from gops_dsacd.train import train
    from gops_dsacd.utils.cli import parse_args

    script = os.path.join(ROOT, "example_train/dsac_d/dsac_d_diffusion_pendulum_offserial.py")
    kw = _script_kwargs(script, tmp_path, max_iteration=2, buffer_warm_size=32, replay_batch_size=32,
                        eval_interval=2, num_eval_episode=1, apprfunc_save_interval=2, policy_num_steps=2,
                        value_num_steps=2, value_hidden_sizes=[8], policy_hidden_sizes=[8], entropy_num_samples=6)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UnreadKeyWarning)
        folder = train(kw)["save_folder"]
        build(parse_args({}, ["--resume", folder, "--max_iteration", "4"]))
    recorded = json.load(open(os.path.join(folder, "config.json")))
    assert "policy_beta_max" in recorded and "policy_beta_start" not in recorded  # the VP schedule's, not linear's


def test_ray_keys_with_the_serial_trainer_are_named(tmp_path):
    script = os.path.join(ROOT, "example_train/sac/sac_mlp_pendulum_offserial.py")
    with pytest.warns(UnreadKeyWarning, match=r"trainer 'off_serial_trainer' does not read num_buffers, "
                                               r"num_samplers: only the Ray trainers"):
        build(_script_kwargs(script, tmp_path, num_samplers=3, num_buffers=2))


def test_a_resume_warns_only_of_the_unread_keys_it_changes(tmp_path):
    """A run that started with an unread key (alpha_learning_rate for TD3) warned then; its resume does not again,
    unless the resume itself sets such a key to a new value."""
    from gops_dsacd.train import train
    from gops_dsacd.utils.cli import parse_args
    from tests.conftest import pendulum_kwargs

    kw = pendulum_kwargs("TD3", str(tmp_path / "td3"), max_iteration=10, alpha_learning_rate=0.01)
    with pytest.warns(UnreadKeyWarning, match="alpha_learning_rate"):
        folder = train(kw)["save_folder"]
    with warnings.catch_warnings():
        warnings.simplefilter("error", UnreadKeyWarning)
        train(parse_args({}, ["--resume", folder, "--max_iteration", "12"]))
    with pytest.warns(UnreadKeyWarning, match="alpha_learning_rate"):
        train(parse_args({}, ["--resume", folder, "--max_iteration", "14", "--alpha_learning_rate", "0.02"]))


def test_on_the_command_line_an_unread_key_warning_is_one_line(tmp_path):  # a subprocess: 7 s here
    """Python's format added the package's file:line and a source line (`trainer = build(args)`) to every warning."""
    import subprocess
    import sys

    script = os.path.join(ROOT, "example_train", "td3", "td3_mlp_pendulum_offserial.py")
    out = subprocess.run([sys.executable, script, "--max_iteration", "1", "--buffer_warm_size", "256",
                          "--progress_bar", "false", "--tau_b", "0.5", "--save_folder", str(tmp_path / "run")],
                         capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-2000:]
    lines = [line for line in out.stderr.splitlines() if "does not read tau_b" in line]
    assert len(lines) == 1 and lines[0].startswith("warning: TD3 ") and "train.py" not in out.stderr
