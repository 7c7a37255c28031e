"""check_names: every registry name a run's kwargs use exists, checked before anything is built or written."""
from __future__ import annotations

import sys
import warnings
from typing import Any

from gops_dsacd.create_pkg.create_alg import ALG_REGISTRY
from gops_dsacd.create_pkg.create_apprfunc import APPRFUNC_REGISTRY
from gops_dsacd.create_pkg.create_buffer import BUFFER_REGISTRY
from gops_dsacd.create_pkg.create_env import ENV_REGISTRY
from gops_dsacd.create_pkg.create_evaluator import EVALUATOR_REGISTRY
from gops_dsacd.create_pkg.create_sampler import SAMPLER_REGISTRY
from gops_dsacd.create_pkg.create_trainer import TRAINER_REGISTRY
from gops_dsacd.create_pkg.registry import Registry
from gops_dsacd.utils.config import _MODULE_NAME, ConfigError, OneLineWarning
from gops_dsacd.utils.init_args import TRAINING_DEFAULTS


class UnrecordedPluginWarning(OneLineWarning):
    """A name the run uses was registered by a module the run's `plugins` does not name (or by the script itself):
    config.json would not make a new process register it again."""


def _names_used(args: dict[str, Any]) -> list[tuple[Registry, str, str]]:
    """(registry, name, key) of every registry name the kwargs use."""
    for key in ("algorithm", "env_id"):
        if key not in args:
            raise ConfigError(f"config key {key!r} is required")
    used = [(ALG_REGISTRY, args["algorithm"], "algorithm"), (ENV_REGISTRY, args["env_id"], "env_id")]
    for registry, key in ((TRAINER_REGISTRY, "trainer"), (BUFFER_REGISTRY, "buffer_name"),
                          (SAMPLER_REGISTRY, "sampler_name"), (EVALUATOR_REGISTRY, "evaluator_name")):
        used.append((registry, args.get(key, TRAINING_DEFAULTS[key]), key))
    for net in ("value", "policy"):
        # a pair given whole; half of one is completed by the algorithm's defaults and checked when it is built
        if args.get(f"{net}_func_type") is not None and args.get(f"{net}_func_name") is not None:
            used.append((APPRFUNC_REGISTRY, f"{args.get(net + '_func_type')}/{args.get(net + '_func_name')}",
                         f"{net}_func_type/{net}_func_name"))
    return used


def check_names(args: dict[str, Any]) -> None:
    """Every registry name in the kwargs exists: unknown names stop the run before anything is built."""
    for registry, name, key in _names_used(args):
        registry.check(name, key_name=key)


def _importable(module_name: str) -> bool:
    """A module of that name with an import spec: not the script (`__main__`, even under `python -m`, whose
    module would run its training again), nor code a tool runs under a name of its own."""
    module = sys.modules.get(module_name)
    return (module_name != "__main__" and _MODULE_NAME.fullmatch(module_name) is not None and module is not None
            and getattr(module, "__spec__", None) is not None)


def warn_unrecorded_plugins(args: dict[str, Any]) -> None:
    """UnrecordedPluginWarning for each name the run uses that was registered by a module its `plugins` does not
    name: config.json would not make a new process (--resume, --config, example_run) register it again. Given the
    complete kwargs (create_trainer's: a network named without its type has the algorithm's type there)."""
    plugins = args.get("plugins") or []
    for registry, name, key in _names_used(args):
        chain = registry.origin_chain(name)
        if not chain or chain[0] == "gops_dsacd" or chain[0].startswith("gops_dsacd.") or \
                any(module in plugins for module in chain):  # a listed package whose import registers it
            continue
        if _importable(chain[0]):
            origin = module = chain[0]
            for outer in chain[1:]:  # the plugin package whose import ran it, by its own name
                if chain[0].startswith(outer + ".") and _importable(outer):
                    module = outer
            fix = (f"name it in the run's kwargs, 'plugins': [{module!r}] (an example_run script or a --resume of "
                   f"this run takes --plugins {module}; its folder must be on PYTHONPATH there)")
        else:
            origin = f"the running script ({chain[0]})"
            fix = ("put the register() calls in a module of their own and name it: 'plugins': ['my_pkg.register'] "
                   "(or --plugins my_pkg.register)")
        warnings.warn(f"{registry.kind} {key}={name!r} is registered by {origin}, which the run's `plugins` does not "
                      f"name: --resume, --config and example_run of this run will not know the name; {fix}",
                      UnrecordedPluginWarning, stacklevel=3)
