"""Complete checkpoints: written atomically, so a crash mid-write leaves the previous one intact."""
from __future__ import annotations

import os
import pickle
import random
from typing import Any

import numpy as np
import torch

from gops_dsacd.utils.common import write_atomic

CHECKPOINT_NAME = "checkpoint.pt"


def rng_states() -> dict[str, Any]:
    states = {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        states["cuda"] = torch.cuda.get_rng_state_all()
    return states


def set_rng_states(states: dict[str, Any]) -> None:
    random.setstate(states["python"])
    np.random.set_state(states["numpy"])
    torch.set_rng_state(states["torch"])
    if "cuda" in states and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(states["cuda"])


def checkpoint_path(save_folder: str) -> str:
    return os.path.join(save_folder, "checkpoint", CHECKPOINT_NAME)


def torch_save_atomic(obj: Any, path: str) -> str:
    """torch.save whole or not at all, flushed to disk before the rename (utils.common.write_atomic)."""
    return write_atomic(path, lambda f: torch.save(obj, f), binary=True, fsync=True)


def save_checkpoint(save_folder: str, state: dict[str, Any]) -> str:
    path = checkpoint_path(save_folder)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    return torch_save_atomic(state, path)


def load_checkpoint(save_folder: str) -> dict[str, Any]:
    from gops_dsacd.utils.config import ConfigError

    path = checkpoint_path(save_folder)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"no checkpoint at {path}: nothing to resume (was checkpoint_interval reached?)")
    try:  # our own files hold numpy arrays and RNG tuples, which the weights-only loader refuses
        return torch.load(path, map_location="cpu", weights_only=False)
    except (EOFError, RuntimeError, pickle.UnpicklingError, ValueError) as exc:  # a truncated or damaged file
        raise ConfigError(f"--resume: the checkpoint {path} cannot be read ({type(exc).__name__}: "
                          f"{str(exc)[:200]}); the file is damaged (a copy cut short, or a disk that filled up "
                          f"before 2026-12-23, when checkpoints were not yet flushed before the rename)") from None
