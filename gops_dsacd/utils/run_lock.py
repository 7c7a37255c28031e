"""One process per results folder: an flock on <folder>/.training.lock while a process trains in it."""
from __future__ import annotations

import os
from typing import Any

from gops_dsacd.utils.config import ConfigError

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
