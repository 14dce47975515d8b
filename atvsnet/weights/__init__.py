"""Weights shipped inside the package, found by name (``--checkpoint tiny-synthetic``): a data-only
leaf package, ``atvsnet.pipelines.checkpoint.load_pretrained`` loads them (``docs/training.md``); ``DEFAULT``
is used wherever no checkpoint is named.

Example:
    >>> path("tiny-synthetic").name, all(path(n).is_file() for n in available()), DEFAULT in available()
    ('tiny-synthetic.pt', True, True)
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["DEFAULT", "available", "check_name", "path"]
DEFAULT = "small-real"  # the shipped default (docs/training.md, "The shipped weights")
_HERE = Path(__file__).resolve().parent


def available() -> list[str]:
    """Names of the shipped weights (the ``<name>.pt`` files next to this module)."""
    return sorted(p.stem for p in _HERE.glob("*.pt"))


def check_name(name: object) -> str:
    """``name`` if it is a plain name of shipped weights' form (no folder, no ``..``, not absolute);
    ValueError saying to pass a path to ``load_checkpoint`` otherwise.

    Example:
        >>> check_name("../x")
        Traceback (most recent call last):
        ValueError: shipped weights are named by a plain name (available: [...]), got '../x', which is a path: ...
    """
    if not isinstance(name, str):
        raise ValueError(
            f"shipped weights are named by a string, got {type(name).__name__} {name!r}; "
            "load a file with atvsnet.load_checkpoint(path) / load_model(path)"
        )
    if (
        not name
        or name in (".", "..")
        or "/" in name
        or "\\" in name
        or os.sep in name
        or (os.altsep and os.altsep in name)
        or "\0" in name
        or Path(name).is_absolute()
    ):
        raise ValueError(
            f"shipped weights are named by a plain name (available: {available()}), got {name!r}, "
            "which is a path: load a file with atvsnet.load_checkpoint(path) / load_model(path)"
        )
    return name


def path(name: str) -> Path:
    """The file of shipped weights ``name`` (a plain name, :func:`check_name`); ValueError listing
    the available ones if none."""
    p = _HERE / f"{check_name(name)}.pt"
    if not p.is_file():
        raise ValueError(f"no shipped weights named {name!r}; available: {available()}")
    return p
