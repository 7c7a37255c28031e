"""The flat kwargs dict: every known key with its type and allowed values, validated before anything is built.

Other packages (and later parts of this one) add keys with `register_keys`. A key that is not known, a value of the
wrong type or out of range stops the run with a `ConfigError` naming the key, the value and what is allowed.
"""
from __future__ import annotations

import difflib
import importlib
import math
import re
from dataclasses import dataclass, fields, replace
from typing import Any, Callable, Iterable

import numpy as np


class ConfigError(ValueError):
    """A bad key or value in the kwargs dict."""


class MissingDependencyError(ImportError):
    """The kwargs ask for an optional library that is not installed (Ray for the Ray trainers): the message says
    what to install; the scripts report it in one line."""


class OneLineWarning(UserWarning):
    """A warning about the run's own keys or names: the scripts print it as one line ("warning: ..."), without
    Python's file:line and source line, which would point into this package, not at the script's key."""


class RecordingKwargs(dict):
    """An algorithm's kwargs dict that notes every default it hands out (`get` of a key not given), so that
    config.json can hold what a run was built with and not only what was given: a later change of a default then
    cannot alter a rebuild or a resume unseen. A key read with two different defaults is noted in `conflicts` and
    left out of `defaults` (which one the run used depends on the code path; the tests keep this set empty)."""

    def __init__(self, given: dict[str, Any]) -> None:
        super().__init__(given)
        self.defaults: dict[str, Any] = {}
        self.conflicts: set[str] = set()
        self.accessed: set[str] = set()  # every key read through get, given or not (keys_read_by)

    @classmethod
    def of(cls, kwargs: dict[str, Any]) -> "RecordingKwargs":
        """kwargs itself when it records already (an algorithm hands its dict on), else a recording copy."""
        return kwargs if isinstance(kwargs, cls) else cls(kwargs)

    def get(self, key: str, default: Any = None) -> Any:
        self.accessed.add(key)
        if key in self:
            return self[key]
        if key in self.defaults and not _same_default(self.defaults[key], default):
            self.conflicts.add(key)
        self.defaults.setdefault(key, default)
        return default

    def absorb(self, other: "RecordingKwargs") -> None:
        """Note other's defaults and conflicts as if read here (a container's beside its algorithm's): a key both
        handed out with different defaults becomes a conflict by the same rule as `get`."""
        for key, default in other.defaults.items():
            self.get(key, default)
        self.conflicts |= other.conflicts
        self.accessed |= other.accessed

    def recorded(self) -> dict[str, Any]:
        """The defaults handed out, less the conflicting ones."""
        return {k: v for k, v in self.defaults.items() if k not in self.conflicts}


def _same_default(a: Any, b: Any) -> bool:
    return type(a) is type(b) and a == b


ACTIVATIONS = ("relu", "gelu", "mish", "tanh", "elu", "linear", "sigmoid", "softplus")


SPEC_TYPES = ("int", "float", "bool", "str", "int_list", "str_list", "dict", "any")


@dataclass(frozen=True)
class KeySpec:
    type: str  # one of SPEC_TYPES
    allowed: str = ""  # human text for the error message; empty means any value of the type
    check: Callable[[Any], bool] | None = None
    optional: bool = False  # None is allowed
    derived: bool = False  # set by init_args, never by the user
    doc: str = ""
    algorithm_key: bool = False  # read by an algorithm or its networks: train.build warns where the chosen ones don't


KEYS: dict[str, KeySpec] = {}
_KEY_ORIGINS: dict[str, str | None] = {}  # key -> the module whose code registered it (registering_modules)


def register_keys(specs: dict[str, KeySpec], overwrite: bool = False, algorithm_keys: bool = False) -> None:
    """Add keys. `algorithm_keys=True` marks them as read by an algorithm or its networks (not by the env or the
    trainer and its parts): a run names those of them that its algorithm and networks do not read
    (`unread_algorithm_keys`). The module that registered a key may register it again with another spec (a reload
    after an edit); any other module must give an equal one, or overwrite=True."""
    from gops_dsacd.create_pkg.registry import registering_modules  # lazy: stdlib only, but a package import

    modules = registering_modules()
    origin = modules[0] if modules else None
    for name, spec in specs.items():
        if not isinstance(spec, KeySpec) or spec.type not in SPEC_TYPES:  # it failed at the first run setting it
            got = spec.type if isinstance(spec, KeySpec) else type(spec).__name__
            raise ValueError(f"config key {name!r}: spec type {got!r}; allowed: a KeySpec of type "
                             f"{', '.join(SPEC_TYPES)}")
        if algorithm_keys:
            spec = replace(spec, algorithm_key=True)
        # the module that registered it may change it (a reload after an edit); another must give the same spec
        same_module = origin is not None and _KEY_ORIGINS.get(name) == origin
        if name in KEYS and not overwrite and not same_module and not _same_spec(KEYS[name], spec):
            differ = [f.name for f in fields(KeySpec) if getattr(KEYS[name], f.name) != getattr(spec, f.name)]
            raise ValueError(f"config key {name!r} is already registered with a different spec (its "
                             f"{', '.join(differ)} differ); pass overwrite=True to replace it")
        if name not in KEYS or same_module or overwrite:
            _KEY_ORIGINS[name] = origin
        KEYS[name] = spec


