"""The run folder of ``atvsnet train``: one run at a time (``docs/training.md``, "The run folder")."""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import socket
import stat
from pathlib import Path
from typing import Any

from mvsgeom.io import atomic_write

LOCK = ".lock"

__all__ = ["LOCK", "RunLockedError", "RunFolderError", "RunLock", "lock_run", "write_json"]


class RunLockedError(RuntimeError):
    """Another process holds the run folder (the message names its pid and host)."""


class RunFolderError(ValueError):
    """Something other than a plain lock file sits at ``OUT/.lock`` (a symlink, a folder, a hard link)."""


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

    The lock file is opened without following a symlink (``O_NOFOLLOW``) and must be a plain file
    with one link: a symlink, a hard link, a folder or anything else at ``folder/.lock`` is a
    :class:`RunFolderError` naming it, and nothing is written through it.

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
        fd = _open_lock(path)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = "an unknown process"
            with contextlib.suppress(OSError):
                holder = os.pread(fd, 200, 0).decode(errors="replace").strip() or holder
            os.close(fd)
            raise RunLockedError(
                f"--out {folder} is in use by {holder} (lock {path}); wait for it or pick "
                "another --out"
            ) from None
        with contextlib.suppress(
            FileNotFoundError
        ):  # a releasing holder may have unlinked it: retry
            if os.fstat(fd).st_ino == os.lstat(path).st_ino:
                break
        os.close(fd)
    os.ftruncate(fd, 0)
    os.write(fd, f"pid {os.getpid()} on host {socket.gethostname()}\n".encode())
    return RunLock(folder, fd)


def _open_lock(path: Path) -> int:
    """A descriptor of the lock file ``path`` (created if missing), refusing anything but a plain file."""
    flags = os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags, 0o644)
    except OSError as e:
        if path.is_symlink():
            raise RunFolderError(
                f"--out {path.parent}: {path} is a symlink (to {os.readlink(path)}); the run lock "
                "is never written through a link: remove it"
            ) from None
        if path.is_dir():
            raise RunFolderError(
                f"--out {path.parent}: {path} is a folder, not the run's lock file: remove it "
                "or pick another --out"
            ) from None
        raise RunFolderError(
            f"--out {path.parent}: cannot open the lock file {path} ({e.strerror})"
        ) from None
    st = os.fstat(fd)
    problem = (
        "is not a plain file"
        if not stat.S_ISREG(st.st_mode)
        else f"has {st.st_nlink} hard links (a lock file has one)"
        if st.st_nlink != 1
        else None
    )
    if problem:
        os.close(fd)
        raise RunFolderError(
            f"--out {path.parent}: {path} {problem}; the run lock is never written through "
            "it: remove it or pick another --out"
        )
    return fd


def write_json(obj: Any, path: str | os.PathLike, *, default: Any = str) -> Path:
    """``obj`` as indented JSON to ``path``, atomically (objects JSON lacks become
    ``default(obj)``, ``str`` unless told): every JSON output of the commands goes through here."""
    with atomic_write(path) as f:
        f.write((json.dumps(obj, indent=2, default=default) + "\n").encode())
    return Path(path)
