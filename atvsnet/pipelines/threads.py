"""Torch thread defaults that never oversubscribe the cores: the cores a process may run on
(``os.sched_getaffinity``) divided by its sibling workers (``PYTEST_XDIST_WORKER_COUNT``,
``LOCAL_WORLD_SIZE``), at least one; ``--threads`` or a set ``OMP_NUM_THREADS`` overrides it.

Example:
    >>> default_threads(cores=8, env={"PYTEST_XDIST_WORKER_COUNT": "2"})
    4
    >>> default_threads(cores=8, env={"OMP_NUM_THREADS": "3", "LOCAL_WORLD_SIZE": "2"})
    3
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Mapping

import torch

__all__ = ["available_cores", "default_threads", "set_threads"]


def available_cores() -> int:
    """Cores this process may run on (its CPU affinity; ``os.cpu_count()`` where unknown)."""
    with contextlib.suppress(AttributeError, OSError):  # not Linux
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def _count(env: Mapping[str, str], var: str) -> int:
    try:
        return int(env.get(var, "1"))
    except ValueError:
        raise ValueError(f"{var}: expected a positive integer, got {env[var]!r}") from None


def default_threads(*, cores: int | None = None, env: Mapping[str, str] | None = None) -> int:
    """``OMP_NUM_THREADS`` if set, else ``cores // workers``, at least 1 (see the module docstring)."""
    env = os.environ if env is None else env
    if env.get("OMP_NUM_THREADS", "").strip():
        return max(1, _count(env, "OMP_NUM_THREADS"))
    workers = max(1, _count(env, "PYTEST_XDIST_WORKER_COUNT"), _count(env, "LOCAL_WORLD_SIZE"))
    return max(1, (available_cores() if cores is None else cores) // workers)


def set_threads(threads: int | None = None) -> int:
    """Set torch's intra-op threads to ``threads`` (default: :func:`default_threads`); returns it."""
    if threads is not None and (not isinstance(threads, int) or threads < 1):
        raise ValueError(f"threads: expected a positive int or None, got {threads!r}")
    n = default_threads() if threads is None else threads
    torch.set_num_threads(n)
    return n