def _same_spec(a: KeySpec, b: KeySpec) -> bool:
    """Equal, or equal but for check functions with the same code: a plugin module run again (a reload, or the
    script imported as a module too) makes new lambdas, which never compare equal."""
    if a == b:
        return True
    return _same_function(a.check, b.check) and replace(a, check=None) == replace(b, check=None)


def _same_function(f: Any, g: Any) -> bool:
    """The same code with the same defaults and captured values (False where comparing them fails)."""
    code = getattr(f, "__code__", None)
    if code is None or code != getattr(g, "__code__", None):
        return False
    try:
        cells = [c.cell_contents for c in f.__closure__ or ()], [c.cell_contents for c in g.__closure__ or ()]
        return bool(f.__defaults__ == g.__defaults__ and f.__kwdefaults__ == g.__kwdefaults__
                    and cells[0] == cells[1])
    except Exception:  # noqa: BLE001 - an empty cell, or values that do not compare
        return False


def _positive(x: float) -> bool:
    return x > 0


def _nonneg(x: float) -> bool:
    return x >= 0


def _choice(*options: str) -> tuple[str, Callable[[Any], bool]]:
    return "one of " + ", ".join(map(repr, options)), lambda v: v in options


def _spec(type_: str, allowed: str = "", check: Callable | None = None, **kw: Any) -> KeySpec:
    return KeySpec(type_, allowed, check, **kw)


POS_INT = dict(allowed="an integer >= 1", check=lambda v: v >= 1)
NONNEG_INT = dict(allowed="an integer >= 0", check=_nonneg)
POS_FLOAT = dict(allowed="a number > 0", check=_positive)
SIGNS = dict(optional=True, allowed="a list of 1 and -1 entries", check=lambda v: all(x in (1, -1) for x in v))
UNIT = dict(allowed="a number in (0, 1]", check=lambda v: 0 < v <= 1)
ACT = dict(zip(("allowed", "check"), _choice(*ACTIVATIONS)))
HIDDEN = dict(allowed="a non-empty list of integers >= 1", check=lambda v: len(v) > 0 and all(h >= 1 for h in v))

_MODULE_NAME = re.compile(r"[A-Za-z_]\w*(\.[A-Za-z_]\w*)*")

register_keys({
    # run
    "env_id": _spec("str", doc="registered env id, e.g. gym_hopper"),
    "algorithm": _spec("str", doc="registered algorithm name, e.g. DSACT"),
    "plugins": _spec("any", allowed="a list of importable module names, e.g. ['my_pkg.register']",
                     check=lambda v: isinstance(v, list) and all(isinstance(m, str) and _MODULE_NAME.fullmatch(m)
                                                                 for m in v),
                     doc="modules imported before anything else is checked: where a run's own register() calls "
                         "live, so that config.json rebuilds it (resume, --config, example_run)"),
    "enable_cuda": _spec("bool"),
    "seed": _spec("int", allowed="an integer in [0, 2**32 - 1]", check=lambda v: 0 <= v < 2 ** 32),
    "reward_scale": _spec("float", **POS_FLOAT),
    "max_episode_steps": _spec("int", optional=True, **POS_INT, doc="time limit; None keeps the task's own"),
    "env_kwargs": _spec("dict", doc="extra keyword arguments for the env factory"),
    "vector_env_num": _spec("int", **POS_INT),
    "vector_env_type": _spec("str", *_choice("sync", "async")),
})

