"""JSON-lines logs of numbered steps (one JSON record with an integer ``"step"`` a line, e.g. a
training run's ``metrics.jsonl``) that survive a kill -9: a torn last line (a write cut short)
is dropped with a warning, any other unparsable line is a :class:`MetricsError` naming file and
line, and trimming to a step replaces the file atomically (:func:`atomic_write`).
"""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path
from typing import Any

from mvsgeom.io import atomic_write

__all__ = ["MetricsError", "read_metrics", "keep_metrics"]


class MetricsError(ValueError):
    """A line of a step log that is not a JSON record (names the file and the line)."""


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
                warnings.warn(
                    f"{path} line {i + 1}: a torn last line (an interrupted write), dropped"
                )
                continue
            raise MetricsError(
                f"{path} line {i + 1}: not a metrics record ({e}); repair or delete that line"
            ) from None
        out.append((record, line))
    return out


def read_metrics(path: str | os.PathLike) -> list[dict[str, Any]]:
    """The records of a step log (none if the file does not exist).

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
