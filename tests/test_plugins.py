"""Extending the package from another one: where registered names come from, and the errors a plugin author meets
(found by a plugin author's review: each test below failed, or passed silently, before its fix)."""
import importlib
import os
import runpy
import sys
import warnings

import pytest

from gops_dsacd.create_pkg import create_alg, create_apprfunc, create_env
from gops_dsacd.create_pkg.check_names import UnrecordedPluginWarning, warn_unrecorded_plugins
from gops_dsacd.create_pkg.registry import UnknownNameError
from gops_dsacd.utils.config import ConfigError, KeySpec, register_keys


def _plugin(tmp_path, monkeypatch, name: str, body: str) -> None:
    """A plugin module `name` in tmp_path, importable; forgotten again at the end of the test."""
    (tmp_path / f"{name}.py").write_text(body)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, name, raising=False)


def _forget(registry, name: str, module: str) -> None:
    """What a new process knows: neither the plugin module nor its entry."""
    registry._entries.pop(name, None)
    registry._origins.pop(name, None)
    registry._ids.pop(name, None)
    sys.modules.pop(module, None)


def test_a_name_whose_module_plugins_does_not_name_warns_and_example_run_takes_plugins(
        tmp_path, monkeypatch, small_kwargs):
    """A script that imported its plugin itself (no `plugins` key) trained without a word, config.json had plugins
    null, and run_policy failed with "unknown env" with no way to name the module: no example_run script took
    --plugins. A network given by its name alone (the type the algorithm's) is checked too."""
    from gops_dsacd.train import train

    monkeypatch.syspath_prepend(os.path.join(os.path.dirname(__file__), "..", "example_run"))
    run_policy = importlib.import_module("run_policy")
    mod = "test_plugin_unnamed_pqr"
    _plugin(tmp_path, monkeypatch, mod, "from gops_dsacd.create_pkg import create_apprfunc, create_env\n"
            "create_env.register('test_env_unnamed_pqr', 'gops_dsacd.env.env_gym.gym_mujoco:make_gym_env',\n"
            "                    gym_id='Pendulum-v1')\n"
            "create_apprfunc.register('MLP', 'TestUnnamedNet', 'gops_dsacd.apprfunc.mlp:StochaPolicy')\n")
    importlib.import_module(mod)
    assert create_env.ENV_REGISTRY.origin("test_env_unnamed_pqr") == mod
    kwargs = small_kwargs("SAC", env_id="test_env_unnamed_pqr", max_iteration=2, policy_func_name="TestUnnamedNet")
    del kwargs["policy_func_type"]  # the algorithm's own (MLP)
    try:
        with pytest.warns(UnrecordedPluginWarning) as caught:
            folder = train(kwargs)["save_folder"]
        messages = sorted(str(w.message) for w in caught if w.category is UnrecordedPluginWarning)
        assert len(messages) == 2
        assert messages[0].startswith(f"apprfunc policy_func_type/policy_func_name='MLP/TestUnnamedNet' is "
                                      f"registered by {mod}, which the run's `plugins` does not name")
        assert messages[1].startswith(f"env env_id='test_env_unnamed_pqr' is registered by {mod}")
        assert messages[1].endswith(f"'plugins': ['{mod}'] (an example_run script or a --resume of this run takes "
                                    f"--plugins {mod}; its folder must be on PYTHONPATH there)")
        _forget(create_env.ENV_REGISTRY, "test_env_unnamed_pqr", mod)  # a new process
        _forget(create_apprfunc.APPRFUNC_REGISTRY, "MLP/TestUnnamedNet", mod)
        with pytest.raises(UnknownNameError, match=r"unknown .*TestUnnamedNet.*--plugins my_pkg\.register"):
            run_policy.main([folder, "--episodes", "1"])
        assert run_policy.main([folder, "--episodes", "1", "--plugins", mod])["returns"]
        # named in `plugins`, it warns no more
        with warnings.catch_warnings():
            warnings.simplefilter("error", UnrecordedPluginWarning)
            train(small_kwargs("SAC", env_id="test_env_unnamed_pqr", max_iteration=2, plugins=[mod],
                               save_folder=str(tmp_path / "named")))
    finally:
        _forget(create_env.ENV_REGISTRY, "test_env_unnamed_pqr", mod)
        _forget(create_apprfunc.APPRFUNC_REGISTRY, "MLP/TestUnnamedNet", mod)