# What the algorithms and their networks read (each algorithm declares which of these it reads: keys_read)
register_keys({
    # networks
    "value_func_name": _spec("str"), "value_func_type": _spec("str"),
    "value_hidden_sizes": _spec("int_list", **HIDDEN),
    "value_hidden_activation": _spec("str", **ACT), "value_output_activation": _spec("str", **ACT),
    "value_min_log_std": _spec("float"), "value_max_log_std": _spec("float"),
    "policy_func_name": _spec("str"), "policy_func_type": _spec("str"),
    "policy_act_distribution": _spec("str", *_choice("default", "TanhGaussDistribution", "GaussDistribution",
                                                      "DiracDistribution")),
    "policy_hidden_sizes": _spec("int_list", **HIDDEN),
    "policy_hidden_activation": _spec("str", **ACT), "policy_output_activation": _spec("str", **ACT),
    # exp(log std) underflows to 0 in float32 below about -87, and log pi becomes +inf
    "policy_min_log_std": _spec("float", allowed="a number >= -80", check=lambda v: v >= -80),
    "policy_max_log_std": _spec("float", allowed="a number <= 80", check=lambda v: v <= 80),
    "policy_std_type": _spec("str", *_choice("mlp_shared", "mlp_separated", "parameter")),
    # optimisation
    "value_learning_rate": _spec("float", **POS_FLOAT),
    "policy_learning_rate": _spec("float", **POS_FLOAT),
    "alpha_learning_rate": _spec("float", **POS_FLOAT),
    "gamma": _spec("float", **UNIT),
    "tau": _spec("float", **UNIT),
    "tau_b": _spec("float", optional=True, **UNIT, doc="EMA rate of DSAC-T's std bound b; None means tau"),
    "auto_alpha": _spec("bool"),
    "alpha": _spec("float", **POS_FLOAT, doc="entropy coefficient (initial value when auto_alpha)"),
    "target_entropy": _spec("float", optional=True, doc="None means -dim(A) for a Gaussian policy, "
                                                        "-target_entropy_scale dim(A) (0.9) for a diffusion one"),
    "delay_update": _spec("int", **POS_INT, doc="policy, alpha and target updates every this many updates"),
    "policy_update_start": _spec("int", **NONNEG_INT,
                                 doc="updates of the critics alone (no policy or alpha step) first"),
    "next_action_policy": _spec("str", *_choice("target", "online", "target_noisy"),
                                doc="which policy draws a' in the TD target (and whether the exploration noise is "
                                    "added)"),
    "explore_noise_std": _spec("float", allowed="a number >= 0", check=_nonneg),
    "target_noise_std": _spec("float", allowed="a number >= 0", check=_nonneg),
    "target_noise_clip": _spec("float", allowed="a number >= 0", check=_nonneg),
    # diffusion networks (DiffusionNet policy; the diffusion value network takes the same keys with value_)
    **{f"{net}_{k}": spec for net in ("policy", "value") for k, spec in {
        "num_steps": _spec("int", **POS_INT, doc="denoising steps T"),
        "schedule": _spec("str", *_choice("vp", "linear", "cosine")),
        "beta_min": _spec("float", allowed="a number >= 0", check=_nonneg, doc="VP schedule"),
        "beta_max": _spec("float", **POS_FLOAT, doc="VP schedule"),
        "beta_start": _spec("float", **POS_FLOAT, doc="linear schedule"),
        "beta_end": _spec("float", **POS_FLOAT, doc="linear schedule"),
        "cosine_s": _spec("float", **POS_FLOAT, doc="cosine schedule offset"),
        "sampling_variance": _spec("str", *_choice("posterior", "beta", "tweedie"),
                                   doc="noise variance of each reverse step: DDPM's posterior variance, beta_t "
                                       "(the paper's DVN sampling equation), or 'tweedie': the posterior variance "
                                       "plus the x0 uncertainty read off the noise predictor's slope (scalar "
                                       "samples: the DVN, or a 1-D action)"),
        "time_dim": _spec("int", allowed="an integer >= 2", check=lambda v: v >= 2,
                          doc="sinusoidal time-embedding size (>= 2: one sine and one cosine at least)"),
        "time_hidden": _spec("int", **POS_INT, doc="hidden size of the time-embedding MLP"),
        "compile_chain": _spec("bool", doc="run each reverse chain of >= 64 rows as one torch.compile graph "
                                           "(faster updates after a one-off compilation; docs/benchmarks.md)"),
        "matmul_dtype": _spec("str", *_choice("float32", "bfloat16"),
                              doc="dtype of the denoiser's hidden layers (bfloat16: AMX / AVX512-BF16 CPUs, GPUs)"),
    }.items()},
    "value_compile_loss": _spec("bool", doc="run the DVN's training loss (batch >= 64) as one torch.compile graph"),
    "policy_clip_gradient": _spec("str", *_choice("hard", "inward"),
                                  doc="gradient of the action-box clip of x0: none outside, or the inward part"),
    # entropy regulator of diffusion policies (DACER, DSAC-D)
    "delay_alpha_update": _spec("int", **POS_INT, doc="alpha and the mixture entropy every this many updates"),
    "entropy_num_samples": _spec("int", **POS_INT, doc="actions per state for the mixture fit"),
    "entropy_num_components": _spec("int", **POS_INT, doc="mixture components K"),
    "target_entropy_scale": _spec("float", **POS_FLOAT, doc="H_target = -scale * dim(A) when target_entropy is None"),
    "explore_noise_scale": _spec("float", allowed="a number >= 0", check=_nonneg,
                                 doc="lambda: exploration noise std = lambda * alpha"),
    # DSAC-D: the diffusion value network (value_*) and its target
    "value_norm_mode": _spec("str", *_choice("running", "fixed"), doc="return normalisation of the DVN"),
    "value_norm_rate": _spec("float", **UNIT, doc="EMA rate of the DVN's running return statistics"),
    "value_norm_scale": _spec("float", **POS_FLOAT, doc="fixed normalisation: z_std"),
    "value_norm_shift": _spec("float", doc="fixed normalisation: z_mean"),
    "value_norm_min_std": _spec("float", **POS_FLOAT, doc="floor of the running z_std"),
    "value_mean_estimator": _spec("str", *_choice("sample_mean", "x0_one_step", "ddim_few_step", "mean_head"),
                                  doc="how the actor's mean Q is estimated from the DVN"),
    "value_mean_head_body": _spec("str", *_choice("shared", "separate"),
                                  doc="the mean head on the denoiser's last hidden layer, or its own MLP"),
    "value_mean_head_weight": _spec("float", **POS_FLOAT, doc="weight of the mean head's MSE in the DVN loss"),
    "value_mean_head_popart": _spec("bool", doc="rescale the mean head's output layer when the running statistics "
                                                "move, so its estimate in reward units stays (Pop-Art)"),
    "value_chain_target": _spec("str", *_choice("return", "residual"),
                                doc="what the DVN chain models: the return (the paper), or its deviation from the "
                                    "mean head (needs value_mean_estimator='mean_head')"),
    "value_spread_calibration": _spec("bool", doc="scale the DVN's samples about its mean head so that their mean "
                                                  "squared deviation matches the training targets' (not the paper's; "
                                                  "needs value_mean_estimator='mean_head')"),
    "value_spread_calibration_rows": _spec("int", **POS_INT, doc="rows per update whose chain sample measures "
                                                                 "the DVN's spread for value_spread_calibration"),
    "value_mean_samples": _spec("int", **POS_INT, doc="chains averaged by the sample_mean estimator"),
    "value_ddim_steps": _spec("int", optional=True, **POS_INT,
                              doc="steps of the ddim_few_step estimator (None: min(4, value_num_steps))"),
    "value_sample_clip": _spec("float", optional=True, **POS_FLOAT,
                               doc="x0 clip of the DVN chain in normalised return units; None = no clip"),
    "value_norm_source": _spec("str", *_choice("reward", "target"),
                               doc="DSAC-D: what feeds the DVN's running return statistics"),
    "value_target_statistics": _spec("str", *_choice("average", "copy"),
                                     doc="DSAC-D: the target DVNs' return statistics: Polyak-averaged like their "
                                         "parameters, or copied from the online DVNs (before 2026-12-12)"),
    "value_mean_head_target": _spec("str", *_choice("mean", "sample"),
                                    doc="DSAC-D: the mean head's target, the TD target of means or the sampled z0"),
    "target_selection": _spec("str", *_choice("lower_mean", "min_shared_noise"),
                              doc="which target DVN sample enters z0"),
    "bounded_target": _spec("bool", doc="clip z0 to the online mean +/- 3 b (DSAC-T's bound, for the DVN)"),
    "target_entropy_term": _spec("str", *_choice("none", "constant"), doc="entropy in the DVN target"),
    "actor_loss": _spec("str", *_choice("reparameterised", "weighted_denoising"),
                        doc="DSACT / DACER / DSACD with a diffusion policy: -Q through the chain, or the "
                            "policy's own diffusion loss on Q-weighted candidate actions"),
    "actor_candidates": _spec("int", **NONNEG_INT, doc="weighted_denoising: policy samples per state"),
    "actor_uniform_candidates": _spec("int", **NONNEG_INT, doc="weighted_denoising: uniform draws per state"),
    "actor_weight_temperature": _spec("float", **POS_FLOAT,
                                      doc="weighted_denoising: softmax temperature on the standardised Q"),
    "mirror_target_policy": _spec("bool", doc="DSACT / DACER / DSACD: the TD target's next action from the "
                                              "mirror-symmetrised policy (needs the buffer_mirror_* signs)"),
    "actor_weight_scale": _spec("str", *_choice("state", "batch"),
                                doc="weighted_denoising: Q divided by its per-state std, or by one std pooled "
                                    "over the batch"),
    "actor_entropy_weight": _spec("float", allowed="a number >= 0", check=_nonneg,
                                  doc="diffusion actor: weight of a kernel entropy bonus (0 = DACER's loss)"),
    "actor_entropy_samples": _spec("int", allowed="an integer >= 2", check=lambda v: v >= 2,
                                   doc="chains per state for the kernel entropy"),
    "actor_entropy_bandwidth": _spec("float", **POS_FLOAT, doc="kernel bandwidth in action units"),
}, algorithm_keys=True)

