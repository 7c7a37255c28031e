"""Replay buffers by `buffer_name`."""
from __future__ import annotations

from typing import Any

from gops_dsacd.create_pkg.registry import Registry

BUFFER_REGISTRY = Registry("buffer", "buffer_name", takes_run_kwargs=True)
register = BUFFER_REGISTRY.register
register("replay_buffer", "gops_dsacd.trainer.buffer.replay_buffer:ReplayBuffer")


def create_buffer(**kwargs: Any) -> Any:
    """The replay buffer named by `buffer_name` ("replay_buffer"), built from the whole flat kwargs dict."""
    return BUFFER_REGISTRY.create(kwargs.get("buffer_name", "replay_buffer"), **kwargs)
