"""The paper's nine MuJoCo tasks on Gymnasium's v5 versions, plus Pendulum-v1 for fast tests.

The paper used gym's -v3 (Humanoid, Ant, HalfCheetah, Walker2d, Hopper, Swimmer) and -v2 (InvertedDoublePendulum,
Pusher, Reacher) tasks on mujoco-py. v5 runs on the maintained `mujoco` bindings; its differences (Humanoid 348-d and
Ant 105-d observations with contact forces, healthy reward only while healthy, ...) are listed in docs/environments.md.
"""
from __future__ import annotations

import sys
import warnings
from typing import Any

import gymnasium as gym

GYM_TASKS: dict[str, str] = {
    "gym_humanoid": "Humanoid-v5",
    "gym_ant": "Ant-v5",
    "gym_halfcheetah": "HalfCheetah-v5",
    "gym_walker2d": "Walker2d-v5",
    "gym_inverteddoublependulum": "InvertedDoublePendulum-v5",
    "gym_hopper": "Hopper-v5",
    "gym_pusher": "Pusher-v5",
    "gym_reacher": "Reacher-v5",
    "gym_swimmer": "Swimmer-v5",
    "gym_pendulum": "Pendulum-v1",
}


def _route_mujoco_warnings() -> None:
    """MuJoCo's default warning handler appends to MUJOCO_LOG.TXT in the working directory; send its warnings to
    Python's warnings instead, so that training writes nothing outside the results folder."""
    try:
        import mujoco
    except ImportError:  # Pendulum needs no MuJoCo
        return
    if mujoco.get_mju_user_warning() is None:
        mujoco.set_mju_user_warning(_warn_from_mujoco)


def _warn_from_mujoco(message: str) -> None:
    """MuJoCo's C warning callback. An exception must not leave it: under `-W error` (or a filter that turns
    RuntimeWarning into an error) warnings.warn raises, and an exception crossing the C callback aborts the whole
    process (HalfCheetah-v5 warns on every construction). The message then goes to stderr instead."""
    try:
        warnings.warn(f"MuJoCo: {message}", RuntimeWarning, stacklevel=2)
    except Exception:  # noqa: BLE001 - whatever a warnings filter raises
        sys.stderr.write(f"MuJoCo warning (not raised: it cannot pass MuJoCo's C callback): {message}\n")


def make_gym_env(gym_id: str, max_episode_steps: int | None = None, render_mode: str | None = None,
                 **env_kwargs: Any) -> gym.Env:
    """gym.make with the task's own TimeLimit (or max_episode_steps); env_kwargs go to the task constructor."""
    _route_mujoco_warnings()
    return gym.make(gym_id, max_episode_steps=max_episode_steps, render_mode=render_mode, **env_kwargs)