register_keys({
    # training loop
    "trainer": _spec("str"),
    "max_iteration": _spec("int", **POS_INT),
    "ini_network_dir": _spec("str", optional=True, doc="apprfunc .pkl to warm-start the networks from"),
    "buffer_name": _spec("str"),
    "buffer_warm_size": _spec("int", **NONNEG_INT),
    "buffer_max_size": _spec("int", **POS_INT),
    "buffer_mirror_obs_signs": _spec("int_list", **SIGNS,
                                     doc="mirror augmentation: per observation entry 1 (kept) or -1 (negated); "
                                         "with buffer_mirror_act_signs, None = off (replay_buffer)"),
    "buffer_mirror_act_signs": _spec("int_list", **SIGNS,
                                     doc="mirror augmentation: per action entry 1 or -1 (see the obs signs)"),
    "replay_batch_size": _spec("int", **POS_INT),
    "sample_interval": _spec("int", **POS_INT),
    "sampler_name": _spec("str"),
    "sample_batch_size": _spec("int", **POS_INT, doc="env steps per sampling, spread over vector_env_num envs"),
    "evaluator_name": _spec("str"),
    "num_eval_episode": _spec("int", **POS_INT),
    "eval_interval": _spec("int", **POS_INT),
    "eval_deterministic": _spec("bool"),
    "eval_failure_keys": _spec("str_list", allowed="a list of the env's step-info keys, each once, none named "
                                                   "'failed' (failed_episodes is the total's column)",
                               check=lambda v: len(set(v)) == len(v) and all(k.strip() for k in v)
                               and "failed" not in v,
                               doc="step-info keys that mark a failed evaluation episode where true at any step "
                                   "(the vehicle envs: collision,off_road,stalled); counted in evaluation.csv"),
    "best_network_criterion": _spec("str", *_choice("return", "fewest_failures"),
                                    doc="the best networks (apprfunc_<it>_opt.pkl): the highest evaluation return, "
                                        "or the fewest failed episodes (eval_failure_keys), then the highest return"),
    "record_value_bias": _spec("bool", doc="evaluation records the critic's value-estimation bias (cost: one "
                                           "critic call per episode, and with auto/extend up to 459 more env steps "
                                           "per time-limited episode at gamma 0.99: 3.3x a Pendulum evaluation)"),
    "bias_exclude_steps": _spec("int", optional=True, **NONNEG_INT,
                                doc="steps before a time-limit cut left out of the value bias, or rolled on past "
                                    "it; None means ceil(log 0.01 / log gamma)"),
    "bias_time_limit": _spec("str", *_choice("auto", "exclude", "extend"),
                             doc="value bias at a time-limit cut: leave out the steps before it (exclude), roll the "
                                 "episode on past it for their returns (extend), or extend where exclude would "
                                 "keep no step (auto)"),
    "save_folder": _spec("str", optional=True, doc="None means results/<env_id>/<ALG>_<time>_s<seed>"),
    "apprfunc_save_interval": _spec("int", **POS_INT),
    "log_save_interval": _spec("int", **POS_INT),
    "checkpoint_interval": _spec("int", optional=True, **POS_INT, doc="None means apprfunc_save_interval"),
    "save_buffer_in_checkpoint": _spec("bool"),
    "progress_bar": _spec("bool"),
    # distributed trainers (off_async_trainer, off_sync_trainer on Ray); defaults in RAY_DEFAULTS
    "num_samplers": _spec("int", **POS_INT, doc="Ray trainers: sampler actors, each with its own vector envs"),
    "num_buffers": _spec("int", **POS_INT, doc="Ray trainers: replay-buffer actors (at most num_samplers)"),
    "num_algs": _spec("int", **POS_INT, doc="Ray trainers: learners computing gradients (1: the driver alone)"),
    "sampler_sync_interval": _spec("int", **POS_INT,
                                   doc="Ray trainers: iterations between refreshes of the samplers' policy copies"),
    "address": _spec("str", optional=True,
                     doc="Ray cluster to join ('auto' or 'host:port'); None (or 'local') starts a local one"),
    "ray_num_cpus": _spec("int", optional=True, **POS_INT, doc="CPUs of a local Ray cluster; None means all cores"),
    "sampler_num_cpus": _spec("float", allowed="a number >= 0", check=_nonneg,
                              doc="Ray trainers: CPUs each sampler actor reserves (fractions allowed)"),
    "learner_num_cpus": _spec("float", allowed="a number >= 0", check=_nonneg,
                              doc="Ray trainers: CPUs each learner actor reserves (num_algs > 1)"),
    "sampler_max_restarts": _spec("int", **NONNEG_INT, doc="Ray trainers: restarts of a dead sampler actor"),
    # derived by init_args
    "obsv_dim": _spec("int", derived=True), "action_dim": _spec("int", derived=True),
    "action_high_limit": _spec("any", derived=True), "action_low_limit": _spec("any", derived=True),
    "action_type": _spec("str", derived=True), "resume_from": _spec("str", optional=True, derived=True),
})
BUILTIN_KEYS = frozenset(KEYS)  # this package's own keys; those registered later come from plugins

