"""Trainers by `trainer` name."""
from __future__ import annotations

import os
from typing import Any

from gops_dsacd.create_pkg.registry import Registry
from gops_dsacd.utils.init_args import save_config

TRAINER_REGISTRY = Registry("trainer", "trainer")
register = TRAINER_REGISTRY.register
register("off_serial_trainer", "gops_dsacd.trainer.off_serial_trainer:OffSerialTrainer")
# Ray trainers: their modules import without Ray; building one without it stops with the install command
register("off_async_trainer", "gops_dsacd.trainer.off_async_trainer:OffAsyncTrainer")
register("off_sync_trainer", "gops_dsacd.trainer.off_sync_trainer:OffSyncTrainer")


def create_trainer(alg: Any, sampler: Any, buffer: Any, evaluator: Any, **kwargs: Any) -> Any:
    """The trainer named by `trainer`. In GOPS's calling sequence (init_args, then create_alg, ...) config.json was
    written before the algorithm existed: its network arguments left to defaults are added to it here, so that the
    run rebuilds (and resumes under the rules it started with) even if a default changes."""
    missing = {k: v for k, v in getattr(alg, "network_args", {}).items() if k not in kwargs}
    if missing:
        kwargs = {**kwargs, **missing}
        folder = kwargs.get("save_folder")
        if folder and "resume_from" not in kwargs and os.path.isfile(os.path.join(folder, "config.json")):
            save_config(kwargs)
    return TRAINER_REGISTRY.create(kwargs.get("trainer", "off_serial_trainer"), alg, sampler, buffer, evaluator,
                                   **kwargs)
