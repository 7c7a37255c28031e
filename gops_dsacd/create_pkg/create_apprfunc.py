"""Approximate functions (networks) by `<key>_func_type` and `<key>_func_name`, e.g. MLP + StochaPolicy."""
from __future__ import annotations

import difflib
import inspect
import re
from typing import Any

from torch import nn

from gops_dsacd.create_pkg.registry import Registry
from gops_dsacd.utils.config import KEYS, ConfigError

APPRFUNC_REGISTRY = Registry("apprfunc", "func_type/func_name")


def register(func_type: str, func_name: str, entry: Any, overwrite: bool = False, **default_kwargs: Any) -> None:
    """Add a network class: `register("MLP", "StochaPolicy", "gops_dsacd.apprfunc.mlp:StochaPolicy")`."""
    if "/" in func_type:  # the registry key is "func_type/func_name": a "/" in the type would make keys ambiguous
        raise ValueError(f"func_type={func_type!r}; allowed: a name without '/'")
    APPRFUNC_REGISTRY.register(f"{func_type}/{func_name}", entry, overwrite=overwrite, **default_kwargs)


for _name in ("DetermPolicy", "StochaPolicy", "ActionValue", "ActionValueDistri", "StateValue"):
    register("MLP", _name, f"gops_dsacd.apprfunc.mlp:{_name}")
register("DIFFUSION", "DiffusionNet", "gops_dsacd.apprfunc.diffusion_net:DiffusionNet")
register("DIFFUSION", "DiffusionValueNet", "gops_dsacd.apprfunc.diffusion_value_net:DiffusionValueNet")


# `value_*` / `policy_*` config keys that the algorithm reads, not the network: kept from a network class that
# takes **kwargs (a subclass of DiffusionNet that forwards **kw failed on policy_update_start). tests/test_config.py
# checks that every such key of KEYS is here or a constructor argument of a built-in network.
_ALGORITHM_SIDE_KEYS: set[str] = {
    "value_learning_rate", "policy_learning_rate", "policy_act_distribution", "policy_update_start",
    "value_norm_source", "value_target_statistics", "value_mean_head_target"}


def register_algorithm_side_keys(*names: str) -> None:
    """Mark `value_*` / `policy_*` config keys (registered with `register_keys`) as read by an algorithm, so that
    they are not handed to a network class that takes **kwargs."""
    for name in names:
        if not isinstance(name, str) or not name.startswith(("value_", "policy_")):
            raise ValueError(f"{name!r}; allowed: a config key starting with 'value_' or 'policy_'")
    _ALGORITHM_SIDE_KEYS.update(names)


def algorithm_side_keys() -> frozenset[str]:
    return frozenset(_ALGORITHM_SIDE_KEYS)


def get_apprfunc_dict(key: str, **kwargs: Any) -> dict[str, Any]:
    """Constructor kwargs of the `key` network ("value" or "policy"): every `<key>_*` entry without its prefix (but
    the algorithm's own, `algorithm_side_keys()`), plus the env dimensions. The factory passes on only the arguments
    the class accepts."""
    prefix = key + "_"
    d = {k[len(prefix):]: v for k, v in kwargs.items()
         if k.startswith(prefix) and k not in _ALGORITHM_SIDE_KEYS}
    d["apprfunc"] = d.pop("func_type")
    d["name"] = d.pop("func_name")
    d["obs_dim"] = kwargs["obsv_dim"]
    d["act_dim"] = kwargs["action_dim"]
    return d


def apprfunc_call_args(**kwargs: Any) -> dict[str, Any]:
    """The arguments create_apprfunc passes to the class for these kwargs, with the constructor's own defaults
    filled in (what the network is actually built with)."""
    key = f"{kwargs['apprfunc']}/{kwargs['name']}"
    cls, defaults = APPRFUNC_REGISTRY.get(key)
    args = {**defaults, **{k: v for k, v in kwargs.items() if k not in ("apprfunc", "name")}}
    params = inspect.signature(cls).parameters
    if not any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
        foreign = sorted(k for k in defaults if k not in params)
        if foreign:  # they were dropped with the run's other keys, unseen: the network was built without them
            close = {k: difflib.get_close_matches(k, list(params), n=1) for k in foreign}
            hint = "".join(f" ({k!r}: did you mean {c[0]!r}?)" for k, c in close.items() if c)
            raise ConfigError(f"apprfunc {key!r} is {APPRFUNC_REGISTRY.registered_by(key)} (create_apprfunc."
                              f"register) with default kwargs {foreign}, which "
                              f"{getattr(cls, '__name__', key)} does not take{hint}; allowed: "
                              f"{', '.join(n for n in params if n != 'self')}")
        args = {k: v for k, v in args.items() if k in params}
    for name, p in params.items():
        if p.default is not inspect.Parameter.empty and p.kind is not inspect.Parameter.VAR_KEYWORD:
            args.setdefault(name, p.default)
    return args


