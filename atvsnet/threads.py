"""Torch thread defaults that never oversubscribe the cores.

Rule: a process uses the cores it may run on (``os.sched_getaffinity``) divided by the
number of its sibling workers (pytest-xdist workers, ``PYTEST_XDIST_WORKER_COUNT``; DDP ranks
on the node, ``LOCAL_WORLD_SIZE``), at least one. An explicit count (``--threads``) overrides
it, and so does an ``OMP_NUM_THREADS`` the user set.

Example:
    >>> default_threads(cores=8, env={"PYTEST_XDIST_WORKER_COUNT": "2"})
    4
    >>> default_threads(cores=2, env={"LOCAL_WORLD_SIZE": "4"})
    1
    >>> default_threads(cores=8, env={"OMP_NUM_THREADS": "3", "LOCAL_WORLD_SIZE": "2"})
    3
"""

from __future__ import annotations

import os
from collections.abc import Mapping

import torch

__all__ = ["available_cores", "default_threads", "set_threads"]

_WORKER_VARS = ("PYTEST_XDIST_WORKER_COUNT", "LOCAL_WORLD_SIZE")


def available_cores() -> int:
    """Cores this process may run on (its CPU affinity; ``os.cpu_count()`` where unknown)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        return os.cpu_count() or 1


def _workers(env: Mapping[str, str]) -> int:
    n = 1
    for var in _WORKER_VARS:
        try:
            n = max(n, int(env.get(var, "1")))
        except ValueError:
            raise ValueError(f"{var}: expected a positive integer, got {env[var]!r}") from None
    return n


def default_threads(*, cores: int | None = None, env: Mapping[str, str] | None = None) -> int:
    """``OMP_NUM_THREADS`` if set, else ``cores // workers``, at least 1 (see the module docstring)."""
    env = os.environ if env is None else env
    if env.get("OMP_NUM_THREADS", "").strip():
        try:
            return max(1, int(env["OMP_NUM_THREADS"]))
        except ValueError:
            raise ValueError(f"OMP_NUM_THREADS: expected a positive integer, got {env['OMP_NUM_THREADS']!r}") from None
    cores = available_cores() if cores is None else cores
    return max(1, cores // _workers(env))


def set_threads(threads: int | None = None) -> int:
    """Set torch's intra-op threads to ``threads`` (default: :func:`default_threads`); returns it."""
    if threads is not None and (not isinstance(threads, int) or threads < 1):
        raise ValueError(f"threads: expected a positive int or None, got {threads!r}")
    n = default_threads() if threads is None else threads
    torch.set_num_threads(n)
    return n
