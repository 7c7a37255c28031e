"""Trainers by `trainer` name."""
from __future__ import annotations

import os
from typing import Any

from gops_dsacd.create_pkg.registry import Registry
from gops_dsacd.utils.init_args import save_config

TRAINER_REGISTRY = Registry("trainer", "trainer", takes_run_kwargs=True)
register = TRAINER_REGISTRY.register
register("off_serial_trainer", "gops_dsacd.trainer.off_serial_trainer:OffSerialTrainer")
# Ray trainers: their modules import without Ray; building one without it stops with the install command
register("off_async_trainer", "gops_dsacd.trainer.off_async_trainer:OffAsyncTrainer")
register("off_sync_trainer", "gops_dsacd.trainer.off_sync_trainer:OffSyncTrainer")


def config_defaults(alg: Any) -> dict[str, Any]:
    """alg.config_defaults() (AlgorithmBase), or a plugin algorithm's `network_args` where it has no such method."""
    method = getattr(alg, "config_defaults", None)
    return dict(method()) if callable(method) else dict(getattr(alg, "network_args", {}))


def create_trainer(alg: Any, sampler: Any, buffer: Any, evaluator: Any, **kwargs: Any) -> Any:
    """The trainer named by `trainer`. In GOPS's calling sequence (init_args, then create_alg, ...) config.json was
    written before the algorithm existed: the keys the algorithm and its networks left to defaults are added to it
    here (`config_defaults`), so that the run rebuilds (and resumes under the rules it started with) even if a
    default changes."""
    from gops_dsacd.create_pkg.check_names import warn_unrecorded_plugins  # lazy: it imports this module

    missing = {k: v for k, v in config_defaults(alg).items() if k not in kwargs}
    if missing:
        kwargs = {**kwargs, **missing}
        folder = kwargs.get("save_folder")
        if folder and "resume_from" not in kwargs and os.path.isfile(os.path.join(folder, "config.json")):
            save_config(kwargs)
    warn_unrecorded_plugins(kwargs)  # with the networks' keys complete
    return TRAINER_REGISTRY.create(kwargs.get("trainer", "off_serial_trainer"), alg, sampler, buffer, evaluator,
                                   **kwargs)
