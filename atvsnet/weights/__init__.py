"""Weights shipped inside the package, loadable by name (``--checkpoint tiny-synthetic``).

A data-only package: it lists and finds the files, ``atvsnet.checkpoint.load_pretrained`` loads
them. ``tiny-synthetic``: ``ATVSNetConfig.tiny()`` trained on synthetic scenes (``docs/training.md``).

Example:
    >>> "tiny-synthetic" in available() and path("tiny-synthetic").name
    'tiny-synthetic.pt'
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["available", "path"]

_HERE = Path(__file__).resolve().parent


def available() -> list[str]:
    """Names of the shipped weights (``<name>.pt`` files next to this module).

    Example:
        >>> all(path(n).is_file() for n in available())
        True
    """
    return sorted(p.stem for p in _HERE.glob("*.pt"))


def path(name: str) -> Path:
    """The file of shipped weights ``name``; ValueError listing the available ones if none."""
    p = _HERE / f"{name}.pt"
    if not p.is_file():
        raise ValueError(f"no shipped weights named {name!r}; available: {available()}")
    return p
