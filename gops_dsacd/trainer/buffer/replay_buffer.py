"""Uniform replay buffer over preallocated arrays (a ring: the oldest transitions are overwritten)."""
from __future__ import annotations

import os
import warnings
from typing import Any

import numpy as np
import torch

from gops_dsacd.utils.config import check_mirror_signs

FIELDS = ("obs", "act", "rew", "obs2", "done", "trunc")


class NonFiniteTransitionError(ValueError):
    """add_batch refused a transition holding NaN or inf: stored, it would poison every batch that samples it and
    every checkpoint from then on (a resume would diverge again where it was drawn)."""


def available_memory_bytes() -> int | None:
    """MemAvailable (free memory plus the page cache the kernel can reclaim); free pages where it is not known."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


class ReplayBuffer:
    """Transitions (obs, act, rew, obs2, done=terminated, trunc=truncated) in float32 arrays.

    `done` is the only flag the TD target uses; `trunc` is kept so that tools can tell a time-limit cut apart.

    Mirror augmentation (buffer_mirror_obs_signs / buffer_mirror_act_signs, off by default): for an env whose
    dynamics and reward are symmetric under flipping the signs of some observation and action entries (the
    static-obstacle road: lateral error, heading, lateral speed, yaw rate, the obstacle's lateral position and
    heading; steering), each sampled transition is mirrored with probability 1/2 (obs, act, obs2 times the
    signs; reward and flags unchanged). The critics then see both sides of the symmetry equally often. Not the
    paper's method.
    """

    def __init__(self, obsv_dim: int, action_dim: int, buffer_max_size: int = 1_000_000, seed: int = 0,
                 buffer_mirror_obs_signs: list[int] | None = None,
                 buffer_mirror_act_signs: list[int] | None = None, **_other_keys: Any):
        self.mirror = check_mirror_signs(buffer_mirror_obs_signs, buffer_mirror_act_signs, obsv_dim, action_dim)
        self.max_size = int(buffer_max_size)
        shapes = {"obs": (obsv_dim,), "act": (action_dim,), "rew": (), "obs2": (obsv_dim,), "done": (), "trunc": ()}
        need = sum(4 * self.max_size * int(np.prod(s)) for s in shapes.values())
        free = available_memory_bytes()
        if free is not None and need > free:
            warnings.warn(f"replay buffer of buffer_max_size={self.max_size} needs {need / 2**30:.1f} GiB but only "
                          f"{free / 2**30:.1f} GiB of memory is free; lower buffer_max_size", ResourceWarning)
        self.nbytes = need
        # np.empty commits memory only as it is written, so a large unused buffer costs nothing yet
        self.data = {k: np.empty((self.max_size,) + s, dtype=np.float32) for k, s in shapes.items()}
        self.ptr = 0
        self.size = 0
        self.rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        return self.size

    def add_batch(self, batch: dict[str, np.ndarray]) -> None:
        missing = [k for k in FIELDS if k not in batch]
        if missing:
            raise KeyError(f"add_batch: the batch has no {', '.join(map(repr, missing))}; a batch holds "
                           f"{', '.join(FIELDS)}")
        n = len(batch["obs"])
        for k in FIELDS:  # numpy would broadcast a [n, 1] or length-1 field into every row or column silently
            want = (n,) + self.data[k].shape[1:]
            if np.shape(batch[k]) != want:
                raise ValueError(f"add_batch: field {k!r} has shape {np.shape(batch[k])}; allowed: {want} "
                                 f"(n = {n} rows, as 'obs' has)")
        for k in FIELDS:
            values = np.asarray(batch[k])
            if values.dtype.kind == "f" and not np.isfinite(values).all():
                row = int(np.argwhere(~np.isfinite(values))[0][0])
                raise NonFiniteTransitionError(f"field {k!r} holds a non-finite value in row {row} of the batch "
                                               f"({np.ravel(values[row])[:4].tolist()}); nothing of it was stored")
        if n > self.max_size:  # keep only the newest ones
            batch = {k: v[-self.max_size:] for k, v in batch.items()}
            n = self.max_size
        idx = (self.ptr + np.arange(n)) % self.max_size
        for k in FIELDS:
            self.data[k][idx] = batch[k]
        self.ptr = int((self.ptr + n) % self.max_size)
        self.size = min(self.size + n, self.max_size)

    def sample_batch(self, batch_size: int, device: torch.device | str = "cpu") -> dict[str, torch.Tensor]:
        if self.size == 0:
            raise RuntimeError("sample_batch on an empty replay buffer")
        idx = self.rng.integers(0, self.size, size=batch_size)
        batch = {k: self.data[k][idx] for k in ("obs", "act", "rew", "obs2", "done")}  # fancy indexing: copies
        if self.mirror is not None:
            flip = self.rng.random(batch_size) < 0.5
            obs_signs, act_signs = self.mirror
            for k, signs in (("obs", obs_signs), ("act", act_signs), ("obs2", obs_signs)):
                batch[k][flip] *= signs
        return {k: torch.from_numpy(v).to(device) for k, v in batch.items()}

    # ---- checkpointing: only the filled part is written ----
    def state_dict(self) -> dict[str, Any]:
        """The filled rows as tensors that share the buffer's memory: torch.save writes them without a copy (numpy
        copies, pickled, took about 7 times the buffer in extra memory per checkpoint: 19 GB for a full Humanoid
        buffer of 1 M). A view, so save it before the buffer is written again."""
        return {"ptr": self.ptr, "size": self.size, "rng": self.rng.bit_generator.state,
                "data": {k: torch.from_numpy(v[: self.size]) for k, v in self.data.items()}}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """The saved rows in their slots (same capacity: an uninterrupted run samples the same slots). Into a buffer
        of another capacity (buffer_max_size changed on resume) the rows go oldest first and writing goes on after
        them: a full, wrapped buffer's oldest row sits at its ptr, and keeping that ptr in a larger buffer would
        overwrite kept rows while sampling slots never written."""
        missing = [k for k in FIELDS if k not in state["data"]]
        if missing:
            raise ValueError(f"checkpointed buffer lacks the fields {missing}; a buffer holds {list(FIELDS)}")
        size, ptr = state["size"], state["ptr"]
        for k in FIELDS:  # numpy would broadcast 1-wide rows into every column of a wider buffer without a word
            expected = (size, *self.data[k].shape[1:])
            if tuple(state["data"][k].shape) != expected:
                raise ValueError(f"checkpointed buffer field {k!r} has shape {tuple(state['data'][k].shape)}, this "
                                 f"buffer takes {expected}: the env's observation or action size differs from the "
                                 "run's")
        if size > self.max_size:
            raise ValueError(f"checkpointed buffer holds {size} transitions, more than buffer_max_size={self.max_size}")
        order = np.arange(size)
        if size < self.max_size:  # this buffer is not full: rows oldest first, the next write at slot size
            if 0 < ptr < size:  # a full buffer of a smaller capacity that had wrapped
                order = (ptr + order) % size
            ptr = size
        for k in FIELDS:
            rows = state["data"][k]  # tensors; numpy arrays in checkpoints written before 2026-12-23
            self.data[k][:size] = (rows.numpy() if isinstance(rows, torch.Tensor) else rows)[order]
        self.ptr, self.size = ptr % self.max_size, size
        self.rng.bit_generator.state = state["rng"]