def test_a_name_registered_by_the_script_itself_warns_before_the_run_starts():
    """config.json cannot point a new process to `__main__`: the run trained and could not be resumed or run."""
    script = ("from gops_dsacd.create_pkg import create_alg\n"
              "create_alg.register('TEST_SCRIPT_ALG', 'gops_dsacd.algorithm.sac:SAC')\n")
    run = {"algorithm": "TEST_SCRIPT_ALG", "env_id": "gym_pendulum"}
    try:
        for name in ("__main__", "__channelexec__"):  # a script, and code a tool runs (pytest-xdist's workers)
            exec(compile(script, "my_train_script.py", "exec"), {"__name__": name})
            assert create_alg.ALG_REGISTRY.origin("TEST_SCRIPT_ALG") == name
            with pytest.warns(UnrecordedPluginWarning, match=rf"algorithm='TEST_SCRIPT_ALG' is registered by the "
                                                             rf"running script \({name}\).*'plugins': \['my_pkg."
                                                             r"register'\]"):
                warn_unrecorded_plugins(run)
            _forget(create_alg.ALG_REGISTRY, "TEST_SCRIPT_ALG", "__never_imported__")
        # an entry a snapshot puts back unchanged keeps its origin; one it replaces has none to report
        exec(compile(script, "my_train_script.py", "exec"), {"__name__": "__main__"})
        create_alg.ALG_REGISTRY.restore(create_alg.ALG_REGISTRY.snapshot())
        assert create_alg.ALG_REGISTRY.origin("TEST_SCRIPT_ALG") == "__main__"
        create_alg.ALG_REGISTRY.restore({"TEST_SCRIPT_ALG": ("gops_dsacd.algorithm.td3:TD3", {})})
        assert create_alg.ALG_REGISTRY.origin("TEST_SCRIPT_ALG") is None
        assert create_alg.ALG_REGISTRY.origin("SAC") == "gops_dsacd.create_pkg.create_alg"
    finally:
        _forget(create_alg.ALG_REGISTRY, "TEST_SCRIPT_ALG", "__never_imported__")


def test_registering_again_takes_the_new_object_only_for_the_same_module_entry_and_defaults(tmp_path,
                                                                                         monkeypatch):
    """importlib.reload of a plugin failed with "already registered"; a clash did not say who registered first."""
    mod = "test_plugin_twice_klm"
    source = ("from gops_dsacd.create_pkg import create_env\n"
              "from gops_dsacd.utils.config import KeySpec, register_keys\n"
              "def reward_fn(x):\n"
              "    return x\n"
              "def make_env(**kwargs):\n"
              "    from gops_dsacd.env.env_gym.gym_mujoco import make_gym_env\n"
              "    return make_gym_env(gym_id='Pendulum-v1', **kwargs)\n"
              "create_env.register('test_env_twice_klm', make_env, steps=3, reward=reward_fn)\n"
              "def above(limit):\n"
              "    return lambda v: v > limit\n"
              "register_keys({'test_key_twice_klm': KeySpec('float', 'a number > 0', above(0))})\n")
    _plugin(tmp_path, monkeypatch, mod, source)
    try:
        module = importlib.import_module(mod)
        # edited (a line added above, the key's allowed text changed) and reloaded: the same module, entry, defaults
        (tmp_path / f"{mod}.py").write_text("# edited\n" + source.replace("'a number > 0'", "'a positive number'"))
        module = importlib.reload(module)
        entry, defaults = create_env.ENV_REGISTRY.get("test_env_twice_klm")
        assert entry is module.make_env and defaults["reward"] is module.reward_fn  # the reloaded objects
        from gops_dsacd.utils.config import KEYS
        assert KEYS["test_key_twice_klm"].allowed == "a positive number"
        with pytest.raises(ValueError, match=r"env 'test_env_twice_klm' is already registered \(by module "
                                             r"'test_plugin_twice_klm'\); pass overwrite=True"):
            create_env.register("test_env_twice_klm", module.make_env, steps=3, reward=module.reward_fn)  # here
        with pytest.raises(ValueError, match=r"env 'test_env_twice_klm' is already registered"):
            module.create_env.register("test_env_twice_klm", module.make_env, steps=4)  # other defaults
        # another module: the same spec is accepted, a check of the same code with another captured value is not
        register_keys({"test_key_twice_klm": KeySpec("float", "a positive number", module.above(0))})
        with pytest.raises(ValueError, match=r"'test_key_twice_klm' is already registered with a different spec "
                                             r"\(its check differ\)"):
            register_keys({"test_key_twice_klm": KeySpec("float", "a positive number", module.above(1))})
    finally:
        _forget(create_env.ENV_REGISTRY, "test_env_twice_klm", mod)
        from gops_dsacd.utils.config import _KEY_ORIGINS, KEYS
        KEYS.pop("test_key_twice_klm", None)
        _KEY_ORIGINS.pop("test_key_twice_klm", None)


