"""sessions.json in a results folder: which code and machine trained each part of a run.

One record per start (a new run, every resume or extension): the iteration it started from, the time, the package
version and git commit, the Python, torch, numpy, gymnasium and MuJoCo versions, the CPU and the device. A run
resumed on another machine or after an update says so; config.json says what was trained, this file with what.
A new run started from an example_train script also records the script's own dict (`script_kwargs`), so that a
later --resume can name the script's values edited since (a resume reads config.json, not the script).
"""
from __future__ import annotations

import datetime
import functools
import importlib.metadata
import json
import os
import platform
import subprocess
from typing import Any

from gops_dsacd.utils.common import write_text_atomic

SESSIONS_FILE = "sessions.json"


@functools.lru_cache(maxsize=1)  # once per process: the tests start hundreds of runs
def git_commit() -> str | None:
    """The commit of the checkout this package runs from, "+dirty" where it has uncommitted changes; None for an
    installed package or without git."""
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    try:
        top = subprocess.run(["git", "-C", root, "rev-parse", "--show-toplevel"], capture_output=True, text=True,
                             timeout=5)
        # a package installed into site-packages under some other repository (a project's .venv) is not that
        # repository's code: only a checkout whose top level holds this package counts
        if top.returncode != 0 or os.path.realpath(top.stdout.strip()) != os.path.realpath(root):
            return None
        head = subprocess.run(["git", "-C", root, "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5)
        if head.returncode != 0:
            return None
        status = subprocess.run(["git", "-C", root, "status", "--porcelain", "--untracked-files=no"],
                                capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    return head.stdout.strip() + ("+dirty" if status.stdout.strip() else "")


def _version(distribution: str) -> str | None:
    """The installed version, from the package metadata: nothing is imported at a run's start for it."""
    try:
        return importlib.metadata.version(distribution)
    except importlib.metadata.PackageNotFoundError:
        return None


def session_record(iteration: int, device: str) -> dict[str, Any]:
    from gops_dsacd import __version__
    from gops_dsacd.utils.machine import cpu_name

    return {"started": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "from_iteration": int(iteration), "gops_dsacd": __version__, "git_commit": git_commit(),
            "python": platform.python_version(), "torch": _version("torch"), "numpy": _version("numpy"),
            "gymnasium": _version("gymnasium"), "mujoco": _version("mujoco"), "cpu": cpu_name(),
            "cores": os.cpu_count(), "device": str(device)}


def _sessions(folder: str) -> list[dict[str, Any]]:
    """The records of folder/sessions.json; none where it is missing or unreadable."""
    path = os.path.join(folder, SESSIONS_FILE)
    if not os.path.isfile(path):
        return []
    try:
        with open(path) as f:
            return [r for r in json.load(f) if isinstance(r, dict)]
    except (OSError, ValueError, TypeError):
        return []


def record_session(folder: str, iteration: int, device: str, changed: dict[str, Any] | None = None) -> str:
    """Append this start's record to folder/sessions.json (an unreadable file is started again). changed: for a
    resume, {key: {"from": value in the run, "to": value now}} of the keys it changes (config.json keeps only the
    latest values: a learning rate changed at iteration 2100 read as if it applied from 0)."""
    path = os.path.join(folder, SESSIONS_FILE)
    sessions = _sessions(folder)
    record = session_record(iteration, device)
    if changed is not None:
        record["changed"] = changed
    sessions.append(record)
    return write_text_atomic(path, json.dumps(sessions, indent=2))


def record_script_kwargs(folder: str, script: dict[str, Any]) -> None:
    """Add the example_train script's own dict to this start's record (the last one; train.main calls it for a
    new run only), so that a later --resume can tell which of the script's values were edited since the run
    started (it runs on the run's config.json, not the script). A file that cannot be written costs only that note."""
    sessions = _sessions(folder)
    if not sessions:
        return
    sessions[-1]["script_kwargs"] = json.loads(json.dumps(script, default=str))
    sessions[-1]["script"] = running_script()
    try:
        write_text_atomic(os.path.join(folder, SESSIONS_FILE), json.dumps(sessions, indent=2))
    except OSError:
        pass


def running_script() -> str | None:
    """The absolute path of the script this process runs (__main__'s file), or None (an interactive session)."""
    import sys

    path = getattr(sys.modules.get("__main__"), "__file__", None)
    return os.path.abspath(path) if isinstance(path, str) else None


def recorded_script_kwargs(folder: str) -> dict[str, Any] | None:
    """The script dict the run started from (the first record that holds one: record_script_kwargs), or None;
    None too where another script than the one running now started it (its dict is not an earlier version of
    this one: the stock SAC script resuming a plugin algorithm's run named every key as edited)."""
    for record in _sessions(folder):
        if isinstance(record.get("script_kwargs"), dict):
            started_by = record.get("script")
            if started_by is not None and started_by != running_script():
                return None
            return record["script_kwargs"]
    return None
