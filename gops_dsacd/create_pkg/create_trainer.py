"""Trainers by `trainer` name."""
from __future__ import annotations

from typing import Any

from gops_dsacd.create_pkg.registry import Registry

TRAINER_REGISTRY = Registry("trainer", "trainer")
register = TRAINER_REGISTRY.register
register("off_serial_trainer", "gops_dsacd.trainer.off_serial_trainer:OffSerialTrainer")
# Ray trainers: their modules import without Ray; building one without it stops with the install command
register("off_async_trainer", "gops_dsacd.trainer.off_async_trainer:OffAsyncTrainer")
register("off_sync_trainer", "gops_dsacd.trainer.off_sync_trainer:OffSyncTrainer")


def create_trainer(alg: Any, sampler: Any, buffer: Any, evaluator: Any, **kwargs: Any):
    return TRAINER_REGISTRY.create(kwargs.get("trainer", "off_serial_trainer"), alg, sampler, buffer, evaluator,
                                   **kwargs)
