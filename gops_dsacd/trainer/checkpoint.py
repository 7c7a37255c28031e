"""Complete checkpoints: written atomically, so a crash mid-write leaves the previous one intact."""
from __future__ import annotations

import os
import random
from typing import Any

import numpy as np
import torch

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


def save_checkpoint(save_folder: str, state: dict[str, Any]) -> str:
    path = checkpoint_path(save_folder)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    tmp = path + ".tmp"
    try:
        torch.save(state, tmp)
        os.replace(tmp, path)
    except BaseException:  # a second Ctrl-C or a full disk mid-write: the previous checkpoint stays, no stray file
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
    return path


def load_checkpoint(save_folder: str) -> dict[str, Any]:
    path = checkpoint_path(save_folder)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"no checkpoint at {path}: nothing to resume (was checkpoint_interval reached?)")
    # our own files hold numpy arrays and RNG tuples, which the weights-only loader refuses
    return torch.load(path, map_location="cpu", weights_only=False)
