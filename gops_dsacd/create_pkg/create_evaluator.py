"""Evaluators by `evaluator_name`."""
from __future__ import annotations

from typing import Any

from gops_dsacd.create_pkg.registry import Registry

EVALUATOR_REGISTRY = Registry("evaluator", "evaluator_name", takes_run_kwargs=True)
register = EVALUATOR_REGISTRY.register
register("evaluator", "gops_dsacd.trainer.evaluator.evaluator:Evaluator")


def create_evaluator(**kwargs: Any) -> Any:
    """The evaluator named by `evaluator_name` ("evaluator"), built from the whole flat kwargs dict."""
    return EVALUATOR_REGISTRY.create(kwargs.get("evaluator_name", "evaluator"), **kwargs)
