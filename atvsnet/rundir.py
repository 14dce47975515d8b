"""The run folder of ``atvsnet train``: one run at a time (``docs/training.md``, "The run folder")."""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import socket
from pathlib import Path
from typing import Any

from mvsgeom.io import atomic_write

LOCK = ".lock"

__all__ = ["LOCK", "RunLockedError", "RunLock", "lock_run", "write_json"]


class RunLockedError(RuntimeError):
    """Another process holds the run folder (the message names its pid and host)."""


class RunLock(contextlib.AbstractContextManager):
    """An exclusive lock on a run folder; a context manager. See :func:`lock_run`."""

    def __init__(self, folder: Path, fd: int):
        self.folder, self.path, self._fd = folder, folder / LOCK, fd

    def release(self) -> None:
        """Remove the lock file and release the lock (idempotent)."""
        if self._fd is not None:
            Path(self.path).unlink(missing_ok=True)
            os.close(self._fd)  # closing the descriptor releases the flock
            self._fd = None

    def __exit__(self, *exc) -> None:
        self.release()


def lock_run(folder: str | os.PathLike) -> RunLock:
    """Lock ``folder`` (created if needed) for this process with an exclusive ``flock`` on
    ``folder/.lock``; :class:`RunLockedError` naming the holder if another process has it.

    Example:
        >>> import tempfile
        >>> with lock_run(d := tempfile.mkdtemp()):
        ...     try:
        ...         lock_run(d)
        ...     except RunLockedError as e:
        ...         print(f"pid {os.getpid()}" in str(e))
        True
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / LOCK
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            holder = "an unknown process"
            with contextlib.suppress(OSError):
                holder = path.read_text().strip() or holder
            raise RunLockedError(f"--out {folder} is in use by {holder} (lock {path}); wait for it or pick "
                                 "another --out") from None
        with contextlib.suppress(FileNotFoundError):  # a releasing holder may have unlinked it: retry
            if os.fstat(fd).st_ino == os.stat(path).st_ino:
                break
        os.close(fd)
    os.ftruncate(fd, 0)
    os.write(fd, f"pid {os.getpid()} on host {socket.gethostname()}\n".encode())
    return RunLock(folder, fd)


def write_json(obj: Any, path: str | os.PathLike) -> Path:
    """``obj`` as indented JSON to ``path``, atomically (objects JSON lacks become ``str``)."""
    with atomic_write(path) as f:
        f.write((json.dumps(obj, indent=2, default=str) + "\n").encode())
    return Path(path)