def test_a_package_in_plugins_that_registers_through_its_submodule_does_not_warn(tmp_path, monkeypatch):
    """The warning named the submodule that ran register() while the package, listed, registers it again."""
    (tmp_path / "test_plugpkg_xyz").mkdir()
    (tmp_path / "test_plugpkg_xyz" / "__init__.py").write_text("from test_plugpkg_xyz import envs  # noqa\n")
    (tmp_path / "test_plugpkg_xyz" / "envs.py").write_text(
        "from gops_dsacd.create_pkg import create_env\n"
        "create_env.register('test_env_pkg_xyz', 'gops_dsacd.env.env_gym.gym_mujoco:make_gym_env',\n"
        "                    gym_id='Pendulum-v1')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    run = {"algorithm": "SAC", "env_id": "test_env_pkg_xyz"}
    try:
        importlib.import_module("test_plugpkg_xyz")
        assert create_env.ENV_REGISTRY.origin_chain("test_env_pkg_xyz")[:2] == ("test_plugpkg_xyz.envs",
                                                                                 "test_plugpkg_xyz")
        with warnings.catch_warnings():
            warnings.simplefilter("error", UnrecordedPluginWarning)
            warn_unrecorded_plugins({**run, "plugins": ["test_plugpkg_xyz"]})
            warn_unrecorded_plugins({**run, "plugins": ["test_plugpkg_xyz.envs"]})
        with pytest.warns(UnrecordedPluginWarning, match=r"registered by test_plugpkg_xyz.envs, .*'plugins': "
                                                         r"\['test_plugpkg_xyz'\]"):  # the package's own name
            warn_unrecorded_plugins(run)
    finally:
        _forget(create_env.ENV_REGISTRY, "test_env_pkg_xyz", "test_plugpkg_xyz.envs")
        sys.modules.pop("test_plugpkg_xyz", None)


def test_a_file_that_is_both_the_script_and_a_plugin_is_refused_with_why(tmp_path, monkeypatch):
    """A one-file script that registers at its top and names itself in `plugins` ran its register() calls twice
    (as __main__, then as the module) and failed with a bare "already registered"."""
    mod = "test_plugin_onefile_stu"
    _plugin(tmp_path, monkeypatch, mod, "from gops_dsacd.create_pkg import create_alg\n"
            "create_alg.register('TEST_ONEFILE_ALG', 'gops_dsacd.algorithm.sac:SAC')\n"
            "if __name__ == '__main__':\n"
            f"    import {mod}  # what plugins: ['{mod}'] does when the run starts\n")
    try:
        with pytest.raises(ValueError, match=r"already registered \(by module '__main__'\); this file runs as the "
                                             rf"script and was imported again as module '{mod}'"):
            runpy.run_path(str(tmp_path / f"{mod}.py"), run_name="__main__")
    finally:
        _forget(create_alg.ALG_REGISTRY, "TEST_ONEFILE_ALG", mod)


def test_registered_network_and_env_defaults_that_the_constructor_does_not_take_are_named():
    """A misspelt registered network default was dropped silently (64 x 64 layers built, and recorded); a misspelt
    registered env default was a bare TypeError traceback."""
    create_apprfunc.register("MLP", "TestTypoNet", "gops_dsacd.apprfunc.mlp:DetermPolicy", hiden_sizes=[4])
    create_env.register("test_env_typo_default", "gops_dsacd.env.env_vehicle.veh_meeting_static_obstacle:"
                        "make_veh_meeting_static_obstacle", steer_mx=0.1)
    try:
        with pytest.raises(ConfigError, match=r"apprfunc 'MLP/TestTypoNet' is registered .* with default kwargs "
                                              r"\['hiden_sizes'\], which DetermPolicy does not take \('hiden_sizes': "
                                              r"did you mean 'hidden_sizes'\?\); allowed: obs_dim, act_dim, hidden"):
            create_apprfunc.create_apprfunc(apprfunc="MLP", name="TestTypoNet", obs_dim=3, act_dim=1)
        with pytest.raises(ValueError, match=r"env_id='test_env_typo_default' is registered .* with default kwargs "
                                             r"\{'steer_mx': 0.1\}, which do not fit its factory.*did you mean "
                                             r"'steer_max'"):
            create_env.create_env("test_env_typo_default")
    finally:
        _forget(create_apprfunc.APPRFUNC_REGISTRY, "MLP/TestTypoNet", "__never_imported__")
        _forget(create_env.ENV_REGISTRY, "test_env_typo_default", "__never_imported__")


def test_an_algorithm_must_take_the_run_s_kwargs_and_be_an_algorithm_base():
    """A class without **kwargs failed inside with "unexpected keyword argument 'enable_cuda'"; one that is not an
    AlgorithmBase trained up to the trainer's "object has no attribute 'networks'"."""
    class NoKwargs:
        def __init__(self, env_id: str) -> None:
            self.env_id = env_id

    class NotAnAlgorithm:
        def __init__(self, **kwargs) -> None:
            self.kwargs = kwargs

    create_alg.register("TEST_NO_KWARGS_ALG", NoKwargs)
    create_alg.register("TEST_NOT_AN_ALG", NotAnAlgorithm)
    try:
        with pytest.raises(TypeError, match=r"alg 'TEST_NO_KWARGS_ALG' .*NoKwargs\) is called with the run's whole "
                                            r"kwargs; allowed: a callable that takes \*\*kwargs, which its "
                                            r"signature \(env_id: str\) -> None does not"):
            create_alg.create_alg(algorithm="TEST_NO_KWARGS_ALG", env_id="gym_pendulum")
        with pytest.raises(TypeError, match=r"alg 'TEST_NOT_AN_ALG' .* built a NotAnAlgorithm; allowed: an instance "
                                            r"of gops_dsacd.algorithm.base.AlgorithmBase"):
            create_alg.create_alg(algorithm="TEST_NOT_AN_ALG", env_id="gym_pendulum")
    finally:
        for name in ("TEST_NO_KWARGS_ALG", "TEST_NOT_AN_ALG"):
            _forget(create_alg.ALG_REGISTRY, name, "__never_imported__")


def test_the_diffusion_value_network_s_old_import_still_works_with_a_deprecation_warning():
    from gops_dsacd.apprfunc.diffusion_value_net import DiffusionValueNet

    with pytest.warns(DeprecationWarning, match=r"diffusion_net.DiffusionValueNet moved to gops_dsacd.apprfunc."
                                                r"diffusion_value_net"):
        from gops_dsacd.apprfunc.diffusion_net import DiffusionValueNet as old
    assert old is DiffusionValueNet
    import gops_dsacd.apprfunc.diffusion_net as diffusion_net
    with pytest.raises(AttributeError, match="has no attribute 'NoSuchNet'"):
        getattr(diffusion_net, "NoSuchNet")


def test_an_unknown_key_says_that_a_plugin_may_be_missing():
    from gops_dsacd.utils.cli import parse_args

    with pytest.raises(ConfigError, match=r"unknown config key 'test_plugin_key_nowhere'.*\(a plugin's keys once the "
                                          r"module that registers them is in `plugins` or --plugins\)"):
        parse_args({"algorithm": "SAC", "env_id": "gym_pendulum"}, ["--test_plugin_key_nowhere", "1"])


def test_every_value_and_policy_key_is_a_network_argument_or_marked_as_the_algorithm_s():
    """A network class that takes **kwargs is handed every `<key>_*` key but the algorithm's own: a key that is
    neither was handed to it (policy_update_start reached DiffusionNet through a subclass's **kw)."""
    import inspect

    from gops_dsacd.utils.config import KEYS

    params = {"func_type", "func_name"}
    for name in create_apprfunc.APPRFUNC_REGISTRY.names():
        params |= set(inspect.signature(create_apprfunc.APPRFUNC_REGISTRY.get(name)[0]).parameters)
    side = create_apprfunc.algorithm_side_keys()
    for key in KEYS:
        if key.startswith(("value_", "policy_")):
            suffix = key.split("_", 1)[1]
            assert (key in side) != (suffix in params), key  # one or the other, not both
    with pytest.raises(ValueError, match=r"'update_start'; allowed: a config key starting with 'value_' or "):
        create_apprfunc.register_algorithm_side_keys("update_start")


def test_a_plugin_network_with_var_kwargs_gets_no_algorithm_key_and_its_run_loads_again(tmp_path, monkeypatch,
                                                                                       small_kwargs):
    """A DiffusionNet subclass forwarding **kw trained with policy_update_start left at its default, and the run
    (config.json records it) then failed to load: "unexpected keyword argument 'update_start'"; a value of 1 failed
    the training itself."""
    import torch

    from gops_dsacd.train import train
    from gops_dsacd.utils.controller import TrainedPolicy

    mod = "test_plugin_varkw_net_rst"
    _plugin(tmp_path, monkeypatch, mod,
            "from gops_dsacd.apprfunc.diffusion_net import DiffusionNet\n"
            "from gops_dsacd.create_pkg import create_apprfunc\n"
            "class WideDiffusion(DiffusionNet):\n"
            "    def __init__(self, obs_dim, act_dim, width=8, **kw):\n"
            "        kw.pop('hidden_sizes', None)\n"
            "        super().__init__(obs_dim, act_dim, hidden_sizes=(width, width), **kw)\n"
            "create_apprfunc.register('DIFFUSION', 'TestWideDiffusionRst', WideDiffusion)\n")
    try:
        folder = train(small_kwargs("DACER", max_iteration=2, policy_func_name="TestWideDiffusionRst",
                                    policy_update_start=1, policy_num_steps=3, entropy_num_samples=8,
                                    plugins=[mod]))["save_folder"]
        policy = TrainedPolicy(folder)
        linear = [m for m in policy.networks.policy.modules() if isinstance(m, torch.nn.Linear)]
        assert [m.out_features for m in linear[-3:]] == [8, 8, 1]  # the plugin's width
        assert policy([0.1, 0.2, 0.3]).shape == (1,)
    finally:
        _forget(create_apprfunc.APPRFUNC_REGISTRY, "DIFFUSION/TestWideDiffusionRst", mod)


def test_a_subclass_key_read_through_defaults_read_counts_as_read_and_its_default_is_recorded(
        tmp_path, monkeypatch, small_kwargs):
    """The README's recipe (`self.defaults_read.get("my_key", 0.01)` in a subclass of a built-in algorithm) was
    warned about as 'does not read my_key', and its default was left out of config.json, so a later change of it
    altered a rebuild unseen: the subclass inherits its parent's keys_read (plugin author's review)."""
    import json

    from gops_dsacd.train import UnreadKeyWarning, train

    _plugin(tmp_path, monkeypatch, "my_sac_plugin_xq", (
        "from gops_dsacd.algorithm.sac import SAC\n"
        "from gops_dsacd.create_pkg import create_alg\n"
        "from gops_dsacd.utils.config import KeySpec, register_keys\n"
        "register_keys({'my_rate_xq': KeySpec('float', 'a number >= 0', lambda v: v >= 0)}, algorithm_keys=True)\n"
        "class MySACxq(SAC):\n"
        "    def __init__(self, **kwargs):\n"
        "        super().__init__(**kwargs)\n"
        "        self.my_rate = self.defaults_read.get('my_rate_xq', 0.01)\n"
        "create_alg.register('MYSACXQ', MySACxq)\n"))
    try:
        for name, over in (("given", {"my_rate_xq": 0.05}), ("default", {})):
            kw = small_kwargs("SAC", max_iteration=2, plugins=["my_sac_plugin_xq"], **over)
            kw.update(algorithm="MYSACXQ", save_folder=str(tmp_path / name))
            with warnings.catch_warnings():
                warnings.simplefilter("error", UnreadKeyWarning)
                train(kw)
            with open(os.path.join(kw["save_folder"], "config.json")) as f:
                assert json.load(f)["my_rate_xq"] == over.get("my_rate_xq", 0.01), name
    finally:
        from gops_dsacd.utils import config

        _forget(create_alg.ALG_REGISTRY, "MYSACXQ", "my_sac_plugin_xq")
        config.KEYS.pop("my_rate_xq", None)  # the other tests check every registered key
        config._KEY_ORIGINS.pop("my_rate_xq", None)


def test_a_plugin_network_that_fails_on_first_use_is_named_before_the_results_folder(tmp_path, small_kwargs):
    """A Q network without forward failed in the first evaluation's value bias, a policy with one output per action
    (no std) in the sampler ('not enough values to unpack'), both after config.json and apprfunc/ were written, so
    that a rerun was refused until the folder was removed (plugin author's review)."""
    import torch.nn as nn

    from gops_dsacd.train import train

    class QNoForward(nn.Module):
        def __init__(self, obs_dim, act_dim, hidden_sizes=(8,), hidden_activation="relu", **_):
            super().__init__()
            self.layer = nn.Linear(obs_dim + act_dim, 1)

    class PolicyWithoutStd(nn.Module):
        def __init__(self, obs_dim, act_dim, hidden_sizes=(8,), hidden_activation="relu", **_):
            super().__init__()
            self.layer = nn.Linear(obs_dim, act_dim)

        def forward(self, obs):
            return self.layer(obs)

    create_apprfunc.register("MLP", "TestQNoForwardPb", QNoForward)
    create_apprfunc.register("MLP", "TestPolicyWithoutStdPb", PolicyWithoutStd)
    try:
        for over, said in ((dict(value_func_name="TestQNoForwardPb"), r"while evaluating the value network \(a "
                                                                       r"plugin's, without a role\): "
                                                                       r"NotImplementedError"),
                           (dict(policy_func_name="TestPolicyWithoutStdPb"), r"while acting: ")):
            kw = small_kwargs("SAC", max_iteration=2, **over)
            with pytest.raises(ConfigError, match=r"the networks of this run \(SAC, value MLP/.*\) fail on the env's "
                                                  r"first observation " + said):
                train(kw)
            assert not os.path.exists(kw["save_folder"])
    finally:
        for name in ("MLP/TestQNoForwardPb", "MLP/TestPolicyWithoutStdPb"):
            _forget(create_apprfunc.APPRFUNC_REGISTRY, name, "")


def test_a_plugin_network_argument_without_a_config_key_is_warned_about(tmp_path, small_kwargs):
    """config.json records network arguments by their config keys: a plugin network's own argument without one
    (out_scale=1.0) went unrecorded, and a later change of its default changed a rebuilt run's critic unseen
    (plugin author's review)."""
    from gops_dsacd.apprfunc.mlp import ActionValue
    from gops_dsacd.train import UnrecordedNetworkArgumentWarning, train

    class ScaledQ(ActionValue):
        def __init__(self, *, obs_dim, act_dim, hidden_sizes=(8,), hidden_activation="relu", out_scale=1.0):
            super().__init__(obs_dim=obs_dim, act_dim=act_dim, hidden_sizes=hidden_sizes,
                             hidden_activation=hidden_activation)
            self.out_scale = out_scale

    create_apprfunc.register("MLP", "TestScaledQUr", ScaledQ)
    try:
        with pytest.warns(UnrecordedNetworkArgumentWarning, match=r"value MLP/TestScaledQUr: out_scale=1.0 .*register "
                                                                  r"the keys \(value_out_scale\)"):
            train(small_kwargs("SAC", max_iteration=2, value_func_name="TestScaledQUr"))
        with warnings.catch_warnings():  # the built-in networks: every argument has its key
            warnings.simplefilter("error", UnrecordedNetworkArgumentWarning)
            train(small_kwargs("SAC", max_iteration=2, save_folder=str(tmp_path / "builtin")))
    finally:
        _forget(create_apprfunc.APPRFUNC_REGISTRY, "MLP/TestScaledQUr", "")


def test_a_plugin_network_without_parameters_is_named(small_kwargs):
    """It failed with torch's 'optimizer got an empty parameter list', naming no network (plugin author's review)."""
    import torch
    import torch.nn as nn

    from gops_dsacd.train import train

    class ZeroQ(nn.Module):
        def __init__(self, obs_dim, act_dim, **_):
            super().__init__()

        def forward(self, obs, act):
            return torch.zeros(obs.shape[0])

    create_apprfunc.register("MLP", "TestZeroQNp", ZeroQ)
    try:
        kw = small_kwargs("SAC", max_iteration=2, value_func_name="TestZeroQNp")
        with pytest.raises(ValueError, match=r"value_func_type/value_func_name=MLP/TestZeroQNp built a network "
                                             r"without parameters: nothing for its optimizer to train"):
            train(kw)
        assert not os.path.exists(kw["save_folder"])
    finally:
        _forget(create_apprfunc.APPRFUNC_REGISTRY, "MLP/TestZeroQNp", "")


def test_a_plugin_q_network_of_shape_b_by_1_is_refused(small_kwargs):
    """A roleless plugin Q returning [B, 1] trained to the end with a TD target broadcast to [B, B] (plugin author's
    review); the same network squeezed trains."""
    import torch
    import torch.nn as nn

    from gops_dsacd.train import train

    class KeepDimQ(nn.Module):
        def __init__(self, obs_dim, act_dim, squeeze=False, **_):
            super().__init__()
            self.layer, self.squeeze = nn.Linear(obs_dim + act_dim, 1), squeeze

        def forward(self, obs, act):
            out = self.layer(torch.cat([obs, act], -1))
            return out.squeeze(-1) if self.squeeze else out

    create_apprfunc.register("MLP", "TestKeepDimQKd", KeepDimQ)
    create_apprfunc.register("MLP", "TestSqueezedQKd", KeepDimQ, squeeze=True)
    try:
        kw = small_kwargs("SAC", max_iteration=2, value_func_name="TestKeepDimQKd")
        with pytest.raises(ConfigError, match=r"while evaluating the value network \(a plugin's, without a role\): "
                                              r"ValueError: it gave shape \(2, 1\) for 2 \(obs, act\) pairs"):
            train(kw)
        assert train(small_kwargs("SAC", max_iteration=2, value_func_name="TestSqueezedQKd"))["iteration"] == 2
    finally:
        for name in ("MLP/TestKeepDimQKd", "MLP/TestSqueezedQKd"):
            _forget(create_apprfunc.APPRFUNC_REGISTRY, name, "")
