"""Weights shipped inside the package, found by name (``--checkpoint tiny-synthetic``): a data-only
leaf package, ``atvsnet.checkpoint.load_pretrained`` loads them (``docs/training.md``); ``DEFAULT``
is used wherever no checkpoint is named.

Example:
    >>> path("tiny-synthetic").name, all(path(n).is_file() for n in available()), DEFAULT in available()
    ('tiny-synthetic.pt', True, True)
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["DEFAULT", "available", "path"]
DEFAULT = "small-photo"  # the shipped default (docs/training.md, "The shipped weights")
_HERE = Path(__file__).resolve().parent


def available() -> list[str]:
    """Names of the shipped weights (the ``<name>.pt`` files next to this module)."""
    return sorted(p.stem for p in _HERE.glob("*.pt"))


def path(name: str) -> Path:
    """The file of shipped weights ``name``; ValueError listing the available ones if none."""
    p = _HERE / f"{name}.pt"
    if not p.is_file():
        raise ValueError(f"no shipped weights named {name!r}; available: {available()}")
    return p