# --help and --list_keys text of the keys declared above without one
_DOCS = {
    "enable_cuda": "train on the GPU; the serial trainer also acts and evaluates there (the Ray trainers' sampler "
                   "and evaluator actors run on the CPU)",
    "seed": "seeds torch, numpy, python, the envs and the evaluation episodes",
    "reward_scale": "training rewards are multiplied by this (evaluation reports unscaled returns)",
    "vector_env_num": "envs stepped together by the sampler",
    "vector_env_type": "'sync' (one process) or 'async' (a spawned subprocess per env: a script of your own must "
                       "start the run under if __name__ == '__main__')",
    **{f"{net}_{key}": f"{word} {what}" for net, word in (("value", "critic"), ("policy", "policy"))
       for key, what in (("func_type", "family: MLP or DIFFUSION"), ("func_name", "class in that family"),
                         ("hidden_sizes", "hidden layer widths"), ("hidden_activation", "hidden activation"),
                         ("output_activation", "output activation"), ("min_log_std", "log-std floor"),
                         ("max_log_std", "log-std ceiling"))},
    "policy_act_distribution": "action distribution of an MLP policy ('default': the algorithm's)",
    "policy_std_type": "policy std: network output or parameter",
    "value_learning_rate": "critic Adam learning rate", "policy_learning_rate": "policy Adam learning rate",
    "alpha_learning_rate": "Adam learning rate of log alpha (auto_alpha)", "gamma": "discount factor",
    "tau": "Polyak rate of the target networks", "auto_alpha": "tune alpha toward the target entropy",
    "explore_noise_std": "TD3: std of the acting noise", "target_noise_std": "TD3: std of the target smoothing noise",
    "target_noise_clip": "TD3: clip of the target smoothing noise",
    "policy_schedule": "diffusion policy noise schedule", "value_schedule": "diffusion value network noise schedule",
    "trainer": "off_serial_trainer, or a Ray trainer (off_async_trainer, off_sync_trainer)",
    "max_iteration": "updates to train for (one iteration: one update and a share of sampling)",
    "buffer_name": "replay buffer class", "buffer_warm_size": "random-action transitions before the first update",
    "buffer_max_size": "replay buffer capacity (the oldest transitions are overwritten)",
    "replay_batch_size": "transitions per update", "sample_interval": "iterations between two sampler calls",
    "sampler_name": "sampler class", "evaluator_name": "evaluator class",
    "num_eval_episode": "episodes per evaluation", "eval_interval": "iterations between evaluations",
    "eval_deterministic": "evaluate the policy's deterministic action",
    "apprfunc_save_interval": "iterations between saved network files",
    "log_save_interval": "iterations per train_log.csv row",
    "save_buffer_in_checkpoint": "checkpoint the replay buffer (exact resume; its size on disk)",
    "progress_bar": "show the tqdm progress bar",
}
for _key, _doc in _DOCS.items():
    if _key in KEYS and not KEYS[_key].doc:
        KEYS[_key] = replace(KEYS[_key], doc=_doc)


