"""Approximate functions (networks) by `<key>_func_type` and `<key>_func_name`, e.g. MLP + StochaPolicy."""
from __future__ import annotations

import inspect
from typing import Any

from torch import nn

from gops_dsacd.create_pkg.registry import Registry

APPRFUNC_REGISTRY = Registry("apprfunc", "func_type/func_name")


def register(func_type: str, func_name: str, entry: Any, overwrite: bool = False, **default_kwargs: Any) -> None:
    """Add a network class: `register("MLP", "StochaPolicy", "gops_dsacd.apprfunc.mlp:StochaPolicy")`."""
    APPRFUNC_REGISTRY.register(f"{func_type}/{func_name}", entry, overwrite=overwrite, **default_kwargs)


for _name in ("DetermPolicy", "StochaPolicy", "ActionValue", "ActionValueDistri", "StateValue"):
    register("MLP", _name, f"gops_dsacd.apprfunc.mlp:{_name}")
register("DIFFUSION", "DiffusionNet", "gops_dsacd.apprfunc.diffusion_net:DiffusionNet")
register("DIFFUSION", "DiffusionValueNet", "gops_dsacd.apprfunc.diffusion_net:DiffusionValueNet")


def get_apprfunc_dict(key: str, **kwargs: Any) -> dict[str, Any]:
    """Constructor kwargs of the `key` network ("value" or "policy"): every `<key>_*` entry without its prefix, plus
    the env dimensions. The factory passes on only the arguments the class accepts."""
    prefix = key + "_"
    d = {k[len(prefix):]: v for k, v in kwargs.items() if k.startswith(prefix)}
    d["apprfunc"] = d.pop("func_type")
    d["name"] = d.pop("func_name")
    d["obs_dim"] = kwargs["obsv_dim"]
    d["act_dim"] = kwargs["action_dim"]
    return d


def create_apprfunc(**kwargs: Any) -> nn.Module:
    """Build `kwargs["apprfunc"]/kwargs["name"]` with the constructor arguments found in kwargs."""
    key = f"{kwargs['apprfunc']}/{kwargs['name']}"
    cls, defaults = APPRFUNC_REGISTRY.get(key)
    args = {**defaults, **{k: v for k, v in kwargs.items() if k not in ("apprfunc", "name")}}
    params = inspect.signature(cls).parameters
    if not any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
        args = {k: v for k, v in args.items() if k in params}
    return cls(**args)
