"""The run folder of ``atvsnet train``: one run at a time, files that survive a kill -9.

The lock, the stale temporaries, ``metrics.jsonl`` and ``options.json`` are described in
``docs/training.md`` ("The run folder").
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import socket
import warnings
from pathlib import Path
from typing import Any

from mvsgeom.io import atomic_write, remove_stale_temporaries

LOCK = ".lock"

__all__ = ["LOCK", "RunLockedError", "MetricsError", "RunLock", "lock_run", "remove_stale_temporaries",
           "read_metrics", "keep_metrics", "write_json"]


class RunLockedError(RuntimeError):
    """Another process holds the run folder (the message names its pid and host)."""


class MetricsError(ValueError):
    """A ``metrics.jsonl`` line that is not a JSON record (names the file and the line)."""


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
        >>> d = tempfile.mkdtemp()
        >>> with lock_run(d):
        ...     try:
        ...         lock_run(d)
        ...     except RunLockedError as e:
        ...         print(f"pid {os.getpid()}" in str(e))
        True
        >>> sorted(os.listdir(d))  # released: the lock file is gone
        []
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
            try:
                holder = path.read_text().strip() or "an unknown process"
            except OSError:
                holder = "an unknown process"
            raise RunLockedError(f"--out {folder} is in use by {holder} (lock {path}); wait for it or pick "
                                 "another --out") from None
        try:  # the file we locked may have been unlinked by a releasing holder meanwhile: retry
            if os.fstat(fd).st_ino == os.stat(path).st_ino:
                break
        except FileNotFoundError:
            pass
        os.close(fd)
    os.ftruncate(fd, 0)
    os.write(fd, f"pid {os.getpid()} on host {socket.gethostname()}\n".encode())
    return RunLock(folder, fd)


def _parse(path: Path, text: str) -> list[tuple[dict[str, Any], str]]:
    """``(record, line)`` per non-empty line; a torn last line is dropped with a warning."""
    lines, out = text.splitlines(), []
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
            if not isinstance(record, dict) or not isinstance(record.get("step"), int):
                raise ValueError("not a record with an integer 'step'")
        except ValueError as e:
            if i == len(lines) - 1 and not text.endswith("\n"):
                warnings.warn(f"{path} line {i + 1}: a torn last line (an interrupted write), dropped")
                continue
            raise MetricsError(f"{path} line {i + 1}: not a metrics record ({e}); repair or delete that "
                               "line") from None
        out.append((record, line))
    return out


def read_metrics(path: str | os.PathLike) -> list[dict[str, Any]]:
    """The records of a ``metrics.jsonl`` (none if it does not exist); a torn last line is
    dropped with a warning, any other unparsable line is a :class:`MetricsError`.

    Example:
        >>> import tempfile, warnings
        >>> p = Path(tempfile.mkdtemp()) / "metrics.jsonl"
        >>> _ = p.write_text('{"step": 1, "loss": 0.5}\\n{"step": 2, "lo')
        >>> with warnings.catch_warnings(record=True):
        ...     [r["step"] for r in read_metrics(p)]
        [1]
    """
    path = Path(path)
    return [r for r, _ in _parse(path, path.read_text())] if path.exists() else []


def keep_metrics(path: str | os.PathLike, step: int) -> int:
    """Keep the lines of steps ``<= step``, replacing the file atomically and only if a line
    must go; returns the lines kept.

    Example:
        >>> import tempfile
        >>> p = Path(tempfile.mkdtemp()) / "metrics.jsonl"
        >>> _ = p.write_text("".join(f'{{"step": {s}}}\\n' for s in (1, 2, 3)))
        >>> keep_metrics(p, 2), p.read_text().splitlines()
        (2, ['{"step": 1}', '{"step": 2}'])
    """
    path = Path(path)
    if not path.exists():
        return 0
    text = path.read_text()
    keep = "".join(line + "\n" for r, line in _parse(path, text) if r["step"] <= step)
    if keep != text:
        with atomic_write(path) as f:
            f.write(keep.encode())
    return keep.count("\n")


def write_json(obj: Any, path: str | os.PathLike) -> Path:
    """``obj`` as indented JSON to ``path``, atomically (objects JSON lacks become ``str``)."""
    with atomic_write(path) as f:
        f.write((json.dumps(obj, indent=2, default=str) + "\n").encode())
    return Path(path)