def network_config_keys(kwargs: dict[str, Any]) -> dict[str, Any]:
    """The `value_*` / `policy_*` config keys of every argument the networks are built with from these kwargs
    (func type and name, given values and constructor defaults): recorded in config.json, a run rebuilds the same
    networks even after a default changes. Only keys the config knows, with plain values (lists for tuples)."""
    out: dict[str, Any] = {}
    for key in ("value", "policy"):
        if f"{key}_func_type" not in kwargs or f"{key}_func_name" not in kwargs:
            continue
        APPRFUNC_REGISTRY.check(f"{kwargs[f'{key}_func_type']}/{kwargs[f'{key}_func_name']}",
                                key_name=f"{key}_func_type/{key}_func_name")  # the run's keys in the message
        args = apprfunc_call_args(**get_apprfunc_dict(key, **kwargs))
        entries = {"func_type": kwargs[f"{key}_func_type"], "func_name": kwargs[f"{key}_func_name"], **args}
        for name, value in entries.items():
            full = f"{key}_{name}"
            if isinstance(value, tuple):
                value = list(value)
            if full in KEYS and (value is None or isinstance(value, (bool, int, float, str, list))):
                out[full] = value
    return out


def unrecorded_network_args(kwargs: dict[str, Any]) -> dict[str, str]:
    """{config key it would have: 'value MLP/MyQ: out_scale=1.0'} for each constructor argument the networks are
    built with that has no config key (a plugin network's own argument, left to its default): config.json cannot
    record it, so a later change of that default alters a rebuilt run unseen. The built-in networks have none."""
    out = {}
    for key in ("value", "policy"):
        if f"{key}_func_type" not in kwargs or f"{key}_func_name" not in kwargs:
            continue
        args = apprfunc_call_args(**get_apprfunc_dict(key, **kwargs))
        name = f"{key} {kwargs[f'{key}_func_type']}/{kwargs[f'{key}_func_name']}"
        out.update({f"{key}_{arg}": f"{name}: {arg}={value!r}" for arg, value in args.items()
                    if arg not in ("obs_dim", "act_dim") and f"{key}_{arg}" not in KEYS})
    return out


def create_apprfunc(**kwargs: Any) -> nn.Module:
    """Build `kwargs["apprfunc"]/kwargs["name"]` with the constructor arguments found in kwargs."""
    key = f"{kwargs['apprfunc']}/{kwargs['name']}"
    cls, _ = APPRFUNC_REGISTRY.get(key)
    return cls(**apprfunc_call_args(**kwargs))


def create_network(key: str, kwargs: dict[str, Any]) -> nn.Module:
    """The `key` network ("value" or "policy") of a run's kwargs. A constructor's ValueError names its own
    arguments (beta_min=...); re-raised with the config keys they come from (value_beta_min=...), since DSAC-D has a
    diffusion chain on both sides."""
    d = get_apprfunc_dict(key, **kwargs)
    try:
        net = create_apprfunc(**d)
    except ValueError as exc:
        if type(exc) is not ValueError:  # a ConfigError or a registry's error keeps its type and text
            raise
        names = sorted((k for k in apprfunc_call_args(**d) if k not in ("obs_dim", "act_dim")), key=len, reverse=True)
        if not names:
            raise
        # an argument as "name=" or an underscored name; a plain word ("size", "a") is left alone
        pattern = re.compile(r"(?<![\w.])(" + "|".join(map(re.escape, names)) + r")(?=\W|$)")
        rewrite = (lambda m: f"{key}_{m.group(1)}"
                   if "_" in m.group(1) or m.string[m.end():m.end() + 1] == "=" else m.group(1))
        raise ValueError(pattern.sub(rewrite, str(exc))) from exc
    # no parameters: the optimizer said only "optimizer got an empty parameter list", naming no network
    if isinstance(net, nn.Module) and next(net.parameters(), None) is None:
        raise ValueError(f"{key}_func_type/{key}_func_name={d['apprfunc']}/{d['name']} built a network without "
                         "parameters: nothing for its optimizer to train; allowed: a network with parameters")
    return net