RAY_TRAINERS = ("off_async_trainer", "off_sync_trainer")
RAY_DEFAULTS: dict[str, Any] = {"num_samplers": 2, "num_buffers": 1, "num_algs": 1, "sampler_sync_interval": 10,
                                "address": None, "ray_num_cpus": None, "sampler_num_cpus": 1.0,
                                "learner_num_cpus": 1.0, "sampler_max_restarts": 10}


def _type_ok(spec: KeySpec, value: Any) -> bool:
    t = spec.type
    if t == "any":
        return True
    if t == "bool":
        return isinstance(value, bool)
    if t == "int":
        return isinstance(value, int) and not isinstance(value, bool)
    if t == "float":
        return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if t == "str":
        return isinstance(value, str)
    if t == "int_list":
        return isinstance(value, (list, tuple)) and all(isinstance(v, int) and not isinstance(v, bool) for v in value)
    if t == "str_list":
        return isinstance(value, (list, tuple)) and all(isinstance(v, str) for v in value)
    if t == "dict":
        return isinstance(value, dict)
    raise AssertionError(f"unknown spec type {t}")


TYPE_WORDS = {"int": "an integer", "float": "a finite number", "bool": "true or false", "str": "a string",
              "int_list": "a list of integers", "str_list": "a list of strings", "dict": "a mapping"}


