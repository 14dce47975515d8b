"""Weights shipped inside the package, loadable by name (``--checkpoint tiny-synthetic``).

| name             | what                                                                  |
|------------------|-----------------------------------------------------------------------|
| ``tiny-synthetic`` | ``ATVSNetConfig.tiny()`` trained, stage 1 (two views), on synthetic scenes on a CPU; see ``docs/training.md`` |

Example:
    >>> "tiny-synthetic" in available()
    True
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

__all__ = ["available", "path", "load_pretrained"]

_HERE = Path(__file__).resolve().parent


def available() -> list[str]:
    """Names of the shipped weights (``<name>.pt`` files next to this module)."""
    return sorted(p.stem for p in _HERE.glob("*.pt"))


def path(name: str) -> Path:
    """The file of shipped weights ``name``.

    Raises:
        ValueError: no shipped weights of that name (the message lists the available ones).
    """
    p = _HERE / f"{name}.pt"
    if not p.is_file():
        raise ValueError(f"no shipped weights named {name!r}; available: {available()}")
    return p


def load_pretrained(name: str = "tiny-synthetic", *, map_location: Any = "cpu"):
    """The shipped model ``name``, in eval mode, on the CPU (or ``map_location``).

    Returns:
        ``atvsnet.ATVSNet`` with the stored config (``model.config``).

    Example:
        >>> model = load_pretrained("tiny-synthetic")
        >>> model.config.crm_channels
        4
    """
    from atvsnet.checkpoint import load_model

    return load_model(path(name), map_location=map_location)[0]
