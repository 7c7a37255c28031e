import json
import math
import os
import re
import sys
import warnings

import numpy as np
import pytest

from gops_dsacd.create_pkg import create_alg, create_env
from gops_dsacd.create_pkg.registry import Registry, UnknownNameError
from gops_dsacd.train import check_names, train
from gops_dsacd.utils.cli import parse_args
from gops_dsacd.utils.config import KEYS, ConfigError, KeySpec, register_keys, validate_config


def test_unknown_algorithm_lists_known_names():
    with pytest.raises(UnknownNameError) as e:
        create_alg.create_alg(algorithm="SACC")
    msg = str(e.value)
    assert "SACC" in msg and "SAC" in msg and "TD3" in msg and "DSACT" in msg and "did you mean 'SAC'" in msg
    # case, and a Gymnasium task id, lead to the registered name (neither got a suggestion)
    from gops_dsacd.create_pkg.create_env import create_env
    for make, name, meant in ((create_alg.create_alg, {"algorithm": "dsact"}, "DSACT"),
                              (create_env, {"env_id": "Hopper-v5"}, "gym_hopper"),
                              (create_env, {"env_id": "hopper-v5"}, "gym_hopper")):
        with pytest.raises(UnknownNameError, match=f"did you mean '{meant}'"):
            make(**name)


def test_unknown_env_and_register_from_outside():
    with pytest.raises(UnknownNameError, match="gym_hoper"):
        create_env.create_env(env_id="gym_hoper")
    import gymnasium as gym

    create_env.register("test_pendulum_short", lambda max_episode_steps=None, render_mode=None, **kw:
                        gym.make("Pendulum-v1", max_episode_steps=7), overwrite=True)
    env = create_env.create_env(env_id="test_pendulum_short", reward_scale=2.0)
    env.reset(seed=0)
    steps = 0
    while True:
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        steps += 1
        if term or trunc:
            break
    assert steps == 7 and trunc and not term


def test_async_vector_env_builds_an_env_registered_at_run_time_and_register_refuses_run_keys():
    """Spawned workers of AsyncVectorEnv hold only the built-in registry: the factory is resolved in this process
    and shipped to them. Here a built-in name replaced at run time must give the replacement in the workers."""
    import gymnasium as gym

    def short_pendulum(max_episode_steps=None, render_mode=None, steps=5):
        return gym.make("Pendulum-v1", max_episode_steps=steps)

    create_env.register("test_async_runtime_env", short_pendulum, overwrite=True, steps=3)
    envs = create_env.create_vector_env(vector_env_num=2, vector_env_type="async", env_id="test_async_runtime_env")
    try:
        envs.reset(seed=0)
        truncated = [envs.step(envs.action_space.sample())[3] for _ in range(3)]
        assert not truncated[1].any() and truncated[2].all()  # the registered default steps=3 reached the workers
    finally:
        envs.close()
    with pytest.raises(ValueError, match=r"default kwargs \['max_episode_steps'\] are set per run"):
        create_env.register("test_bad_defaults", short_pendulum, max_episode_steps=50)


def test_import_error_of_registered_module_surfaces():
    reg = Registry("alg", "algorithm")
    reg.register("Broken", "gops_dsacd.no_such_module:Thing")
    with pytest.raises(ModuleNotFoundError, match="no_such_module"):
        reg.get("Broken")
    reg.register("Missing", "gops_dsacd.utils.common:no_such_attr")
    with pytest.raises(AttributeError, match="no_such_attr"):
        reg.get("Missing")


def test_duplicate_registration_refused():
    reg = Registry("env", "env_id")
    reg.register("a", print)
    reg.register("a", print)  # the same module, entry and defaults again (a reload): nothing changes
    with pytest.raises(ValueError, match="already registered"):
        reg.register("a", repr)
    with pytest.raises(ValueError, match="already registered"):
        reg.register("a", print, steps=3)


def test_registered_defaults_of_config_keys_are_refused_where_the_run_s_kwargs_win():
    """create_buffer.register("small", ReplayBuffer, buffer_max_size=500) built a buffer of 1 000 000 (the run's
    training default won); an algorithm's registered tau applied, unrecorded in config.json."""
    from gops_dsacd.create_pkg import create_alg, create_buffer
    from gops_dsacd.trainer.buffer.replay_buffer import ReplayBuffer

    with pytest.raises(ValueError, match=r"buffer 'test_small_buffer': default kwargs \['buffer_max_size'\] are config "
                                         r"keys.*allowed: set them in the run's kwargs"):
        create_buffer.register("test_small_buffer", ReplayBuffer, buffer_max_size=500)
    with pytest.raises(ValueError, match=r"alg 'TEST_SAC_TAU': default kwargs \['tau'\]"):
        create_alg.register("TEST_SAC_TAU", "gops_dsacd.algorithm.sac:SAC", tau=0.05)
    assert "test_small_buffer" not in create_buffer.BUFFER_REGISTRY
    create_buffer.register("test_buffer_extra", ReplayBuffer, overwrite=True, not_a_config_key=1)  # others stay
    create_buffer.BUFFER_REGISTRY._entries.pop("test_buffer_extra")


@pytest.mark.parametrize("key,value,needle", [
    ("value_learning_rate", -1e-3, "a number > 0"),
    ("gamma", 1.5, "(0, 1]"),
    ("gamma", 0.0, "(0, 1]"),
    ("max_iteration", "ten", "an integer"),
    ("value_hidden_activation", "swish", "one of"),
    ("value_hidden_sizes", [], "non-empty"),
    ("auto_alpha", "false", "true or false"),
])
def test_bad_values_name_key_and_allowed(key, value, needle):
    with pytest.raises(ConfigError) as e:
        validate_config({key: value})
    assert key in str(e.value) and repr(value) in str(e.value) and needle in str(e.value)


def test_unknown_key_suggests():
    with pytest.raises(ConfigError, match="did you mean 'replay_batch_size'"):
        validate_config({"replay_batch_sise": 3})


def test_every_bad_key_is_reported_in_one_error_a_line_each():
    with pytest.raises(ConfigError) as e:
        validate_config({"gamma": 1.5, "replay_batch_sise": 3, "max_iteration": 100, "auto_alpha": "no"})
    lines = str(e.value).splitlines()
    assert lines[0] == "3 config errors:"
    assert "gamma" in lines[1] and "(0, 1]" in lines[1]
    assert "did you mean 'replay_batch_size'" in lines[2]
    assert "auto_alpha" in lines[3] and "true or false" in lines[3]
    assert len(lines) == 4  # the good key is not named
    assert validate_config({"gamma": 1, "max_iteration": 5}) == {"gamma": 1.0, "max_iteration": 5}


def test_relations_between_keys_are_reported_with_the_bad_values_in_one_pass():
    """README's own example took two passes: the relations were checked only once every value was good, and then
    one at a time."""
    with pytest.raises(ConfigError) as e:
        validate_config({"policy_learning_rate": -1, "gamma": 1.5, "replay_batch_size": 2000, "buffer_warm_size": 1000,
                         "sample_batch_size": 5, "vector_env_num": 2})
    lines = str(e.value).splitlines()
    assert lines[0] == "4 config errors:" and "replay_batch_size=2000 is larger than buffer_warm_size=1000" in lines[3]
    assert "sample_batch_size=5 is not a multiple of vector_env_num=2" in lines[4]
    with pytest.raises(ConfigError) as e:  # a relation with a bad value in it is not checked (nor a crash)
        validate_config({"replay_batch_size": "many", "buffer_warm_size": 1000})
    assert "replay_batch_size" in str(e.value) and "larger than" not in str(e.value)


def test_the_command_line_reports_unknown_flags_unparsable_and_bad_values_together():
    with pytest.raises(ConfigError) as e:
        parse_args({"gamma": 0.99}, ["--gama", "0.9", "--auto_alpha", "maybe", "--tau", "-1", "--seed", "3"])
    lines = str(e.value).splitlines()
    assert lines[0] == "3 config errors:" and len(lines) == 4
    assert "did you mean 'gamma'" in lines[1]
    assert "--auto_alpha 'maybe' is not true or false" in lines[2]
    assert "'tau'" in lines[3] and "(0, 1]" in lines[3]
    with pytest.raises(ConfigError, match="^unexpected command-line argument 'stray'$"):
        parse_args({}, ["stray"])


def test_keys_after_a_double_dash_are_refused_with_where_to_put_them_and_help_beats_a_missing_config(capsys):
    """`-- --seed 3` was reported as an unknown key '' and 'seed' as derived from the env; `--config missing.yaml
    --help` stopped on the missing file before printing the help."""
    with pytest.raises(ConfigError, match="^'--' ends the options.*put --seed 3 before it"):
        parse_args({}, ["--", "--seed", "3"])
    with pytest.raises(SystemExit) as e:
        parse_args({}, ["--config", "/nonexistent/run.yaml", "--help"])
    assert e.value.code == 0 and "--list_keys" in capsys.readouterr().out
    with pytest.raises(ConfigError, match="--config '/nonexistent/run.yaml': No such file"):
        parse_args({}, ["--config", "/nonexistent/run.yaml"])


@pytest.mark.parametrize("over,needle", [
    ({"value_beta_min": 20.0, "value_beta_max": 0.1}, "value_beta_min=20.0 > value_beta_max=0.1"),
    ({"policy_beta_max": 1e5}, "allowed: policy_beta_min >= 0 (or a negative one small enough that every step's "
                               "beta stays positive), and policy_beta_max small enough"),
    ({"value_ddim_steps": 50, "value_num_steps": 5}, "value_ddim_steps=50; allowed: an integer from 1 to "
                                                     "value_num_steps=5"),
])
def test_a_network_s_own_errors_name_the_config_keys_of_its_side(over, needle):
    kw = dict(algorithm="DSACD", obsv_dim=3, action_dim=1, action_type="continu", action_high_limit=[1.0],
              action_low_limit=[-1.0], policy_num_steps=5, value_num_steps=5, policy_hidden_sizes=[8],
              value_hidden_sizes=[8])
    from gops_dsacd.create_pkg.create_alg import create_alg as build_alg

    with pytest.raises(ValueError) as e:
        build_alg(**{**kw, **over})
    assert needle in str(e.value)


def test_half_a_network_pair_is_completed_by_the_algorithm_s_defaults(small_kwargs):
    kw = small_kwargs("DACER", max_iteration=2, policy_func_type="DIFFUSION", policy_num_steps=3)
    for key in ("policy_func_name", "value_func_type", "value_func_name"):
        kw.pop(key, None)
    assert train(kw)["iteration"] == 2  # DACER's default policy name, DiffusionNet, fills the pair
    kw = small_kwargs("DSACT", policy_func_type="DIFFUSION")
    kw.pop("policy_func_name")
    with pytest.raises(UnknownNameError, match="'DIFFUSION/StochaPolicy'"):  # DSACT's default name does not fit
        train(kw)
    assert not os.path.exists(kw["save_folder"])


def test_network_errors_rewrite_only_argument_names_and_keep_their_type():
    from torch import nn

    from gops_dsacd.create_pkg.create_apprfunc import create_network, register

    class Picky(nn.Module):
        def __init__(self, obs_dim, act_dim, size=0, a=1, kind="x"):
            super().__init__()
            if kind == "config":
                raise ConfigError("kind='config' is refused")
            raise ValueError(f"size={size}; allowed: a size of at least 1")

    register("MLP", "TestPicky", Picky, overwrite=True)
    kw = {"value_func_type": "MLP", "value_func_name": "TestPicky", "obsv_dim": 2, "action_dim": 1}
    with pytest.raises(ValueError) as e:
        create_network("value", kw)
    assert str(e.value) == "value_size=0; allowed: a size of at least 1"
    with pytest.raises(ConfigError, match=r"^kind='config' is refused$"):
        create_network("value", {**kw, "value_kind": "config"})


