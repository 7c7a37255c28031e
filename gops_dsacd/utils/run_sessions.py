"""sessions.json in a results folder: which code and machine trained each part of a run.

One record per start (a new run, every resume or extension): the iteration it started from, the time, the package
version and git commit, the Python, torch, numpy, gymnasium and MuJoCo versions, the CPU and the device. A run
resumed on another machine or after an update says so; config.json says what was trained, this file with what.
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
from gops_dsacd.utils.config import ConfigError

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


def record_session(folder: str, iteration: int, device: str, changed: dict[str, Any] | None = None) -> str:
    """Append this start's record to folder/sessions.json (an unreadable file is started again). changed: for a
    resume, {key: {"from": value in the run, "to": value now}} of the keys it changes (config.json keeps only the
    latest values: a learning rate changed at iteration 2100 read as if it applied from 0)."""
    path = os.path.join(folder, SESSIONS_FILE)
    sessions: list[dict[str, Any]] = []
    if os.path.isfile(path):
        try:
            with open(path) as f:
                sessions = list(json.load(f))
        except (OSError, ValueError, TypeError):
            sessions = []
    record = session_record(iteration, device)
    if changed is not None:
        record["changed"] = changed
    sessions.append(record)
    return write_text_atomic(path, json.dumps(sessions, indent=2))


LOCK_FILE = ".training.lock"


class FolderInUseError(ConfigError):
    """Another process (or a run of this one) trains in the folder."""


class RunFolderLock:
    """An exclusive lock on a results folder while a process trains in it (flock on folder/.training.lock, which
    holds the holder's pid). Two resumes of one run both trained, wrote their own checkpoints and doubled its
    TensorBoard history. The operating system releases the lock when the process ends, however it ends (a SIGKILL
    leaves no stale lock). Where there is no flock there is no lock: on Windows (no fcntl), and on a filesystem
    that does not support it (Lustre mounted without -o flock, some FUSE or CIFS mounts), which a warning names."""

    def __init__(self, folder: str):
        self.path = os.path.join(folder, LOCK_FILE)
        self._file: Any = None
        try:
            import fcntl
        except ImportError:
            return
        try:
            f = open(self.path, "a+")
        except OSError as exc:  # a read-only folder, a full disk
            raise ConfigError(f"save_folder {folder!r} cannot be written: {exc.strerror or exc} ({self.path}); "
                              "choose a folder you can write") from None
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            holder = f.read().strip() or "unknown"
            f.close()
            raise _in_use(folder, holder) from None
        except OSError as exc:  # ENOSYS, EOPNOTSUPP, ENOLCK: the filesystem has no flock
            f.close()
            import warnings

            warnings.warn(f"{folder!r} cannot be locked ({exc.strerror or exc}): nothing stops a second process from "
                          "training in it at the same time", RuntimeWarning, stacklevel=3)
            return
        f.seek(0)
        f.truncate()
        f.write(f"{os.getpid()}\n")
        f.flush()
        self._file = f

    @staticmethod
    def refuse_if_held(folder: str) -> None:
        """FolderInUseError where another process holds the folder's lock; nothing is created or changed (a new
        run checks this before it says that a folder holds an earlier run)."""
        path = os.path.join(folder, LOCK_FILE)
        try:
            import fcntl

            f = open(path)
        except (ImportError, OSError):  # no lock file, or none to be had
            return
        with f:
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                raise _in_use(folder, f.read().strip() or "unknown") from None
            except OSError:  # a filesystem without flock
                return
            fcntl.flock(f, fcntl.LOCK_UN)

    def release(self) -> None:
        if self._file is not None:
            self._file.close()  # closing the file releases the flock
            self._file = None


def _in_use(folder: str, holder: str) -> FolderInUseError:
    who = ("this process itself (a run of it that has not ended, or a failed one whose traceback is still alive)"
           if holder == str(os.getpid()) else f"another process (pid {holder})")
    return FolderInUseError(f"{folder!r} is being trained by {who}; allowed: one process per results folder: wait "
                            "for it to end or stop it, or give this run another save_folder")
