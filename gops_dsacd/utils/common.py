"""Small pieces shared by every algorithm and trainer: seeding, Polyak averaging, action scaling, devices."""
from __future__ import annotations

import random
from typing import Iterable

import numpy as np
import torch
from torch import nn


def set_seed(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


@torch.no_grad()
def polyak_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """target <- (1 - tau) target + tau source, parameters only (buffers are copied)."""
    t_params, s_params = list(target.parameters()), list(source.parameters())
    torch._foreach_lerp_(t_params, s_params, tau)
    for tb, sb in zip(target.buffers(), source.buffers()):
        tb.copy_(sb)


def set_requires_grad(params: Iterable[nn.Parameter], flag: bool) -> None:
    for p in params:
        p.requires_grad_(flag)


def scale_action(action_unit: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """[-1, 1] -> [low, high] (the networks always act in [-1, 1])."""
    return low + (np.asarray(action_unit) + 1.0) * 0.5 * (high - low)


def unscale_action(action: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """[low, high] -> [-1, 1]."""
    return 2.0 * (np.asarray(action) - low) / (high - low) - 1.0


def get_device(enable_cuda: bool = False) -> torch.device:
    if enable_cuda and not torch.cuda.is_available():
        raise RuntimeError("enable_cuda=True but torch.cuda.is_available() is False on this machine")
    return torch.device("cuda" if enable_cuda else "cpu")