def unknown_key_message(key: str) -> str:
    if key in KEYS:  # known, but not settable here: derived from the env, or set by --resume
        return f"config key {key!r} is derived from the env or set by --resume; it cannot be given"
    close = difflib.get_close_matches(key, [k for k, s in KEYS.items() if not s.derived], n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    return (f"unknown config key {key!r}{hint}; --list_keys (or gops_dsacd.utils.config.KEYS) lists the known keys "
            "(a plugin's keys once the module that registers them is in `plugins` or --plugins)")


def import_plugins(modules: Any) -> None:
    """Import the `plugins` modules (a run's register() calls) so that their names and config keys are known. A
    module that is not there is a ConfigError naming the key; an error inside the module surfaces unchanged."""
    if modules is None:
        return
    if not KEYS["plugins"].check(modules):
        raise ConfigError(f"config key 'plugins' has value {modules!r}; allowed: {KEYS['plugins'].allowed}")
    for name in modules:
        try:
            importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name is None or not (exc.name == name or name.startswith(exc.name + ".")):
                raise  # a module the plugin imports is missing: its own error says which
            raise ConfigError(f"config key 'plugins' names module {name!r}, which is not importable here (no "
                              f"module {exc.name!r}; is its folder on PYTHONPATH?)") from None
        except Exception as exc:  # noqa: BLE001 - a bug in the plugin: as an ImportError, the command line shows
            from gops_dsacd.create_pkg.registry import ModuleImportError  # its traceback (a ValueError: one line)

            raise ModuleImportError(f"plugin module {name!r} failed to import ({type(exc).__name__}: {exc})") from exc


def validate_config(kwargs: dict[str, Any], allow_derived: bool = False) -> dict[str, Any]:
    """Check every key and value (the `plugins` modules imported first: they may register keys and names); return
    the dict with floats given as ints turned into floats. All bad keys and values are reported in one ConfigError,
    one line each, so that an edited script is fixed in one pass (the relations between keys too, among the keys
    whose own values are good)."""
    key_errors = _key_errors(kwargs, allow_derived)
    good = {k: v for k, v in kwargs.items() if k not in key_errors}
    out = dict(kwargs)
    for key, value in good.items():
        spec = KEYS[key]
        if value is not None and spec.type == "float":
            out[key] = float(value)
        if value is not None and spec.type in ("int_list", "str_list"):
            out[key] = list(value)
    raise_config_errors(list(key_errors.values()) + _relation_errors({k: out[k] for k in good}))
    return out


def config_errors(kwargs: dict[str, Any], allow_derived: bool = False) -> list[str]:
    """A message for each bad key or value (the `plugins` modules imported first), without the relations."""
    return list(_key_errors(kwargs, allow_derived).values())


def _key_errors(kwargs: dict[str, Any], allow_derived: bool) -> dict[str, str]:
    """key -> its message, for the bad keys and values (the `plugins` modules imported first)."""
    import_plugins(kwargs.get("plugins"))
    return {key: e for key, value in kwargs.items() if (e := _key_error(key, value, allow_derived))}


def raise_config_errors(errors: list[str]) -> None:
    """One ConfigError for all the messages (none: nothing to raise): one of them as it is, several a line each."""
    if errors:
        raise ConfigError(errors[0] if len(errors) == 1 else
                          f"{len(errors)} config errors:\n" + "\n".join(f"- {e}" for e in errors))


def _key_error(key: str, value: Any, allow_derived: bool) -> str:
    """What is wrong with one key and its value ("" if nothing)."""
    spec = KEYS.get(key)
    if spec is None:
        return unknown_key_message(key)
    if spec.derived and not allow_derived:
        return f"config key {key!r} is derived by init_args from the env; do not set it"
    if value is None:
        if spec.optional or spec.type == "any":
            return ""
        return f"config key {key!r} is None; allowed: {TYPE_WORDS.get(spec.type, spec.type)}"
    if not _type_ok(spec, value):
        return (f"config key {key!r} has value {value!r} of type {type(value).__name__}; "
                f"allowed: {TYPE_WORDS.get(spec.type, spec.type)}")
    if spec.check is not None and not spec.check(value):
        return f"config key {key!r} has value {value!r}; allowed: {spec.allowed}"
    return ""


def keys_read_by(alg: Any) -> set[str] | None:
    """The keys `alg` reads with an effect: its declared keys_read (None: not declared, not checked), and the config
    keys registered by plugins (not this package's) that it read through its RecordingKwargs
    (`self.defaults_read.get("my_key", 0.01)`, the README's way for a subclass of a built-in algorithm, whose
    inherited keys_read does not list them): neither named unread nor left out of config.json."""
    declared = getattr(alg, "keys_read", None)
    if declared is None:
        return None
    accessed = getattr(getattr(alg, "defaults_read", None), "accessed", set())
    return set(declared) | {k for k in accessed if k in KEYS and k not in BUILTIN_KEYS}


def unread_algorithm_keys(given: Iterable[str], keys_read: Iterable[str] | None) -> list[str]:
    """The given algorithm keys (`algorithm_key`) outside `keys_read`, what the algorithm declares that it and its
    networks read: they would change nothing. An algorithm that declares nothing (None, a plugin) is not checked."""
    if keys_read is None:
        return []
    read = set(keys_read)
    return sorted(k for k in given if k in KEYS and KEYS[k].algorithm_key and k not in read)


def check_mirror_signs(obs_signs: Any, act_signs: Any, obsv_dim: int, action_dim: int
                       ) -> tuple[np.ndarray, np.ndarray] | None:
    """The (obs, act) sign vectors of a mirror symmetry (the replay buffer's augmentation) as float32 arrays, or
    None when both are None; checked against the env's dimensions (init_args, before anything is written)."""
    if obs_signs is None and act_signs is None:
        return None
    if obs_signs is None or act_signs is None:
        raise ConfigError("buffer_mirror_obs_signs and buffer_mirror_act_signs go together; got "
                          f"obs signs {obs_signs!r} and act signs {act_signs!r}")
    out = []
    for key, signs, dim in (("buffer_mirror_obs_signs", obs_signs, obsv_dim),
                            ("buffer_mirror_act_signs", act_signs, action_dim)):
        arr = np.asarray(signs)
        if arr.shape != (dim,) or not np.all((arr == 1) | (arr == -1)):
            raise ConfigError(f"{key}={list(signs)!r}; allowed: {dim} entries, each 1 or -1 (the env's "
                              f"{'observation' if key.endswith('obs_signs') else 'action'} dimension)")
        out.append(arr.astype(np.float32))
    return out[0], out[1]


def _relation_errors(kw: dict[str, Any]) -> list[str]:
    """A message for each broken relation between keys (all of them: one pass fixes them)."""
    errors: list[str] = []

    def both(a: str, b: str) -> bool:
        return kw.get(a) is not None and kw.get(b) is not None

    if both("replay_batch_size", "buffer_warm_size") and kw["replay_batch_size"] > kw["buffer_warm_size"]:
        errors.append(f"replay_batch_size={kw['replay_batch_size']} is larger than "
                      f"buffer_warm_size={kw['buffer_warm_size']}; allowed: replay_batch_size <= buffer_warm_size")
    if both("buffer_warm_size", "buffer_max_size") and kw["buffer_warm_size"] > kw["buffer_max_size"]:
        errors.append(f"buffer_warm_size={kw['buffer_warm_size']} is larger than "
                      f"buffer_max_size={kw['buffer_max_size']}; allowed: buffer_warm_size <= buffer_max_size")
    if both("sample_batch_size", "vector_env_num") and kw["sample_batch_size"] % kw["vector_env_num"]:
        errors.append(f"sample_batch_size={kw['sample_batch_size']} is not a multiple of "
                      f"vector_env_num={kw['vector_env_num']}; allowed: a multiple, each env steps equally")
    if kw.get("trainer") in RAY_TRAINERS:
        errors += _ray_relation_errors({**RAY_DEFAULTS, **kw})
    if both("best_network_criterion", "eval_failure_keys") and kw["best_network_criterion"] == "fewest_failures" \
            and not kw["eval_failure_keys"]:
        errors.append(f"best_network_criterion='fewest_failures' with eval_failure_keys="
                      f"{kw['eval_failure_keys']!r}: no episode can fail; allowed: name the env's failure keys "
                      f"in eval_failure_keys (e.g. collision,off_road) or best_network_criterion='return'")
    if both("policy_min_log_std", "policy_max_log_std") and kw["policy_min_log_std"] >= kw["policy_max_log_std"]:
        errors.append(f"policy_min_log_std={kw['policy_min_log_std']} must be below "
                      f"policy_max_log_std={kw['policy_max_log_std']}")
    return errors


def _ray_relation_errors(kw: dict[str, Any]) -> list[str]:
    errors: list[str] = []
    if kw["address"] not in (None, "local") and kw["ray_num_cpus"] is not None:  # ray.init: no num_cpus to join
        errors.append(f"ray_num_cpus={kw['ray_num_cpus']} with address={kw['address']!r}: ray_num_cpus sizes a "
                      f"local cluster that the run starts itself; allowed: address None (a local cluster) or "
                      f"ray_num_cpus None (the joined cluster has the CPUs its `ray start` gave it)")
    if kw["num_buffers"] > kw["num_samplers"]:  # sampler i feeds buffer i % num_buffers: none may stay empty
        errors.append(f"num_buffers={kw['num_buffers']} is larger than num_samplers={kw['num_samplers']}; "
                      f"allowed: num_buffers <= num_samplers (each buffer is fed by its own samplers)")
    if kw["num_samplers"] % kw["num_buffers"]:  # replay batches take the buffers in turn, whatever their feeds
        errors.append(f"num_samplers={kw['num_samplers']} is not a multiple of num_buffers={kw['num_buffers']}; "
                      "allowed: a multiple (sampler i feeds buffer i % num_buffers and replay batches take the "
                      "buffers in turn: an uneven split would replay some samplers' transitions more often)")
    if kw["num_buffers"] > 1 and kw.get("replay_batch_size") is not None and kw.get("buffer_warm_size") is not None:
        share = math.ceil(kw["buffer_warm_size"] / kw["num_buffers"])  # each batch comes from one buffer
        # off_sync_trainer: each learner draws its replay_batch_size / num_algs rows from a buffer of its own turn
        learners = kw["num_algs"] if kw["trainer"] == "off_sync_trainer" else 1
        if kw["replay_batch_size"] // learners > share:  # ran, drawing 256-row batches from 150 rows, silently
            drawn = (f"replay_batch_size={kw['replay_batch_size']}" if learners == 1 else
                     f"replay_batch_size / num_algs = {kw['replay_batch_size']} / {learners} = "
                     f"{kw['replay_batch_size'] // learners} (the rows each learner draws)")
            errors.append(f"{drawn} is larger than each buffer's share of the warm-up, buffer_warm_size / "
                          f"num_buffers = {kw['buffer_warm_size']} / {kw['num_buffers']} = {share} (a replay batch "
                          f"comes from one buffer); allowed: at most {share}, a larger buffer_warm_size or fewer "
                          "buffers")
    if kw["trainer"] == "off_sync_trainer" and kw.get("replay_batch_size") is not None \
            and kw["replay_batch_size"] % kw["num_algs"]:
        errors.append(f"replay_batch_size={kw['replay_batch_size']} is not a multiple of num_algs="
                      f"{kw['num_algs']}; allowed: a multiple (off_sync_trainer splits each batch among the "
                      f"learners)")
    return errors
