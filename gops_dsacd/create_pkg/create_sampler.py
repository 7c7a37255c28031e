"""Samplers by `sampler_name`."""
from __future__ import annotations

from typing import Any

from gops_dsacd.create_pkg.registry import Registry

SAMPLER_REGISTRY = Registry("sampler", "sampler_name", takes_run_kwargs=True)
register = SAMPLER_REGISTRY.register
register("off_sampler", "gops_dsacd.trainer.sampler.off_sampler:OffSampler")


def create_sampler(**kwargs: Any) -> Any:
    """The sampler named by `sampler_name` ("off_sampler"), built from the whole flat kwargs dict."""
    return SAMPLER_REGISTRY.create(kwargs.get("sampler_name", "off_sampler"), **kwargs)
