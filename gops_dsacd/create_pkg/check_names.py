"""check_names: every registry name a run's kwargs use exists, checked before anything is built or written."""
from __future__ import annotations

from typing import Any

from gops_dsacd.create_pkg.create_alg import ALG_REGISTRY
from gops_dsacd.create_pkg.create_apprfunc import APPRFUNC_REGISTRY
from gops_dsacd.create_pkg.create_buffer import BUFFER_REGISTRY
from gops_dsacd.create_pkg.create_env import ENV_REGISTRY
from gops_dsacd.create_pkg.create_evaluator import EVALUATOR_REGISTRY
from gops_dsacd.create_pkg.create_sampler import SAMPLER_REGISTRY
from gops_dsacd.create_pkg.create_trainer import TRAINER_REGISTRY
from gops_dsacd.utils.config import ConfigError
from gops_dsacd.utils.init_args import TRAINING_DEFAULTS


def check_names(args: dict[str, Any]) -> None:
    """Every registry name in the kwargs exists: unknown names stop the run before anything is built."""
    for key in ("algorithm", "env_id"):
        if key not in args:
            raise ConfigError(f"config key {key!r} is required")
    ALG_REGISTRY.check(args["algorithm"])
    ENV_REGISTRY.check(args["env_id"])
    for registry, key in ((TRAINER_REGISTRY, "trainer"), (BUFFER_REGISTRY, "buffer_name"),
                          (SAMPLER_REGISTRY, "sampler_name"), (EVALUATOR_REGISTRY, "evaluator_name")):
        registry.check(args.get(key, TRAINING_DEFAULTS[key]))
    for net in ("value", "policy"):
        # a pair given whole; half of one is completed by the algorithm's defaults and checked when it is built
        if args.get(f"{net}_func_type") is not None and args.get(f"{net}_func_name") is not None:
            APPRFUNC_REGISTRY.check(f"{args.get(net + '_func_type')}/{args.get(net + '_func_name')}",
                                    key_name=f"{net}_func_type/{net}_func_name")
