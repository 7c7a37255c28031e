"""Small pieces shared by every algorithm and trainer: seeding, Polyak averaging, action scaling, devices, atomic
file writes."""
from __future__ import annotations

import os
import random
from typing import IO, Any, Callable, Iterable

import numpy as np
import torch
from torch import nn


def set_seed(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


@torch.no_grad()
def polyak_update(target: nn.Module, source: nn.Module, tau: float, average_buffers: bool = False) -> None:
    """target <- (1 - tau) target + tau source for the parameters; buffers are copied, or, with average_buffers,
    the floating-point ones averaged like the parameters (and the rest copied).

    Why average: a network whose output is mapped through running statistics (DiffusionValueNet's z_mean, z_std)
    computes z_mean + z_std * h(params). Copying the statistics onto lagging parameters makes the target read
    today's statistics with the parameters of about 1 / tau updates ago; while the statistics drift (returns grow as
    the policy improves) that is a bias, compounded by bootstrapping (docs/results.md). Averaged, both lag alike and
    the target stays close to the running average of the online function (the statistics and the parameters are
    averaged separately, so to first order). Constant buffers are unchanged by the average."""
    t_params, s_params = list(target.parameters()), list(source.parameters())
    torch._foreach_lerp_(t_params, s_params, tau)
    for tb, sb in zip(target.buffers(), source.buffers()):
        if average_buffers and tb.is_floating_point():
            tb.lerp_(sb, tau)
        else:
            tb.copy_(sb)


def set_requires_grad(params: Iterable[nn.Parameter], flag: bool) -> None:
    for p in params:
        p.requires_grad_(flag)


def scale_action(action_unit: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """[-1, 1] -> [low, high] (the networks always act in [-1, 1])."""
    return low + (np.asarray(action_unit) + 1.0) * 0.5 * (high - low)


def env_action(action_unit: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """The networks' action as the env receives it: clipped to [-1, 1], then scaled to [low, high] (float64; the
    env's wrapper casts it to the env's dtype)."""
    return scale_action(np.clip(np.asarray(action_unit, dtype=np.float64), -1.0, 1.0), low, high)


def unscale_action(action: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """[low, high] -> [-1, 1]."""
    return 2.0 * (np.asarray(action) - low) / (high - low) - 1.0


def get_device(enable_cuda: bool = False) -> torch.device:
    if enable_cuda and not torch.cuda.is_available():
        raise RuntimeError("enable_cuda=True but torch.cuda.is_available() is False on this machine")
    return torch.device("cuda" if enable_cuda else "cpu")


def write_atomic(path: str, write: Callable[[IO], Any], binary: bool = False, fsync: bool = False) -> str:
    """Write a file whole or not at all: `write(f)` into a temporary file (named per process, so that processes
    writing the same path do not share it), optionally flushed to disk (fsync: a power loss after the rename cannot
    leave an empty file), then renamed over `path`. A failure (a full disk, a second Ctrl-C) leaves the previous
    file and no stray temporary one."""
    tmp = f"{path}.tmp{os.getpid()}"
    try:
        with open(tmp, "wb") if binary else open(tmp, "w", newline="") as f:
            write(f)
            if fsync:
                f.flush()
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
    return path


def write_text_atomic(path: str, text: str) -> str:
    """write_atomic of a text file."""
    return write_atomic(path, lambda f: f.write(text))
