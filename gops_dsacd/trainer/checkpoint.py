"""Complete checkpoints: written atomically, so a crash mid-write leaves the previous one intact."""
from __future__ import annotations

import errno
import glob
import os
import pickle
import random
from typing import Any

import numpy as np
import torch

from gops_dsacd.utils.common import write_atomic

CHECKPOINT_NAME = "checkpoint.pt"


def rng_states() -> dict[str, Any]:
    """The global RNG states; CUDA's only where this process uses CUDA (a CPU run on a GPU host does not start
    it), and then the current device's alone (the one enable_cuda trains on): a checkpoint of a host with more GPUs
    then resumes where fewer are visible."""
    states = {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state()}
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        states["cuda_device"] = torch.cuda.get_rng_state()
    return states


def set_rng_states(states: dict[str, Any]) -> None:
    random.setstate(states["python"])
    np.random.set_state(states["numpy"])
    torch.set_rng_state(states["torch"])
    if not torch.cuda.is_available():
        return
    if "cuda_device" in states:
        torch.cuda.set_rng_state(states["cuda_device"])
    elif "cuda" in states:  # checkpoints before 2026-12-24: every visible device's; the current one's, if saved
        index = torch.cuda.current_device() if torch.cuda.is_initialized() else 0  # current_device() starts CUDA
        if index < len(states["cuda"]):
            torch.cuda.set_rng_state(states["cuda"][index])


def cpu_state_dict(state: dict[str, Any]) -> dict[str, Any]:
    """A state dict with CPU tensors (no copy of those already there): the networks files (.pkl) of a GPU run then
    load with a plain torch.load on a machine without one."""
    return {k: v.detach().cpu() if isinstance(v, torch.Tensor) else v for k, v in state.items()}


def checkpoint_path(save_folder: str) -> str:
    return os.path.join(save_folder, "checkpoint", CHECKPOINT_NAME)


def torch_save_atomic(obj: Any, path: str) -> str:
    """torch.save whole or not at all, flushed to disk before the rename (utils.common.write_atomic)."""
    return write_atomic(path, lambda f: torch.save(obj, f), binary=True, fsync=True)


def save_checkpoint(save_folder: str, state: dict[str, Any]) -> str:
    """Write the checkpoint atomically, then remove the temporary files that killed writers left (SIGKILL, the
    OOM killer: no handler runs to remove them). Each holds a whole buffer: one per preemption could fill the disk."""
    path = checkpoint_path(save_folder)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    torch_save_atomic(state, path)
    for stale in glob.glob(glob.escape(path) + ".tmp*"):
        if stale[len(path) + 4:].isdigit():  # write_atomic's names: <path>.tmp<pid>
            try:
                os.remove(stale)
            except OSError:  # gone already, or not ours to remove: the checkpoint itself is written
                pass
    return path


def load_checkpoint(save_folder: str) -> dict[str, Any]:
    path = checkpoint_path(save_folder)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"no checkpoint at {path}: nothing to resume (was checkpoint_interval reached?)")
    try:  # our own files hold numpy arrays and RNG tuples, which the weights-only loader refuses
        return torch.load(path, map_location="cpu", weights_only=False)
    except OSError as exc:
        if exc.errno != errno.EINVAL:  # EIO, ESTALE, EACCES: the disk or the mount, not the file; say it as it is
            raise
        raise _damaged(path, save_folder, exc) from None  # torch's reader on a zip cut short
    except (EOFError, RuntimeError, pickle.UnpicklingError, ValueError) as exc:  # a truncated or damaged file
        raise _damaged(path, save_folder, exc) from None


def _damaged(path: str, save_folder: str, exc: BaseException) -> Exception:
    from gops_dsacd.utils.config import ConfigError

    reason = str(exc).strip().splitlines()[0] if str(exc).strip() else "no message"
    reason = reason if len(reason) <= 200 else reason[:200].rsplit(" ", 1)[0] + " ..."  # whole words
    return ConfigError(f"--resume: the checkpoint {path} cannot be read ({type(exc).__name__}: {reason}); the "
                       "file is damaged (a copy cut short, or a disk that filled up in a version before "
                       "2026-12-23, which did not flush it before the rename). Its run's networks are in "
                       f"{os.path.join(save_folder, 'apprfunc')}: a new run can start from them with "
                       f"ini_network_dir={os.path.join(save_folder, 'apprfunc', '<file>.pkl')}")
