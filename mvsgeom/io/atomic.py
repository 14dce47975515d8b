"""Atomic file writes: a reader (or a crash) never sees half a file.

The data go to a temporary file in the target's folder, are flushed and fsync'ed, then moved
over the target with ``os.replace`` (atomic on POSIX and Windows), and the folder is fsync'ed
so the rename itself survives a power cut. If anything fails, the temporary file is removed
and the previous version of the target stays as it was.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

__all__ = ["atomic_write", "remove_stale_temporaries"]


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike) -> Iterator[BinaryIO]:
    """Open ``path`` for writing (binary) so that it is replaced atomically on success.

    Args:
        path: destination file; its folder is created if needed.

    Yields:
        A binary file object; write to it inside the ``with`` block.

    Example:
        >>> import tempfile, os
        >>> target = os.path.join(tempfile.mkdtemp(), "out.bin")
        >>> with atomic_write(target) as f:
        ...     _ = f.write(b"all or nothing")
        >>> open(target, "rb").read(), sorted(os.listdir(os.path.dirname(target)))
        (b'all or nothing', ['out.bin'])
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the file the usual mode
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    try:  # make the rename itself durable
        dir_fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
    except OSError:  # some file systems cannot fsync a folder
        pass


def remove_stale_temporaries(folder: str | os.PathLike, names: tuple[str, ...]) -> list[Path]:
    """Delete the temporaries ``.NAME.*.tmp`` that :func:`atomic_write` of ``NAME`` left in
    ``folder`` when its process was killed; returns them. Call it only when no writer of those
    names is alive (e.g. with the folder locked).

    Example:
        >>> import tempfile
        >>> d = Path(tempfile.mkdtemp())
        >>> _ = (d / ".a.bin.x1y2.tmp").write_bytes(b"half"), (d / "a.bin").write_bytes(b"whole")
        >>> [p.name for p in remove_stale_temporaries(d, ("a.bin",))], sorted(os.listdir(d))
        (['.a.bin.x1y2.tmp'], ['a.bin'])
    """
    stale = [p for name in names for p in Path(folder).glob(f".{name}.*.tmp") if p.is_file()]
    for p in stale:
        p.unlink()
    return stale