def test_relations():
    with pytest.raises(ConfigError, match="replay_batch_size=512 is larger than buffer_warm_size=100"):
        validate_config({"replay_batch_size": 512, "buffer_warm_size": 100})
    with pytest.raises(ConfigError, match="multiple"):
        validate_config({"sample_batch_size": 5, "vector_env_num": 2})


def test_cli_types_and_yaml(tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("seed: 7\ngamma: 0.9\n")
    base = {"env_id": "gym_pendulum", "algorithm": "SAC", "auto_alpha": True, "seed": 1}
    args = parse_args(base, ["--config", str(cfg), "--auto_alpha", "false", "--seed", "9",
                             "--policy_hidden_sizes", "64,64", "--max_episode_steps", "none", "--tau", "1"])
    assert args["auto_alpha"] is False and args["seed"] == 9 and args["gamma"] == 0.9
    assert args["policy_hidden_sizes"] == [64, 64] and args["max_episode_steps"] is None
    assert isinstance(args["tau"], float) and args["tau"] == 1.0
    with pytest.raises(ConfigError, match="--auto_alpha 'maybe'"):
        parse_args(base, ["--auto_alpha", "maybe"])
    with pytest.raises(ConfigError, match="unknown config key 'sed'"):
        parse_args(base, ["--sed", "3"])
    # a list that starts with a negative entry is a value, not an option name, with or without "="
    signs = parse_args(base, ["--buffer_mirror_act_signs", "-1,1", "--buffer_mirror_obs_signs=-1,1,1"])
    assert signs["buffer_mirror_act_signs"] == [-1, 1] and signs["buffer_mirror_obs_signs"] == [-1, 1, 1]


def test_mirror_signs_of_the_wrong_length_stop_the_run_before_its_folder_exists(tmp_path, small_kwargs):
    kw = small_kwargs("SAC", buffer_mirror_obs_signs=[1, -1], buffer_mirror_act_signs=[-1])  # pendulum: 3 obs
    with pytest.raises(ConfigError, match=r"buffer_mirror_obs_signs=\[1, -1\]; allowed: 3 entries"):
        train(kw)
    assert not (tmp_path / "SAC").exists()


def test_validation_before_anything_is_built(tmp_path, small_kwargs):
    kw = small_kwargs("SAC", gamma=2.0)
    with pytest.raises(ConfigError, match="gamma"):
        train(kw)
    assert not (tmp_path / "SAC").exists()
    with pytest.raises(UnknownNameError, match="value_func_type/value_func_name='MLP/NoSuchNet'"):
        check_names({**small_kwargs("SAC"), "value_func_name": "NoSuchNet"})


def test_example_main_exits_with_one_line(capsys):
    from gops_dsacd.train import main

    with pytest.raises(SystemExit) as e:
        main({"env_id": "gym_pendulum", "algorithm": "SAC"}, ["--gamma", "-1"])
    assert "config error" in str(e.value) and "gamma" in str(e.value)


def test_register_keys_for_plugins():
    register_keys({"my_plugin_rate": KeySpec("float", "a number > 0", lambda v: v > 0)})
    assert validate_config({"my_plugin_rate": 2})["my_plugin_rate"] == 2.0
    with pytest.raises(ConfigError, match="my_plugin_rate"):
        validate_config({"my_plugin_rate": -2})
    # a spec of no known type: AssertionError('unknown spec type number') at the first run that set the key
    with pytest.raises(ValueError, match=r"config key 'my_plugin_count': spec type 'number'; allowed: a KeySpec of "
                                         r"type int, float"):
        register_keys({"my_plugin_count": KeySpec("number")})
    assert "my_plugin_count" not in KEYS


def test_config_json_records_network_defaults_so_a_changed_default_still_rebuilds_the_run(tmp_path, small_kwargs):
    """A DSAC-D run that leaves the DVN's mean-head body, T and the func types to defaults: config.json names them,
    so when a default changes later (here: the registry's default for the DVN) the run still rebuilds as trained."""
    import json
    import os

    from gops_dsacd.create_pkg.create_apprfunc import APPRFUNC_REGISTRY, register
    from gops_dsacd.utils.policy_runner import load_policy

    kw = small_kwargs("DSACD", max_iteration=4, apprfunc_save_interval=4, eval_interval=4, buffer_warm_size=64,
                      policy_num_steps=3, value_num_steps=3)
    for key in ("value_func_type", "value_func_name", "policy_func_type", "policy_func_name", "value_hidden_activation"):
        kw.pop(key)  # DSACD's own defaults: DIFFUSION / DiffusionValueNet, DiffusionNet, mish
    train(kw)
    cfg = json.load(open(os.path.join(kw["save_folder"], "config.json")))
    assert cfg["value_func_name"] == "DiffusionValueNet" and cfg["policy_func_name"] == "DiffusionNet"
    assert cfg["value_mean_head_body"] == "separate" and cfg["value_hidden_activation"] == "mish"
    assert cfg["value_sample_clip"] == 5.0 and cfg["policy_compile_chain"] is False
    assert "value_ddim_steps" not in cfg  # no effect with the mean-head estimator: not recorded (unread keys)
    validate_config(cfg, allow_derived=True)  # every recorded key is a known key with an allowed value
    old = APPRFUNC_REGISTRY.snapshot()
    try:
        register("DIFFUSION", "DiffusionValueNet", "gops_dsacd.apprfunc.diffusion_value_net:DiffusionValueNet",
                 overwrite=True, mean_head_body="shared")  # a later version changes the default
        cfg_without = {k: v for k, v in cfg.items() if k != "value_mean_head_body"}
        assert create_alg.create_alg(**cfg_without).networks.q1.mean_head_body == "shared"  # what an unrecorded run would get
        _, alg, _ = load_policy(kw["save_folder"], 4)  # the saved weights load into the rebuilt networks
        assert alg.networks.q1.mean_head_body == "separate"
        with pytest.raises(ValueError, match=r"iteration='4_opt'; allowed: 'best', 'last' or a saved iteration "
                                             r"number \(4\)"):
            load_policy(kw["save_folder"], "4_opt")
        with pytest.raises(FileNotFoundError, match="no apprfunc_3.pkl"):
            load_policy(kw["save_folder"], 3)
    finally:
        APPRFUNC_REGISTRY.restore(old)


ALGORITHM_KEYS_GIVEN = ("gamma", "tau", "delay_update", "value_learning_rate", "policy_learning_rate",
                        "alpha_learning_rate")


@pytest.mark.parametrize("algorithm", ["SAC", "TD3", "DSACT", "DACER", "DSACD"])
def test_config_json_records_the_algorithm_s_own_defaults_so_a_rebuild_reads_none(tmp_path, small_kwargs,
                                                                                    algorithm):
    """A run that leaves every algorithm key to its default: config.json holds each one that has an effect (with
    the value used), so the algorithm rebuilt from it hands out no default of today's code for them."""
    from gops_dsacd.utils.policy_runner import load_policy

    kw = small_kwargs(algorithm, max_iteration=2, apprfunc_save_interval=2, eval_interval=2, buffer_warm_size=64,
                      policy_num_steps=3, value_num_steps=3)
    for key in ALGORITHM_KEYS_GIVEN:
        kw.pop(key, None)
    if algorithm not in ("DACER", "DSACD"):  # the diffusion chain lengths are read by diffusion networks only
        kw.pop("policy_num_steps"), kw.pop("value_num_steps")
    elif algorithm == "DACER":
        kw.pop("value_num_steps")
    else:  # DSACD's own network defaults: DIFFUSION / DiffusionValueNet and DiffusionNet, mish
        for key in ("value_func_type", "value_func_name", "policy_func_type", "policy_func_name",
                    "value_hidden_activation", "policy_hidden_activation"):
            kw.pop(key)
    built = create_alg.create_alg(**init_args_of(kw))
    assert built.defaults_read.conflicts == set() and built.networks.defaults_read.conflicts == set()
    train(kw)
    cfg = json.load(open(os.path.join(kw["save_folder"], "config.json")))
    assert cfg["tau"] == 0.005 and cfg["gamma"] == 0.99 and cfg["policy_update_start"] == 0
    if algorithm in ("DSACT", "DACER", "DSACD"):
        assert "tau_b" in cfg and cfg["tau_b"] is None  # None: tau's value
        assert cfg["next_action_policy"] == ("online" if algorithm == "DACER" else "target")
    validate_config(cfg, allow_derived=True)
    _, alg, _ = load_policy(kw["save_folder"], 2)
    for reader in (alg.defaults_read, alg.networks.defaults_read):
        assert sorted(k for k in reader.recorded() if k in alg.keys_read) == []
    assert sorted(k for k in alg.keys_read if k not in cfg) == []


def init_args_of(kw):
    from gops_dsacd.utils.init_args import init_args

    env = create_env.create_env(**kw)
    try:
        return init_args(env, make_folder=False, **kw)
    finally:
        env.close()


def test_a_later_change_of_an_algorithm_default_leaves_a_recorded_run_as_it_was(tmp_path, small_kwargs,
                                                                                 monkeypatch):
    """DSACT's next_action_policy default moved to "online" after the run: the run rebuilt from its config.json
    still draws a' from the target policy, as it was trained; a kwargs dict without the key gets the new one."""
    from gops_dsacd.algorithm.dsact import DSACT
    from gops_dsacd.utils.policy_runner import load_policy

    kw = small_kwargs("DSACT", max_iteration=2, apprfunc_save_interval=2, eval_interval=2, buffer_warm_size=64)
    train(kw)
    monkeypatch.setattr(DSACT, "NEXT_ACTION_DEFAULT", "online")
    _, alg, _ = load_policy(kw["save_folder"], 2)
    assert alg.next_action_policy == "target"
    assert create_alg.create_alg(**init_args_of(kw)).next_action_policy == "online"
    # the file holds DSACT's defaults (delay_update 2, ...): another algorithm would take them as given
    path = os.path.join(kw["save_folder"], "config.json")
    with pytest.raises(ConfigError, match="--algorithm SAC with --config of a DSACT run's config.json"):
        parse_args({}, ["--config", path, "--algorithm", "SAC", "--save_folder", str(tmp_path / "sac")])
    assert parse_args({}, ["--config", path, "--algorithm", "DSACT", "--save_folder",
                           str(tmp_path / "again")])["delay_update"] == 2


def test_config_json_records_the_env_s_own_defaults_so_a_changed_default_still_rebuilds_the_env(tmp_path,
                                                                                                monkeypatch):
    """The crossroads' arrival_offset_range default changed once (2026-12-12); runs made before kept no record of
    theirs. config.json's env_kwargs now hold the env class's defaults (the script's values win), so the env
    rebuilt from it is the one trained on after a later default change."""
    import inspect

    from gops_dsacd.env.env_vehicle.veh_meeting_crossroad import VehMeetingCrossroadEnv
    from gops_dsacd.utils.init_args import init_args

    kw = {"env_id": "veh_meeting_crossroad", "algorithm": "SAC", "save_folder": str(tmp_path / "run"),
          "env_kwargs": {"v_ref": 7.0}}
    env = create_env.create_env(**kw)
    args = init_args(env, **kw)
    env.close()
    cfg = json.load(open(tmp_path / "run" / "config.json"))
    assert cfg["env_kwargs"] == args["env_kwargs"]
    assert cfg["env_kwargs"]["v_ref"] == 7.0 and cfg["env_kwargs"]["arrival_offset_range"] == [-1.1, -0.7]
    assert "render_mode" not in cfg["env_kwargs"] and "render_size" not in cfg["env_kwargs"]
    params = [p for p in inspect.signature(VehMeetingCrossroadEnv.__init__).parameters.values()
              if p.default is not inspect.Parameter.empty]
    defaults = tuple((-0.5, 0.5) if p.name == "arrival_offset_range" else p.default for p in params)
    monkeypatch.setattr(VehMeetingCrossroadEnv.__init__, "__defaults__", defaults)  # a later version's default
    assert create_env.create_env(env_id="veh_meeting_crossroad").unwrapped.draws["arrival_offset"] == (-0.5, 0.5)
    rebuilt = create_env.create_env(**cfg)
    assert rebuilt.unwrapped.draws["arrival_offset"] == (-1.1, -0.7) and rebuilt.unwrapped.v_ref == 7.0
    # a new run of another env from this file: its env_kwargs belong to the crossroads, they are not carried over
    path = str(tmp_path / "run" / "config.json")
    other = parse_args({}, ["--config", path, "--env_id", "veh_meeting_static_obstacle", "--save_folder",
                            str(tmp_path / "other")])
    assert other["env_kwargs"] == {}
    given = parse_args({}, ["--config", path, "--env_id", "veh_meeting_static_obstacle", "--env_kwargs",
                            '{"v_ref": 6.0}', "--save_folder", str(tmp_path / "given")])
    assert given["env_kwargs"] == {"v_ref": 6.0}
    assert create_env.env_defaults(create_env.create_env(env_id="gym_pendulum")) == {}  # pinned by its -v1 id


def test_config_json_pins_what_a_vehicle_env_made_of_its_none_defaults(tmp_path, monkeypatch, small_kwargs):
    """reward_weights, error_clips and style_probs default to None, which the env resolves from its tables: config.json recorded None, so a later change of a table (the crossroads' lateral weight changed once,
    2026-12-18) altered a rebuild or a resume unseen. The resolved values are now recorded."""
    from gops_dsacd.env.env_vehicle import meeting_common
    from gops_dsacd.utils.init_args import init_args

    kw = {"env_id": "veh_meeting_crossroad", "algorithm": "SAC", "save_folder": str(tmp_path / "run"),
          "env_kwargs": {"reward_weights": {"lateral": 0.5}, "style_probs": {"normal": 1.0}}}
    env = create_env.create_env(**kw)
    init_args(env, **kw)
    env.close()
    cfg = json.load(open(tmp_path / "run" / "config.json"))["env_kwargs"]
    assert cfg["reward_weights"] == {**meeting_common.REWARD_WEIGHTS, "lateral": 0.5}  # given merged with the table
    assert cfg["error_clips"] == meeting_common.ERROR_CLIPS
    assert cfg["offroad_penalty"] is None  # a rule (the collision penalty), which an evaluation override must move
    assert cfg["style_probs"] == {"aggressive": 0.0, "normal": 1.0, "conservative": 0.0}
    trained = {**meeting_common.REWARD_WEIGHTS, "lateral": 0.5}
    monkeypatch.setattr(meeting_common, "REWARD_WEIGHTS", {**meeting_common.REWARD_WEIGHTS, "speed": 123.0})
    assert create_env.create_env(env_id="veh_meeting_crossroad").unwrapped.weights["speed"] == 123.0  # later table
    rebuilt = create_env.create_env(env_id="veh_meeting_crossroad", env_kwargs=cfg).unwrapped
    assert rebuilt.weights == trained  # as trained
    monkeypatch.undo()
    # a run made before: its config.json holds None for them; it resumes, and is pinned from then on
    run = train(small_kwargs("SAC", env_id="veh_meeting_static_obstacle", max_iteration=4, checkpoint_interval=4,
                             save_folder=str(tmp_path / "old")))
    path = os.path.join(run["save_folder"], "config.json")
    old = json.load(open(path))
    old["env_kwargs"].update(reward_weights=None, error_clips=None)
    json.dump(old, open(path, "w"))
    out = train(parse_args({}, ["--resume", run["save_folder"], "--max_iteration", "6"]))
    assert out["iteration"] == 6
    assert json.load(open(path))["env_kwargs"]["reward_weights"] == meeting_common.REWARD_WEIGHTS


def test_recording_kwargs_notes_the_defaults_handed_out_and_drops_a_key_read_with_two():
    from gops_dsacd.utils.config import RecordingKwargs

    kw = RecordingKwargs({"tau": 0.01})
    assert kw.get("tau", 0.005) == 0.01 and kw.get("gamma", 0.99) == 0.99 and kw.get("tau_b") is None
    assert kw.get("alpha", 0.2) == 0.2 and kw.get("alpha", 3.0) == 3.0  # two code paths, two defaults
    assert kw.recorded() == {"gamma": 0.99, "tau_b": None} and kw.conflicts == {"alpha"}
    assert RecordingKwargs.of(kw) is kw and dict(kw) == {"tau": 0.01}
    assert kw.get("flag", 1) == 1 and kw.get("flag", True) is True and "flag" in kw.conflicts  # 1 is not True


def test_yaml_reads_exponent_numbers_as_numbers(tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("value_learning_rate: 1e-3\npolicy_learning_rate: 3E-4\nseed: 7\nenv_kwargs: {}\n")
    args = parse_args({"env_id": "gym_pendulum", "algorithm": "SAC"}, ["--config", str(cfg)])
    assert args["value_learning_rate"] == 1e-3 and args["policy_learning_rate"] == 3e-4 and args["seed"] == 7


def test_a_bad_algorithm_network_combination_leaves_no_folder(tmp_path, small_kwargs):
    kw = small_kwargs("SAC", policy_func_type="DIFFUSION", policy_func_name="DiffusionNet")
    with pytest.raises(ValueError, match="SAC needs log pi"):
        train(kw)
    assert not os.path.exists(kw["save_folder"])
    from gops_dsacd.train import main

    with pytest.raises(SystemExit) as e:  # one line from an example script
        main(kw, ["--save_folder", kw["save_folder"]])
    assert str(e.value).startswith("error: ") and "SAC needs log pi" in str(e.value)
    with pytest.raises(ValueError, match="policy_beta_min=20.0 > policy_beta_max=1.0"):
        train(small_kwargs("DACER", policy_beta_min=20.0, policy_beta_max=1.0))


def test_a_new_run_refuses_a_folder_that_holds_an_earlier_run(small_kwargs):
    kw = small_kwargs("SAC", max_iteration=20)
    train(kw)
    before = sorted(os.listdir(kw["save_folder"]))
    with pytest.raises(ConfigError, match="already holds an earlier run; continue it with --resume"):
        train({**kw, "seed": 3})
    assert sorted(os.listdir(kw["save_folder"])) == before


def test_a_log_std_bound_past_float32_exp_is_refused():
    """exp(-120) is 0 in float32: log pi came out +inf with policy_min_log_std=-120."""
    with pytest.raises(ConfigError, match=r"'policy_min_log_std' has value -120.0; allowed: a number >= -80"):
        validate_config({"algorithm": "SAC", "env_id": "gym_pendulum", "policy_min_log_std": -120.0})


def test_a_save_folder_that_cannot_be_made_is_a_config_error_naming_it(small_kwargs, tmp_path):
    """It was a FileNotFoundError traceback from os.makedirs."""
    (tmp_path / "a_file").write_text("")
    folder = str(tmp_path / "a_file" / "run")
    with pytest.raises(ConfigError, match=f"save_folder '{folder}' cannot be written: Not a directory"):
        train(small_kwargs("SAC", max_iteration=2, save_folder=folder))


def test_a_failed_resume_leaves_the_run_folder_usable(small_kwargs):
    kw = small_kwargs("SAC", max_iteration=20)
    train(kw)
    folder = kw["save_folder"]
    saved = open(os.path.join(folder, "config.json")).read()
    with pytest.raises(ConfigError, match=r"--resume cannot change what the checkpoint was built with: "
                                          r"policy_hidden_sizes=\[16, 16\] \(the run has \[32, 32\]\)"):
        parse_args({}, ["--resume", folder, "--policy_hidden_sizes", "16,16", "--max_iteration", "30"])
    cfg = {**json.load(open(os.path.join(folder, "config.json"))), "resume_from": folder}
    with pytest.raises(ConfigError, match=r"policy_hidden_sizes=\[16, 16\] \(the run has \[32, 32\]\)"):
        train({**cfg, "policy_hidden_sizes": [16, 16], "max_iteration": 30})  # the same through the Python API
    with pytest.raises(ConfigError, match="a resumed run continues in its own folder"):
        train({**cfg, "save_folder": folder + "_elsewhere"})
    # a checkpoint that does not fit what the config builds (here: a checkpoint of other networks) is named too
    from gops_dsacd.trainer.checkpoint import load_checkpoint, save_checkpoint
    state = load_checkpoint(folder)
    net = state["alg"]["networks"]
    bad = {**state, "alg": {**state["alg"], "networks": {k: v[..., :1] if k.startswith("policy.") and v.dim() else v
                                                         for k, v in net.items()}}}
    save_checkpoint(folder, bad)
    with pytest.raises(ConfigError, match="its checkpoint does not load into what this config builds: "
                                          "RuntimeError: Error.*size mismatch"):
        train({**cfg, "max_iteration": 30})
    save_checkpoint(folder, state)
    assert open(os.path.join(folder, "config.json")).read() == saved
    assert train(parse_args({}, ["--resume", folder, "--max_iteration", "30"]))["iteration"] == 30
    assert json.load(open(os.path.join(folder, "config.json")))["max_iteration"] == 30  # written once it loaded


def test_a_saved_config_json_starts_a_new_run(tmp_path, small_kwargs):
    kw = small_kwargs("SAC", max_iteration=20)
    train(kw)
    cfg = json.load(open(os.path.join(kw["save_folder"], "config.json")))
    assert cfg["action_dim"] == 1  # derived keys are in it
    out = train({**cfg, "save_folder": str(tmp_path / "again")})
    assert out["iteration"] == 20
    with pytest.raises(ConfigError, match="'action_dim'=2 is derived from the env, which gives 1"):
        train({**cfg, "action_dim": 2, "save_folder": str(tmp_path / "wrong")})
    assert not (tmp_path / "wrong").exists()


def test_config_of_a_moved_run_starts_a_new_folder_not_the_run_s_old_path(tmp_path, small_kwargs, monkeypatch,
                                                                          capsys):
    """--config <run>/config.json took the file's save_folder: a run moved elsewhere had its old path made again
    and trained into, silently. It now starts a new folder, and says so (the README alone did)."""
    import shutil
    kw = small_kwargs("SAC", max_iteration=5, save_folder=str(tmp_path / "old"))
    train(kw)
    shutil.move(kw["save_folder"], tmp_path / "moved")
    monkeypatch.chdir(tmp_path)
    capsys.readouterr()
    args = parse_args({}, ["--config", str(tmp_path / "moved" / "config.json")])
    assert args.get("save_folder") is None  # the default: a new timestamped folder under results/
    assert f"is a run's config.json: this is a new run in a new folder, not {tmp_path / 'old'}" in \
        capsys.readouterr().err
    out = train(args)
    assert not (tmp_path / "old").exists() and out["save_folder"].startswith(str(tmp_path / "results"))
    capsys.readouterr()
    given = parse_args({}, ["--config", str(tmp_path / "moved" / "config.json"), "--save_folder", "x"])
    assert given["save_folder"] == "x" and "note:" not in capsys.readouterr().err  # a folder given: nothing to say


def test_an_older_config_json_is_rebuilt_and_resumed_as_the_run_was_built(tmp_path, small_kwargs):
    """A config.json written before a key was recorded: a resume changed that fixed key unseen (the run's value was
    taken to be the new one), and --config filled it from the script in use, not from what the run had."""
    kw = small_kwargs("DSACD", max_iteration=10, policy_func_type="DIFFUSION", policy_func_name="DiffusionNet",
                      value_func_type="DIFFUSION", value_func_name="DiffusionValueNet", policy_num_steps=3,
                      value_num_steps=3, policy_hidden_sizes=[16], value_hidden_sizes=[16], entropy_num_samples=8)
    train(kw)
    path = os.path.join(kw["save_folder"], "config.json")
    cfg = json.load(open(path))
    for key in ("value_sampling_variance", "value_target_statistics", "policy_clip_gradient"):
        cfg.pop(key)
    json.dump(cfg, open(path, "w"))
    with pytest.raises(ConfigError, match=r"value_sampling_variance='beta' \(the run has 'posterior'\)"):
        parse_args({}, ["--resume", kw["save_folder"], "--value_sampling_variance", "beta"])
    # arguments the run's networks do not read (the linear schedule's, under "vp") change nothing: accepted
    parse_args({}, ["--resume", kw["save_folder"], "--policy_beta_start", "0.5", "--value_cosine_s", "0.1"])
    script = {"policy_clip_gradient": "inward", "value_target_statistics": "average", "seed": 5}
    args = parse_args(script, ["--config", path, "--save_folder", str(tmp_path / "again"), "--env_kwargs", "{}"])
    resumed = parse_args(script, ["--resume", kw["save_folder"]])
    for a in (args, resumed):  # the earlier default of a key recorded later; the run's own seed; no script value
        assert a["value_target_statistics"] == "copy" and a["seed"] == cfg["seed"]
        assert a.get("policy_clip_gradient", "hard") == "hard" and "obsv_dim" not in a


def test_half_a_network_pair_that_names_no_network_names_its_keys():
    """DSACD with value_func_type='MLP' alone completes to MLP/DiffusionValueNet, which does not exist: the error
    named no config key."""
    from gops_dsacd.create_pkg.create_alg import create_alg as build_alg

    with pytest.raises(UnknownNameError, match="unknown apprfunc value_func_type/value_func_name='MLP/DiffusionVal"):
        build_alg(algorithm="DSACD", obsv_dim=3, action_dim=1, action_type="continu", action_high_limit=[1.0],
                  action_low_limit=[-1.0], value_func_type="MLP")


@pytest.mark.parametrize("algorithm,over,needle", [
    ("TD3", dict(policy_func_name="StochaPolicy"), "TD3 takes as policy_func_type/policy_func_name a deterministic"),
    ("SAC", dict(policy_act_distribution="DiracDistribution"), "needs policy_act_distribution in TanhGauss"),
    ("DSACT", dict(value_func_name="ActionValue"), "DSACT takes as value_func_type/value_func_name a Gaussian"),
    ("SAC", dict(value_func_name="ActionValueDistri"), "got 'MLP/ActionValueDistri', a Gaussian return"),
    ("SAC", dict(policy_func_name="ActionValue"), "got 'MLP/ActionValue', a scalar Q network"),
    ("SAC", dict(value_func_type="DIFFUSION", value_func_name="DiffusionValueNet"), "a diffusion value network"),
    ("DACER", dict(value_func_name="ActionValue"), "DACER takes as value_func_type/value_func_name a Gaussian"),
    ("TD3", dict(value_func_name="ActionValueDistri", policy_func_name="StochaPolicy"),  # both, a line each
     r"TD3 takes as value_func_type/value_func_name .*\nTD3 takes as policy_func_type/policy_func_name"),
    # the alternatives offered must be ones that work: SAC offered the diffusion policy it had just refused, DACER
    # offered DSACT for a deterministic policy
    ("SAC", dict(policy_func_name="DetermPolicy"), r"a Gaussian policy \(MLP/StochaPolicy\); got 'MLP/DetermPolicy'"),
    ("DACER", dict(policy_func_type="MLP", policy_func_name="DetermPolicy"), "for a deterministic policy use TD3$")])
def test_networks_an_algorithm_cannot_read_are_refused_before_the_run(small_kwargs, algorithm, over, needle):
    # these used to crash after the first evaluation with a shape error, or (a DVN in SAC) train silently
    kw = small_kwargs(algorithm, **over)
    with pytest.raises(ValueError, match=needle):
        train(kw)
    assert not os.path.exists(kw["save_folder"])


def test_a_bad_ini_network_dir_is_refused_before_the_run(tmp_path, small_kwargs, monkeypatch):
    for path, needle in ((str(tmp_path), "is not a file"), (str(tmp_path / "none.pkl"), "is not a file")):
        kw = small_kwargs("SAC", ini_network_dir=path)
        with pytest.raises(ConfigError, match=needle):
            train(kw)
        assert not os.path.exists(kw["save_folder"])
    run = train(small_kwargs("TD3", max_iteration=20, save_folder=str(tmp_path / "td3")))
    pkl = os.path.join(run["save_folder"], "apprfunc", "apprfunc_20.pkl")
    kw = small_kwargs("SAC", ini_network_dir=pkl, save_folder=str(tmp_path / "sac"))
    # both runs' networks are named, and the mismatch summed up (torch's text was cut off mid-word)
    with pytest.raises(ConfigError, match=r"does not load into the SAC networks of this run \(SAC, value "
                                          r"MLP/ActionValue, policy MLP/StochaPolicy\); the file comes from a run of "
                                          r"TD3, value MLP/ActionValue, policy MLP/DetermPolicy: \d+ missing: "):
        train(kw)
    assert not os.path.exists(kw["save_folder"])
    for path, needle in ((os.path.join(run["save_folder"], "config.json"),  # torch said weights_only=False helps
                          r"is not a networks file \(not a file torch.save wrote\)"),
                         (os.path.join(run["save_folder"], "checkpoint", "checkpoint.pt"), r"is not a networks file "
                          r"\(it holds more than tensors.*\(a checkpoint: continue its run with --resume")):
        with pytest.raises(ConfigError, match=needle):
            train(small_kwargs("SAC", ini_network_dir=path, save_folder=str(tmp_path / "sac")))
    assert train(small_kwargs("TD3", max_iteration=20, ini_network_dir=pkl,
                              save_folder=str(tmp_path / "td3_again")))["iteration"] == 20
    monkeypatch.chdir(tmp_path)  # a relative warm-start path is recorded absolute: config.json rebuilds from anywhere
    train(small_kwargs("TD3", max_iteration=20, ini_network_dir=os.path.relpath(pkl), save_folder="td3_rel"))
    with open(tmp_path / "td3_rel" / "config.json") as f:
        assert json.load(f)["ini_network_dir"] == pkl


def test_resume_refuses_what_it_cannot_continue_before_anything_is_written(small_kwargs, tmp_path):
    kw = small_kwargs("SAC", max_iteration=20)
    train(kw)
    folder = kw["save_folder"]
    saved = open(os.path.join(folder, "config.json")).read()
    for argv, needle in (
            (["--save_folder", str(tmp_path / "other")], "a resumed run continues in its own folder"),
            (["--vector_env_num", "1", "--sample_batch_size", "1"], r"vector_env_num=1 \(the run has 2\)"),
            (["--env_kwargs", "{g: 9.0}"], r"env_kwargs=\{'g': 9.0\} \(the run has \{\}\)"),
            (["--algorithm", "TD3"], r"algorithm='TD3' \(the run has 'SAC'\)"),
            (["--trainer", "off_sync_trainer"], r"trainer='off_sync_trainer' \(the run has 'off_serial_trainer'\)"),
            (["--seed", "7"], r"seed=7 \(the run has 0\)"),
            (["--max_episode_steps", "50"], r"max_episode_steps=50 \(the run has None\)"),
            (["--eval_deterministic", "false"], r"eval_deterministic=False \(the run has True\)"),
            (["--num_eval_episode", "7"], r"num_eval_episode=7 \(the run has \d+\)"),
            (["--eval_failure_keys", "raw_reward"], r"eval_failure_keys=\['raw_reward'\] \(the run has \[\]\)"),
            (["--best_network_criterion", "fewest_failures"],
             r"best_network_criterion='fewest_failures' \(the run has 'return'\)"),
            (["--buffer_warm_size", "999"], r"buffer_warm_size=999 \(the run has \d+\)")):
        with pytest.raises(ConfigError, match=needle):
            parse_args({}, ["--resume", folder, *argv])
    # the limit an unset max_episode_steps means (Pendulum's 200), given explicitly, changes nothing: not refused
    assert parse_args({}, ["--resume", folder, "--max_episode_steps", "200"])["max_episode_steps"] == 200
    events = sorted(f for f in os.listdir(folder) if f.startswith("events"))
    with pytest.raises(ConfigError, match=r"max_iteration=10 is below the iteration of the checkpoint \(20\)"):
        train(parse_args({}, ["--resume", folder, "--max_iteration", "10"]))
    assert sorted(f for f in os.listdir(folder) if f.startswith("events")) == events  # the logs were not opened
    with pytest.raises(ConfigError, match="no such folder"):
        parse_args({}, ["--resume", str(tmp_path / "missing")])
    for inside in ("config.json", os.path.join("apprfunc", "apprfunc_20.pkl")):  # the run, not apprfunc/
        with pytest.raises(ConfigError, match=f"is a file.*--resume {re.escape(os.path.abspath(folder))}$"):
            parse_args({}, ["--resume", os.path.join(folder, inside)])
    (tmp_path / "empty").mkdir()
    with pytest.raises(ConfigError, match="no config.json"):
        parse_args({}, ["--resume", str(tmp_path / "empty")])
    os.rename(os.path.join(folder, "checkpoint"), os.path.join(folder, "moved"))
    with pytest.raises(ConfigError, match="no checkpoint at"):
        parse_args({}, ["--resume", folder])
    os.rename(os.path.join(folder, "moved"), os.path.join(folder, "checkpoint"))
    # a --config file under --resume: another run's config.json was blamed for a save_folder never given
    other_run = train(small_kwargs("SAC", max_iteration=2, save_folder=str(tmp_path / "b")))["save_folder"]
    with pytest.raises(ConfigError, match=r"--config .*b/config.json is a run's config.json, with --resume .*, "
                                          r"whose own config.json is read already; allowed: --resume alone"):
        parse_args({}, ["--resume", folder, "--config", os.path.join(other_run, "config.json")])
    (tmp_path / "keys.yaml").write_text(f"save_folder: {tmp_path / 'x'}\nmax_iteration: 40\n")
    with pytest.raises(ConfigError, match=r"--config .*keys.yaml sets save_folder='.*x' with --resume"):
        parse_args({}, ["--resume", folder, "--config", str(tmp_path / "keys.yaml")])
    (tmp_path / "keys.yaml").write_text("max_iteration: 40\n")  # only keys to change: taken
    assert parse_args({}, ["--resume", folder, "--config", str(tmp_path / "keys.yaml")])["max_iteration"] == 40
    assert open(os.path.join(folder, "config.json")).read() == saved
    assert not (tmp_path / "other").exists()


def test_train_with_resume_from_takes_the_run_s_own_keys_for_those_left_out(small_kwargs):
    """train(resume_from=...) without some of the run's keys used to build them from the defaults and write those
    into config.json (reward scale, activation, tau)."""
    from gops_dsacd.train import build

    kw = small_kwargs("DSACT", max_iteration=10, reward_scale=0.1, seed=3, tau=0.5, value_hidden_activation="tanh")
    train(kw)
    partial = {k: v for k, v in kw.items() if k not in ("reward_scale", "seed", "tau", "value_hidden_activation")}
    trainer = build({**partial, "resume_from": kw["save_folder"], "max_iteration": 20})
    assert trainer.alg.tau == 0.5
    trainer._close()
    trainer.log.close()
    with open(os.path.join(kw["save_folder"], "config.json")) as f:
        saved = json.load(f)
    assert (saved["reward_scale"], saved["seed"], saved["tau"], saved["value_hidden_activation"]) == \
        (0.1, 3, 0.5, "tanh")
    assert saved["checkpoint_interval"] is None  # the default follows apprfunc_save_interval, also on resume
    with pytest.raises(ConfigError, match=r"value_hidden_activation='gelu' \(the run has 'tanh'\)"):
        build({**partial, "resume_from": kw["save_folder"], "value_hidden_activation": "gelu"})


def test_a_fixed_return_scale_cannot_be_changed_under_a_loaded_value_network(small_kwargs, tmp_path):
    """The fixed scale is a buffer of the DVN: a checkpoint or an ini_network_dir file would overwrite the new
    value silently while config.json recorded it."""
    kw = small_kwargs("DSACD", max_iteration=10, policy_func_type="DIFFUSION", policy_func_name="DiffusionNet",
                      value_func_type="DIFFUSION", value_func_name="DiffusionValueNet",
                      policy_num_steps=3, value_num_steps=3, policy_hidden_sizes=[16],
                      value_hidden_sizes=[16], value_norm_mode="fixed", value_norm_scale=40.0, entropy_num_samples=8)
    train(kw)
    with pytest.raises(ConfigError, match=r"value_norm_scale=10.0 \(the run has 40.0\)"):
        parse_args({}, ["--resume", kw["save_folder"], "--value_norm_scale", "10"])
    pkl = os.path.join(kw["save_folder"], "apprfunc", "apprfunc_10.pkl")
    new = dict(kw, save_folder=str(tmp_path / "warm"), ini_network_dir=pkl, value_norm_scale=10.0)
    with pytest.raises(ConfigError, match=r"z_std=40.0; this run fixes value_norm_shift=0.0, value_norm_scale=10.0"):
        train(new)
    assert not os.path.exists(new["save_folder"])
    assert train(dict(new, value_norm_scale=40.0))["iteration"] == 10
    from gops_dsacd.utils.cli import check_resume_overrides  # running statistics do not read the fixed scale

    check_resume_overrides({"value_norm_mode": "running", "value_norm_scale": 1.0},
                           {"resume_from": str(tmp_path), "save_folder": str(tmp_path), "value_norm_scale": 10.0})


def test_resume_with_a_chain_of_another_length_is_refused(small_kwargs):
    kw = small_kwargs("DACER", max_iteration=10, policy_num_steps=3)
    train(kw)
    with pytest.raises(ConfigError, match=r"policy_num_steps=5 \(the run has 3\)"):
        parse_args({}, ["--resume", kw["save_folder"], "--policy_num_steps", "5"])
    with pytest.raises(ConfigError, match=r"policy_sampling_variance='beta' \(the run has 'posterior'\)"):
        parse_args({}, ["--resume", kw["save_folder"], "--policy_sampling_variance", "beta"])


def test_resume_uses_the_given_learning_rates_and_fixed_alpha(small_kwargs, tmp_path):
    from gops_dsacd.train import build

    kw = small_kwargs("SAC", max_iteration=20, auto_alpha=False, alpha=0.2)
    train(kw)
    trainer = build(parse_args({}, ["--resume", kw["save_folder"], "--max_iteration", "30",
                                    "--value_learning_rate", "0.0123", "--alpha", "0.05"]))
    n = trainer.networks
    assert [g["lr"] for g in n.optimizers["q1"].param_groups] == [0.0123]
    assert [g["lr"] for g in n.optimizers["q2"].param_groups] == [0.0123]
    assert n.optimizers["q1"].state  # the Adam moments came from the checkpoint
    assert float(n.log_alpha.exp()) == pytest.approx(0.05)
    trainer.log.close()
    trainer.sampler.close()
    # a warm start from saved networks keeps the fixed alpha it is given too
    pkl = os.path.join(kw["save_folder"], "apprfunc", "apprfunc_20.pkl")
    warm = build(small_kwargs("SAC", max_iteration=5, auto_alpha=False, alpha=0.01, ini_network_dir=pkl,
                              save_folder=str(tmp_path / "warm")))
    assert float(warm.networks.log_alpha.exp()) == pytest.approx(0.01)
    warm.log.close()
    warm.sampler.close()


def test_misspelt_env_kwargs_name_the_key():
    from gops_dsacd.create_pkg.create_env import create_env

    with pytest.raises(ValueError, match=r"env_kwargs=\{'horizn': 3\} do not fit env_id='toy_mixture_return'"):
        create_env(env_id="toy_mixture_return", env_kwargs={"horizn": 3})
    # the constructor's own keys, and the closest one (the vehicle envs take them through a **kwargs factory)
    with pytest.raises(ValueError, match=r"'steer_mx' \(did you mean 'steer_max'\?\); allowed keys: lane_width, "
                                         r"v_ref, .*steer_max, accel_max"):
        create_env(env_id="veh_meeting_static_obstacle", env_kwargs={"steer_mx": 0.3})


def test_a_bad_env_kwargs_value_is_one_line_from_a_script_naming_env_kwargs(small_kwargs):
    """A package env's float("a") said only "could not convert string to float: 'a'" (now it names the key, and the
    command adds the env); a Gymnasium env's error in its first step printed a 30-line traceback."""
    from gops_dsacd.train import main

    for env_id, env_kwargs, needle in (
            ("veh_meeting_static_obstacle", {"steer_max": "a"},
             "error: steer_max='a'; allowed: a number (raised while building env_id="
             "'veh_meeting_static_obstacle' with env_kwargs={'steer_max': 'a'}: check those values)"),
            ("gym_pendulum", {"g": "abc"}, "error: TypeError: unsupported operand type(s) for /: 'str' and 'float' "
             "(raised by the first reset and step of env_id='gym_pendulum' with env_kwargs={'g': 'abc'}")):
        kw = small_kwargs("SAC", env_id=env_id, env_kwargs=env_kwargs)
        with pytest.raises(SystemExit) as e:
            main(kw, [])
        assert str(e.value).startswith(needle) or sys.version_info < (3, 11)
        assert not os.path.exists(kw["save_folder"])



def test_a_bad_env_kwargs_value_that_fails_the_first_step_is_noted_before_the_folder(small_kwargs):
    """A Gymnasium env's `--env_kwargs '{g: abc}'` ended in pendulum.py's "unsupported operand type(s) for /: 'str'
    and 'float'", with no word of env_kwargs; the env's own error (and traceback) stays, with a note."""
    from gops_dsacd.train import train

    kw = small_kwargs("SAC", env_kwargs={"g": "abc"})
    with pytest.raises(TypeError) as failed:
        train(kw)
    notes = getattr(failed.value, "__notes__", [])
    assert notes == ["(raised by the first reset and step of env_id='gym_pendulum' with env_kwargs={'g': 'abc'}: "
                     "check those values)"] or sys.version_info < (3, 11)
    assert not os.path.exists(kw["save_folder"])


def test_env_kwargs_cannot_swap_a_gym_task_and_an_envs_own_type_error_is_not_blamed_on_them():
    """env_kwargs={"gym_id": "Walker2d-v5"} built Walker2d under env_id gym_hopper (and its results folder); a
    TypeError from inside an env was reported as "env_kwargs do not fit", with its traceback hidden."""
    from gops_dsacd.create_pkg.create_env import create_env, register

    with pytest.raises(ValueError, match=r"env_kwargs sets gym_id='Walker2d-v5', but env_id='gym_hopper' is the "
                                         r"Gymnasium task 'Hopper-v5'"):
        create_env(env_id="gym_hopper", env_kwargs={"gym_id": "Walker2d-v5"})

    def broken_env(scale=1.0, max_episode_steps=None, render_mode=None):
        return np.zeros(3, bogus_key=scale)  # a bug inside the env, not a bad key

    register("test_broken_env_kwargs", broken_env, overwrite=True)
    with pytest.raises(TypeError, match="bogus_key"):
        create_env(env_id="test_broken_env_kwargs", env_kwargs={"scale": 2.0})
    with pytest.raises(ValueError, match=r"env_kwargs=\{'scal': 2.0\} do not fit env_id='test_broken_env_kwargs'"):
        create_env(env_id="test_broken_env_kwargs", env_kwargs={"scal": 2.0})


def test_an_env_that_fails_on_its_first_step_fails_before_the_results_folder_exists(small_kwargs):
    kw = small_kwargs("SAC", env_kwargs={"g": "x"})  # Pendulum reads g only in step()
    with pytest.raises(TypeError):
        train(kw)
    assert not os.path.exists(kw["save_folder"])  # a corrected rerun is not blocked by a half-made folder


def test_a_ray_run_that_cannot_start_its_actors_leaves_no_folder(small_kwargs):
    pytest.importorskip("ray")
    import ray

    if ray.is_initialized():  # the check applies to a cluster the run starts itself
        pytest.skip("a Ray cluster is already running in this process")
    kw = small_kwargs("SAC", trainer="off_async_trainer", num_samplers=1, num_algs=2, learner_num_cpus=2,
                      ray_num_cpus=2)
    with pytest.raises(ConfigError, match="= 5 CPUs but the Ray cluster has 2"):
        train(kw)
    assert not os.path.exists(kw["save_folder"])
    assert not ray.is_initialized()


def test_the_gops_calling_sequence_records_the_network_arguments_too(tmp_path):
    """create_env -> init_args (writes config.json) -> create_alg -> ... -> create_trainer: config.json must name
    the networks' defaults as build() does, else a resume reads DSACD's missing value_target_statistics as a run
    made before that key existed and continues under the other rule."""
    from gops_dsacd.create_pkg.create_buffer import create_buffer
    from gops_dsacd.create_pkg.create_evaluator import create_evaluator
    from gops_dsacd.create_pkg.create_sampler import create_sampler
    from gops_dsacd.create_pkg.create_trainer import create_trainer
    from gops_dsacd.utils.init_args import init_args
    from tests.conftest import pendulum_kwargs

    kw = pendulum_kwargs("DSACD", str(tmp_path / "run"), policy_num_steps=3, value_num_steps=3)
    for key in ("value_func_type", "value_func_name", "policy_func_type", "policy_func_name"):
        kw.pop(key)
    env = create_env.create_env(**kw)
    args = init_args(env, **kw)
    alg = create_alg.create_alg(**args)
    trainer = create_trainer(alg, create_sampler(**args), create_buffer(**args), create_evaluator(**args), **args)
    trainer.log.close()
    trainer._close()
    cfg = json.load(open(tmp_path / "run" / "config.json"))
    assert cfg["value_func_name"] == "DiffusionValueNet" and cfg["value_target_statistics"] == "average"


@pytest.mark.parametrize("key, value", [("algorithm", "DSAC_T"), ("trainer", "off_serail_trainer"),
                                        ("policy_func_name", "NoSuchPolicy"), ("algorithm", None)])
def test_gops_sequence_refuses_a_misspelt_name_before_writing_the_folder(tmp_path, key, value):
    """init_args writes config.json; an unknown registry name found only later left a folder that refused the rerun."""
    from gops_dsacd.utils.init_args import init_args
    from tests.conftest import pendulum_kwargs

    kw = pendulum_kwargs("SAC", str(tmp_path / "run"))
    env = create_env.create_env(**kw)
    if value is None:
        kw.pop(key)
    else:
        kw[key] = value
    with pytest.raises((UnknownNameError, ConfigError), match=key):
        init_args(env, **kw)
    assert not (tmp_path / "run").exists()


def test_bad_input_found_before_the_env_is_built_and_named(tmp_path, small_kwargs, monkeypatch):
    import numpy as np

    from gops_dsacd.create_pkg import create_env as env_module
    built = []
    real = env_module.create_env
    monkeypatch.setattr("gops_dsacd.train.create_env", lambda **kw: built.append(1) or real(**kw))
    base = small_kwargs("SAC")
    no_batch = {k: v for k, v in base.items() if k != "replay_batch_size"}
    for kw, needle in (({**no_batch, "buffer_warm_size": 100}, "buffer_warm_size"),  # below the default batch 256
                       ({**base, "seed": 2 ** 40}, "seed"), ({**base, "save_folder": " "}, "save_folder"),
                       ({**base, "env_kwargs": {"g": np.float32(9.81)}}, "env_kwargs")):
        with pytest.raises(ConfigError, match=needle):
            train(kw)
    assert not built and not (tmp_path / "SAC").exists()  # nothing built, no half-written folder
    import torch
    if not torch.cuda.is_available():
        with pytest.raises(ConfigError, match="enable_cuda"):
            train({**small_kwargs("SAC"), "enable_cuda": True})


def test_command_line_prefixes_derived_keys_config_files_and_env_kwargs_numbers(tmp_path):
    with pytest.raises(ConfigError, match="unknown config key 'max_iter'"):
        parse_args({"env_id": "gym_pendulum", "algorithm": "SAC"}, ["--max_iter", "5"])
    with pytest.raises(ConfigError, match="'obsv_dim' is derived from the env"):
        parse_args({"env_id": "gym_pendulum", "algorithm": "SAC"}, ["--obsv_dim", "3"])
    args = parse_args({"env_id": "gym_pendulum", "algorithm": "SAC"}, ["--env_kwargs", "{a: 1e-3}"])
    assert args["env_kwargs"] == {"a": 0.001}
    twice = tmp_path / "twice.yaml"
    twice.write_text("seed: 1\nseed: 2\n")
    for path, needle in ((str(twice), "given twice"), (str(tmp_path / "none.yaml"), "No such file")):
        with pytest.raises(ConfigError, match=needle):
            parse_args({"env_id": "gym_pendulum", "algorithm": "SAC"}, ["--config", path])


def test_register_refuses_malformed_lazy_entries_and_names_a_missing_module():
    registry = Registry("env", "env_id")
    for bad in (":Thing", "a:b:c", "mod:", "mod:attr "):
        with pytest.raises(ValueError, match="package.module:attribute"):
            registry.register("x", bad)
    registry.register("missing", "no_such_package.envs:make")
    with pytest.raises(ModuleNotFoundError, match="env 'missing' is registered as 'no_such_package.envs:make'"):
        registry.get("missing")
    registry.register("constant", "math:pi")
    with pytest.raises(TypeError, match="not callable"):
        registry.get("constant")


def test_yaml_merge_keys_still_work_and_a_missing_dependency_is_not_blamed_on_the_entry(tmp_path, monkeypatch):
    from gops_dsacd.utils.cli import parse_value
    assert parse_value("env_kwargs", "{<<: {seed: 1}, tau: 2}") == {"seed": 1, "tau": 2}
    with pytest.raises(ConfigError, match="given twice"):
        parse_value("env_kwargs", "{a: 1, a: 2}")
    with pytest.raises(ConfigError, match="cannot be a mapping key"):
        parse_value("env_kwargs", "{[1]: 2}")
    with pytest.raises(ConfigError, match=r"'g:1' reads as a key without a value; write a space after the colon, "
                                          r"e.g. \{g: 1\}"):  # was: "is not a YAML mapping", or a key 'g:1'
        parse_value("env_kwargs", "{g:1}")
    assert parse_value("env_kwargs", "{url: 'http://x'}") == {"url": "http://x"}  # a colon inside a value is fine
    package = tmp_path / "tools_extra"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "envs.py").write_text("import tools_missing_dependency\n\ndef make():\n    pass\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    registry = Registry("env", "env_id")
    registry.register("x", "tools_extra.envs:make")
    with pytest.raises(ModuleNotFoundError, match="No module named 'tools_missing_dependency'"):
        registry.get("x")  # the module exists: its own import error, not "registered as ... but there is no module"
    # a typo in the entry: one line from the scripts (ValueErrors), with a close match for the attribute
    (package / "good.py").write_text("def make_point_env():\n    pass\n")
    registry.register("y", "tools_extra.goood:make_point_env")
    with pytest.raises(ModuleNotFoundError, match=r"env 'y' is registered as 'tools_extra.goood:make_point_env', "
                                                  r"but there is no module 'tools_extra.goood'") as missing:
        registry.get("y")
    assert isinstance(missing.value, ValueError)
    registry.register("z", "tools_extra.good:make_pointenv")
    with pytest.raises(AttributeError, match=r"has no attribute 'make_pointenv' \(did you mean 'make_point_env'\?\)"
                       ) as typo:
        registry.get("z")
    assert isinstance(typo.value, ValueError)


def test_an_algorithm_s_own_default_gamma_reaches_the_evaluator_and_config_json(tmp_path):
    """The value bias (and the analysis tools) read gamma from the config, 0.99 where it is absent: a plugin
    algorithm with another default discount had its bias computed with 0.99."""
    from gops_dsacd.algorithm.sac import SAC
    from gops_dsacd.create_pkg import create_alg
    from gops_dsacd.train import build
    from tests.conftest import pendulum_kwargs

    class FarSightedSAC(SAC):
        def __init__(self, **kwargs):
            super().__init__(**{"gamma": 0.9, **kwargs})

    create_alg.register("TEST_FAR_SAC", FarSightedSAC, overwrite=True)
    kw = pendulum_kwargs("TEST_FAR_SAC", str(tmp_path / "run"), value_func_name="ActionValue")
    assert "gamma" not in kw
    trainer = build(kw)
    try:
        assert trainer.evaluator.gamma == 0.9
        with open(os.path.join(kw["save_folder"], "config.json")) as f:
            assert json.load(f)["gamma"] == 0.9
    finally:
        trainer.log.close()
        trainer._close()


def test_plugins_are_imported_before_the_checks_and_when_a_run_is_rebuilt(tmp_path, monkeypatch):
    """A run's own register() calls live in a module named by `plugins`: config.json then rebuilds the run in a new
    process (resume, --config, example_run), where the names were unknown before."""
    import sys

    from gops_dsacd.create_pkg.create_env import ENV_REGISTRY
    from gops_dsacd.utils.init_args import load_config

    (tmp_path / "test_plugin_mod_abc.py").write_text(
        "from gops_dsacd.create_pkg.create_env import register\n"
        "register('test_plugin_env_abc', 'gops_dsacd.env.env_gym.gym_mujoco:make_gym_env', overwrite=True,\n"
        "         gym_id='Pendulum-v1')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    kw = {"algorithm": "SAC", "env_id": "test_plugin_env_abc", "plugins": ["test_plugin_mod_abc"]}
    with pytest.raises(UnknownNameError, match="test_plugin_env_abc"):
        check_names({k: v for k, v in kw.items() if k != "plugins"})
    check_names(validate_config(kw))  # validate_config imported the plugin
    # a new process: neither the module nor its entry is there; config.json names the plugin
    ENV_REGISTRY._entries.pop("test_plugin_env_abc")
    sys.modules.pop("test_plugin_mod_abc")
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "config.json").write_text(json.dumps(kw))
    assert load_config(str(tmp_path / "run"))["env_id"] in ENV_REGISTRY
    with pytest.raises(ConfigError, match=r"'plugins' names module 'no_such_plugin_xyz', which is not importable"):
        validate_config({**kw, "plugins": ["no_such_plugin_xyz"]})
    with pytest.raises(ConfigError, match=r"'plugins' has value 'test_plugin_mod_abc'; allowed: a list"):
        validate_config({**kw, "plugins": "test_plugin_mod_abc"})


def test_a_plugin_s_own_error_keeps_its_traceback_and_a_one_line_error_says_where_in_user_code(tmp_path, monkeypatch,
                                                                                                 capsys):
    """A ValueError raised by a plugin at import (or by its env's step) was shrunk to one line by the scripts, with
    no file or line of the plugin."""
    from gops_dsacd.create_pkg.registry import ModuleImportError, Registry
    from gops_dsacd.train import main

    (tmp_path / "plugin_that_raises_xyz.py").write_text("SETTING = int('not-a-number')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(ModuleImportError, match="plugin module 'plugin_that_raises_xyz' failed to import "
                                                r"\(ValueError: invalid literal") as e:
        parse_args({"algorithm": "SAC", "env_id": "gym_pendulum"}, ["--plugins", "[plugin_that_raises_xyz]"])
    assert isinstance(e.value.__cause__, ValueError)  # the traceback reaches the plugin's line
    registry = Registry("thing", "thing_name")
    registry.register("lazy", "plugin_that_raises_xyz:SETTING")
    with pytest.raises(ModuleImportError, match="thing 'lazy': its module 'plugin_that_raises_xyz' failed"):
        registry.get("lazy")
    (tmp_path / "plugin_env_that_raises_xyz.py").write_text(
        "import gymnasium as gym, numpy as np\n"
        "from gops_dsacd.create_pkg.create_env import register\n"
        "class Env(gym.Env):\n"
        "    observation_space = gym.spaces.Box(-1, 1, (3,), np.float32)\n"
        "    action_space = gym.spaces.Box(-1, 1, (1,), np.float32)\n"
        "    def reset(self, *, seed=None, options=None):\n"
        "        return np.zeros(3, np.float32), {}\n"
        "    def step(self, action):\n"
        "        return np.zeros(1).reshape(7, 3), 0.0, False, False, {}\n"
        "register('plugin_env_that_raises_xyz', lambda max_episode_steps=None, render_mode=None: Env(),\n"
        "         overwrite=True)\n")
    with pytest.raises(SystemExit) as stop:
        main({"algorithm": "SAC", "env_id": "plugin_env_that_raises_xyz", "plugins": ["plugin_env_that_raises_xyz"],
              "save_folder": str(tmp_path / "run")}, [])
    assert str(stop.value).startswith("error: cannot reshape array of size 1 into shape (7,3) (raised in ")
    assert str(stop.value).endswith("plugin_env_that_raises_xyz.py:9)") and not (tmp_path / "run").exists()
    with pytest.raises(SystemExit, match=r"^config error: config key 'gamma' has value 3; allowed: a number in "
                                         r"\(0, 1\]$"):  # the package's own checks: no location
        main({"algorithm": "SAC", "env_id": "gym_pendulum", "gamma": 3}, [])


def test_a_copied_script_and_a_compiled_library_are_not_named_as_user_code(tmp_path):
    """An example_run script copied out of the repository (or run from a pip-installed package) had its own main
    named in every error; a numpy error was placed in 'numpy/random/_generator.pyx' (a relative frame)."""
    import importlib.util

    from gops_dsacd.utils.cli import run_cli

    script = tmp_path / "my_copy_of_run_policy.py"
    script.write_text("import numpy as np\n"
                      "def main():\n"
                      "    raise ValueError(\"no config.json in '/nonexistent'\")\n"
                      "def draw():\n"
                      "    return np.random.default_rng(0).choice(3, size=5, replace=False)\n")
    spec = importlib.util.spec_from_file_location("my_copy_of_run_policy", script)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    with pytest.raises(SystemExit, match=r"^error: no config.json in '/nonexistent'$"):
        run_cli(module.main)
    with pytest.raises(SystemExit) as stop:
        run_cli(module.draw)
    assert str(stop.value).startswith("error: Cannot take a larger sample") and "raised in" not in str(stop.value)


def test_a_ray_trainer_without_ray_installed_exits_with_one_line_saying_what_to_install(small_kwargs, monkeypatch):
    import sys

    from gops_dsacd.train import main

    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    kw = small_kwargs("SAC", trainer="off_sync_trainer")
    with pytest.raises(SystemExit, match=r"^error: trainer='off_sync_trainer' runs on Ray, which cannot be imported "
                                         r"here \(.*\); install it with pip install \"ray\[default\]>=2.9\""):
        main(kw, [])
    assert not os.path.exists(kw["save_folder"])


def test_a_key_that_a_plugin_registers_can_be_set_on_the_command_line(tmp_path, monkeypatch):
    """The parser was built from KEYS before the plugins were imported: --key of a plugin was 'unknown'."""
    (tmp_path / "test_plugin_keys_qrs.py").write_text(
        "from gops_dsacd.utils.config import KeySpec, register_keys\n"
        "register_keys({'test_plugin_scale_qrs': KeySpec('float', 'a number > 0', lambda v: v > 0)}, "
        "overwrite=True)\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    args = parse_args({"plugins": ["test_plugin_keys_qrs"]}, ["--test_plugin_scale_qrs", "3"])
    assert args["test_plugin_scale_qrs"] == 3.0
    import sys

    from gops_dsacd.utils.config import KEYS

    KEYS.pop("test_plugin_scale_qrs")  # a new process: named only in the --config file
    sys.modules.pop("test_plugin_keys_qrs")
    (tmp_path / "over.yaml").write_text("plugins: [test_plugin_keys_qrs]\n")
    assert parse_args({}, ["--config", str(tmp_path / "over.yaml"), "--test_plugin_scale_qrs=2"])[
        "test_plugin_scale_qrs"] == 2.0
    with pytest.raises(ConfigError, match="'test_plugin_scale_qrs' has value -1.0"):
        parse_args({"plugins": ["test_plugin_keys_qrs"]}, ["--test_plugin_scale_qrs", "-1"])
    # --plugins as a bare module name or comma-separated names (the YAML list was the only form taken)
    for text in ("test_plugin_keys_qrs", "[test_plugin_keys_qrs]", "test_plugin_keys_qrs, json"):
        args = parse_args({}, ["--plugins", text, "--test_plugin_scale_qrs", "4"])
        assert args["plugins"][0] == "test_plugin_keys_qrs" and args["test_plugin_scale_qrs"] == 4.0


def test_every_plugin_module_imported_is_recorded_so_the_run_rebuilds(tmp_path, monkeypatch, small_kwargs):
    """--plugins (or a --config file's plugins) replaced the script's or the resumed run's list: the run trained,
    since the dropped module was imported already, but config.json no longer named the module that registers its
    env or algorithm, and run_policy and the next --resume failed with 'unknown alg'."""
    (tmp_path / "test_plugin_first_uvw.py").write_text("")
    (tmp_path / "test_plugin_second_uvw.py").write_text("")
    monkeypatch.syspath_prepend(str(tmp_path))
    script = {"algorithm": "SAC", "env_id": "gym_pendulum", "plugins": ["test_plugin_first_uvw"]}
    args = parse_args(script, ["--plugins", "test_plugin_second_uvw"])
    assert args["plugins"] == ["test_plugin_second_uvw", "test_plugin_first_uvw"]
    (tmp_path / "over.yaml").write_text("plugins: [test_plugin_second_uvw]\n")
    assert parse_args(script, ["--config", str(tmp_path / "over.yaml")])["plugins"] == [
        "test_plugin_second_uvw", "test_plugin_first_uvw"]
    assert parse_args(script, [])["plugins"] == ["test_plugin_first_uvw"]  # nothing added where nothing else named
    assert "plugins" not in parse_args({"algorithm": "SAC", "env_id": "gym_pendulum"}, [])
    from gops_dsacd.train import train  # a resume with --plugins keeps the run's own module in config.json
    folder = train(small_kwargs("SAC", max_iteration=2, plugins=["test_plugin_first_uvw"]))["save_folder"]
    train(parse_args({}, ["--resume", folder, "--plugins", "test_plugin_second_uvw", "--max_iteration", "3"]))
    with open(os.path.join(folder, "config.json")) as f:
        assert json.load(f)["plugins"] == ["test_plugin_second_uvw", "test_plugin_first_uvw"]


def test_help_and_list_keys_say_what_each_key_means_and_what_the_script_sets(capsys):
    """--help listed 279 lines of bare `--key TYPE`; --list_keys ran the allowed values into the meaning and did not
    show the script's value."""
    from gops_dsacd.utils.cli import parse_args

    defaults = {"algorithm": "SAC", "env_id": "gym_pendulum", "eval_interval": 500}
    with pytest.raises(SystemExit):
        parse_args({**defaults, "policy_num_steps": 7}, ["--list_keys"])
    assert "| 7 (not read by SAC and its networks: it changes nothing)" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        parse_args(defaults, ["--list_keys"])
    lines = {line.split()[0]: line for line in capsys.readouterr().out.splitlines()}
    assert lines["eval_interval"].endswith("an integer >= 1 | iterations between evaluations | 500")
    # the algorithm's and networks' own defaults, from building them (they were "the algorithm's default")
    assert lines["gamma"].endswith("| discount factor | (not set: SAC's or its networks' default, 0.99)")
    assert lines["value_hidden_activation"].endswith("(not set: SAC's or its networks' default, 'gelu')")
    assert lines["value_num_steps"].endswith("| (not read by SAC and its networks)")  # SAC reads none
    assert lines["actor_loss"].endswith("| (not read by SAC and its networks)")  # it said "not set"
    assert lines["checkpoint_interval"].endswith("| (not set: the default, None)")  # the value, where it is shared
    assert lines["num_eval_episode"].endswith("| (not set: the default, 10)")
    assert " true or false | " in lines["record_value_bias"]
    with pytest.raises(SystemExit):
        parse_args(defaults, ["--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "--eval_interval INT iterations between evaluations; allowed: an integer >= 1; this script: 500" in out


def test_list_keys_shows_the_values_of_config_and_the_command_line(capsys, tmp_path):
    """--list_keys printed the script's dict only, whatever --config and the command line set."""
    from gops_dsacd.utils.cli import parse_args

    (tmp_path / "c.yaml").write_text("eval_interval: 700\ntau: 0.01\n")
    defaults = {"algorithm": "SAC", "env_id": "gym_pendulum", "eval_interval": 500}
    with pytest.raises(SystemExit):
        parse_args(defaults, ["--config", str(tmp_path / "c.yaml"), "--gamma", "0.95", "--list_keys"])
    lines = {line.split()[0]: line for line in capsys.readouterr().out.splitlines()}
    assert lines["eval_interval"].endswith("| 700") and lines["tau"].endswith("| 0.01")
    assert lines["gamma"].endswith("| 0.95")
    with pytest.raises(SystemExit):  # an env that cannot be built: the listing still comes, and says why
        parse_args({"algorithm": "SAC", "env_id": "gym_pendulum", "env_kwargs": {"no_such_kwarg": 1}}, ["--list_keys"])
    out = capsys.readouterr().out
    assert "eval_interval" in out and out.splitlines()[-1].startswith(
        "# the algorithm's and networks' own defaults are not shown: building them failed (ValueError: env_kwargs=")
    # a command with an error still lists (the unknown-key message sends users to --list_keys), and says so
    with pytest.raises(SystemExit) as stop:
        parse_args(defaults, ["--gama", "0.9", "--eval_interval", "0", "--list_keys"])
    lines = capsys.readouterr().out.splitlines()
    note = lines.index("# the command has an error, so the values above are the script's alone:")
    assert stop.value.code == 0 and all(ln.startswith("#   ") for ln in lines[note + 1:])
    assert any("unknown config key 'gama'" in ln for ln in lines[note:]) and "'eval_interval' has value 0" in lines[-1]
    assert [ln for ln in lines if ln.startswith("eval_interval ")][0].endswith("| 500")
    assert [ln for ln in lines if ln.startswith("gamma ")][0].endswith("(not set: SAC's or its networks' default, 0.99)")


def test_refusals_offer_alternatives_that_take_the_run_s_networks(small_kwargs):
    """SAC with DiffusionNet offered DACER and DSACT, which then refused the script's scalar critic; DSAC-D from
    the DSAC-T script offered DACER, which refuses its Gaussian policy."""
    with pytest.raises(ValueError, match=r"use DACER or DSACT .*value_func_name='ActionValueDistri'"):
        train(small_kwargs("SAC", policy_func_type="DIFFUSION", policy_func_name="DiffusionNet"))
    with pytest.raises(ValueError, match=r"for a Gaussian critic use DSACT \(DACER with a diffusion policy\)"):
        train(small_kwargs("DSACD"))  # the DSAC-T networks: Gaussian critic and policy
    with pytest.raises(ValueError, match=r"for a Gaussian critic use DACER$"):
        train(small_kwargs("DSACD", policy_func_type="DIFFUSION", policy_func_name="DiffusionNet"))


def test_an_unknown_network_of_a_run_is_named_by_its_keys_and_the_plugins_hint():
    """Rebuilding a run whose network a missing plugin registered said 'unknown apprfunc func_type/func_name=...',
    with no word of the run's keys or of `plugins`."""
    from gops_dsacd.create_pkg.create_apprfunc import network_config_keys
    from gops_dsacd.create_pkg.registry import UnknownNameError

    with pytest.raises(UnknownNameError, match=r"unknown apprfunc value_func_type/value_func_name='MLP/MyQ'; known: "
                                               r".*names the module that registers them in its `plugins` key"):
        network_config_keys({"value_func_type": "MLP", "value_func_name": "MyQ", "obsv_dim": 3, "action_dim": 1})


def test_a_warm_start_from_networks_built_with_other_keys_of_the_same_shapes_is_warned_about(tmp_path,
                                                                                            small_kwargs):
    """A diffusion policy's steps and schedule are not in its weights: a file of a T = 3 VP run loaded silently into
    a cosine (or T = 4) chain, whose time input then means another noise level."""
    from gops_dsacd.train import InitialNetworksWarning

    small = dict(max_iteration=2, policy_hidden_sizes=[16], entropy_num_samples=8)
    run = train(small_kwargs("DACER", policy_num_steps=3, save_folder=str(tmp_path / "t3"), **small))
    pkl = os.path.join(run["save_folder"], "apprfunc", "apprfunc_2.pkl")
    with pytest.warns(InitialNetworksWarning, match=r"ini_network_dir=.*apprfunc_2.pkl' comes from a run whose "
                                                    r"networks were built with policy_num_steps=3 \(this run: 4\), "
                                                    r"policy_schedule='vp' \(this run: 'cosine'\): the weights load"):
        train(small_kwargs("DACER", policy_num_steps=4, policy_schedule="cosine", ini_network_dir=pkl,
                           save_folder=str(tmp_path / "cos"), **small))
    with warnings.catch_warnings(record=True) as seen:  # the same keys: nothing to say of them
        warnings.simplefilter("always", InitialNetworksWarning)
        train(small_kwargs("DACER", policy_num_steps=3, ini_network_dir=pkl, save_folder=str(tmp_path / "same"),
                           alpha=0.5, **small))
    said = [str(w.message) for w in seen if issubclass(w.category, InitialNetworksWarning)]
    assert not any("comes from a run whose networks" in m for m in said), said
    # but the file's trained alpha replaced the run's alpha=0.5 unsaid, config.json still saying 0.5 (user review)
    import torch

    trained_alpha = math.exp(float(torch.load(pkl)["log_alpha"]))
    assert [m for m in said if "trained entropy coefficient" in m] == [
        f"ini_network_dir={pkl!r} holds a trained entropy coefficient alpha={trained_alpha:.4g}: with auto_alpha "
        "this run starts from it, not from its alpha=0.5 (config.json records the latter); auto_alpha=False keeps "
        "the configured alpha fixed"]
    # the file's algorithm is named where it differs, by the registered names config.json records (diff review)
    from gops_dsacd.train import _warn_of_a_loaded_alpha

    alg = create_alg.create_alg(**small_kwargs("DACER", policy_num_steps=3, **small), obsv_dim=3, action_dim=1,
                                action_high_limit=[2.0], action_low_limit=[-2.0])
    before = {"log_alpha": alg.networks.log_alpha.detach().clone() + 1.0}
    for name, said in (("DACER", ""), ("DSACD", " (trained by DACER, this run is DSACD)")):
        with pytest.warns(InitialNetworksWarning) as w:
            _warn_of_a_loaded_alpha(alg, pkl, before, {"algorithm": name})
        message = str(w[0].message)
        assert f"{said}: with auto_alpha" in message and (said or "trained by" not in message)
    with warnings.catch_warnings():
        warnings.simplefilter("error", InitialNetworksWarning)  # a fixed alpha stays the configured one: no word
        train(small_kwargs("DACER", policy_num_steps=3, ini_network_dir=pkl, save_folder=str(tmp_path / "fixed"),
                           auto_alpha=False, alpha=0.5, **small))


def test_env_kwargs_on_the_command_line_or_in_a_config_file_go_over_the_scripts(tmp_path, capsys):
    """--env_kwargs '{style_probs: ...}' replaced a crossroads script's whole env_kwargs: its lateral weight of 1.0
    went back to the env's 0.1 without a word (control-engineer review). Merged now, as evaluate_vehicle_episodes
    merges over a run's: a mapping entry by entry, null drops a key; said on stderr."""
    script = {"env_id": "veh_meeting_crossroad", "algorithm": "DSACT",
              "env_kwargs": {"reward_weights": {"lateral": 1.0, "speed": 0.04}, "v_ref": 8.0}}
    args = parse_args(script, ["--env_kwargs", "{style_probs: {normal: 1, aggressive: 0, conservative: 0}, "
                                               "reward_weights: {speed: 0.0}, v_ref: null}"])
    assert args["env_kwargs"] == {"reward_weights": {"lateral": 1.0, "speed": 0.0},
                                  "style_probs": {"normal": 1, "aggressive": 0, "conservative": 0}}
    assert "goes over the script's env_kwargs (a key set to null drops it)" in capsys.readouterr().err
    assert script["env_kwargs"]["v_ref"] == 8.0  # the script's dict is left as it was
    config = tmp_path / "over.yaml"
    config.write_text("env_kwargs: {v_ref: 6.0}\n")
    args = parse_args(script, ["--config", str(config), "--env_kwargs", "{reward_weights: {lateral: 2.0}}"])
    assert args["env_kwargs"] == {"reward_weights": {"lateral": 2.0, "speed": 0.04}, "v_ref": 6.0}
    # another env: the script's env_kwargs belong to its own env, the command line's replace them
    other = parse_args(script, ["--env_id", "veh_meeting_static_obstacle", "--env_kwargs", "{v_ref: 5.0}"])
    assert other["env_kwargs"] == {"v_ref": 5.0}
    # --env_id alone: the script's env_kwargs went to the other env unsaid (user review), as a --config drops them
    capsys.readouterr()
    other = parse_args(script, ["--env_id", "veh_meeting_static_obstacle"])
    assert "env_kwargs" not in other
    assert "--env_id veh_meeting_static_obstacle changes env_id: the script's env_kwargs" in capsys.readouterr().err
    assert parse_args(script, ["--env_id", "veh_meeting_crossroad"])["env_kwargs"] == script["env_kwargs"]  # same env
    # so where a --config file changes env_id: the script's env_kwargs were merged into the other env's (diff review)
    moved = tmp_path / "moved.yaml"
    moved.write_text("env_id: veh_meeting_static_obstacle\n")
    capsys.readouterr()
    other = parse_args(script, ["--config", str(moved), "--env_kwargs", "{v_ref: 7.0}"])
    assert other["env_kwargs"] == {"v_ref": 7.0} and "the script's env_kwargs" in capsys.readouterr().err
    # --env_id with a --config file's env_kwargs: the file's own stay (they were dropped; diff review)
    own = tmp_path / "own.yaml"
    own.write_text("env_kwargs: {v_ref: 5.0}\n")
    other = parse_args(script, ["--config", str(own), "--env_id", "veh_meeting_static_obstacle"])
    assert other["env_kwargs"] == {"v_ref": 5.0}
    assert "the script's env_kwargs {'reward_weights'" in capsys.readouterr().err
    # a null entry is dropped where the base has no such mapping too (it reached the env as None)
    from gops_dsacd.utils.cli import merge_env_kwargs
    assert merge_env_kwargs({}, {"reward_weights": {"speed": None, "lateral": 2.0}}) == {
        "reward_weights": {"lateral": 2.0}}
    # the note names where the base came from: a --config file without env_kwargs leaves the script's
    capsys.readouterr()
    parse_args(script, ["--config", str(config), "--env_kwargs", "{v_ref: 5.0}"])
    assert "goes over the --config file's env_kwargs" in capsys.readouterr().err
    plain = tmp_path / "plain.yaml"
    plain.write_text("seed: 3\n")
    parse_args(script, ["--config", str(plain), "--env_kwargs", "{v_ref: 5.0}"])
    assert "goes over the script's env_kwargs" in capsys.readouterr().err


def test_env_kwargs_holding_a_key_of_the_run_are_refused_naming_it():
    """env_kwargs {max_episode_steps: 50} failed with 'got multiple values for keyword argument' at the end of a
    dump of the whole env_kwargs (control-engineer review)."""
    with pytest.raises(ValueError, match=r"env_kwargs sets max_episode_steps: a key of create_env, not of the env; "
                                         r"allowed: the run's own max_episode_steps \(--max_episode_steps on the "):
        create_env.create_env(env_id="veh_meeting_static_obstacle", env_kwargs={"max_episode_steps": None})
    # it pointed at a --render_mode flag that training does not have ('unknown config key'; user review)
    with pytest.raises(ValueError, match=r"env_kwargs sets render_mode: a key of create_env, not of the env; "
                                         r"allowed: create_env's own render_mode argument .*run_policy.py --video"):
        create_env.create_env(env_id="veh_meeting_static_obstacle", env_kwargs={"render_mode": None})


def test_a_resume_names_the_script_values_edited_since_the_run_started(small_kwargs, capsys):
    """An example_train script edited after its run started (a learning rate) resumed with the run's config.json
    values without a word (user review). The values the command line overrode at the start are not named."""
    from gops_dsacd.train import main
    from gops_dsacd.utils.cli import _recorded_as

    kw = small_kwargs("SAC", max_iteration=4)
    main(kw, ["--replay_batch_size", "16"])  # the script's dict goes into sessions.json
    with open(os.path.join(kw["save_folder"], "sessions.json")) as f:
        assert json.load(f)[0]["script_kwargs"]["value_learning_rate"] == kw.get("value_learning_rate")
    edited = {**kw, "value_learning_rate": 1e-4}
    capsys.readouterr()
    args = parse_args(edited, ["--resume", kw["save_folder"], "--max_iteration", "6"])
    err = capsys.readouterr().err
    assert args["value_learning_rate"] != 1e-4 and args["replay_batch_size"] == 16  # the run's, as the README says
    assert (f"note: --resume {kw['save_folder']} continues with the run's own config.json: the script's "
            "value_learning_rate=0.0001 (the run's: ") in err and "edited since the run started" in err
    assert "replay_batch_size" not in err and "max_iteration" not in err  # overridden at the start, or given now
    parse_args(kw, ["--resume", kw["save_folder"]])  # the script as it was: nothing to say
    assert "continues with the run's own config.json" not in capsys.readouterr().err
    # a resume from the script records nothing, so a second resume still compares with the run's start (diff review)
    main(edited, ["--resume", kw["save_folder"], "--max_iteration", "6"])
    capsys.readouterr()
    parse_args(edited, ["--resume", kw["save_folder"]])
    assert "value_learning_rate=0.0001" in capsys.readouterr().err
    # a value edited to the run's own (the start's command-line override) is not named
    parse_args({**kw, "replay_batch_size": 16}, ["--resume", kw["save_folder"]])
    assert "continues with the run's own config.json" not in capsys.readouterr().err
    # a key removed from the script, or from one of its mappings, is an edit too (a subset matched)
    removed = {k: v for k, v in kw.items() if k != "alpha_learning_rate"}
    parse_args(removed, ["--resume", kw["save_folder"]])
    assert "alpha_learning_rate removed (the run's: 0.001)" in capsys.readouterr().err
    from gops_dsacd.utils import cli
    ns = type("NS", (), {"resume": kw["save_folder"], "config": None})()
    with open(os.path.join(kw["save_folder"], "sessions.json")) as f:
        sessions = json.load(f)
    sessions[0]["script_kwargs"]["env_kwargs"] = {"g": 9.0}  # as if the script had started with g = 9
    with open(os.path.join(kw["save_folder"], "sessions.json"), "w") as f:
        json.dump(sessions, f)
    cli._note_edited_script_values({**kw, "env_kwargs": {}}, {**args, "env_kwargs": {"g": 9.0}}, ns, [])
    assert "env_kwargs={} (the run's: {'g': 9.0})" in capsys.readouterr().err
    from gops_dsacd.utils.run_sessions import record_script_kwargs, recorded_script_kwargs
    folder = kw["save_folder"]
    record_script_kwargs(folder, {"env_kwargs": {"g": 9.0}})  # a later record does not replace the start's
    assert recorded_script_kwargs(folder)["value_learning_rate"] == kw.get("value_learning_rate")
    # another script (the stock SAC script resuming a plugin algorithm's run named every key as edited)
    capsys.readouterr()
    parse_args({**edited, "algorithm": "DSACT"}, ["--resume", kw["save_folder"]])
    assert "continues with the run's own config.json" not in capsys.readouterr().err
    sessions_path = os.path.join(folder, "sessions.json")
    with open(sessions_path) as f:
        sessions = json.load(f)
    sessions[0]["script"] = "/elsewhere/another_script.py"
    with open(sessions_path, "w") as f:
        json.dump(sessions, f)
    assert recorded_script_kwargs(folder) is None
    # config.json gives tuples back as lists and records env_kwargs with the env's defaults filled in
    assert _recorded_as({"reward_weights": {"lateral": 1.0}, "sizes": (2, 3)},
                        {"reward_weights": {"lateral": 1.0, "speed": 0.04}, "v_ref": 8.0, "sizes": [2, 3]})
    assert not _recorded_as({"reward_weights": {"lateral": 2.0}}, {"reward_weights": {"lateral": 1.0}})
    assert not _recorded_as([1, 2], [1, 2, 3])
