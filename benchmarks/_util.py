"""Shared helpers for the benchmarks: interleaved timing and peak-memory measurement.

Machines are shared and noisy, so every benchmark times its candidates interleaved, round
by round, and reports medians and ratios measured in the same run, never a lone time.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Callable


def interleaved_times(
    fns: dict[str, Callable[[], object]], *, rounds: int = 7, warmup: int = 1
) -> dict[str, list[float]]:
    """Seconds of every call of each function, timed round-robin after ``warmup`` rounds."""
    for _ in range(warmup):
        for f in fns.values():
            f()
    times: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(rounds):
        for k, f in fns.items():
            t0 = time.perf_counter()
            f()
            times[k].append(time.perf_counter() - t0)
    return times


def interleaved(
    fns: dict[str, Callable[[], object]], *, rounds: int = 7, warmup: int = 1
) -> dict[str, float]:
    """Median seconds per call of each function, timed round-robin."""
    times = interleaved_times(fns, rounds=rounds, warmup=warmup)
    return {k: statistics.median(v) for k, v in times.items()}


def _rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def _peak_rss_bytes() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
    raise RuntimeError("VmHWM not found")


def peak_extra_bytes(fn: Callable[[], object]) -> int:
    """Peak resident memory added while ``fn`` runs (Linux: resets VmHWM via clear_refs).

    Large tensors are mmapped by the allocator and returned on free, so resident memory
    tracks the live tensors closely. What ``fn`` returns is kept alive until the end.
    """
    base = _rss_bytes()
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")  # reset the peak-RSS counter
    out = fn()
    peak = _peak_rss_bytes()
    del out
    return peak - base


def run_isolated(module: str, func: str, *args: str) -> dict:
    """Run ``module.func(*args)`` in a fresh interpreter and return the JSON it prints."""
    code = (
        f"import json, sys; sys.path.insert(0, {os.path.dirname(__file__)!r}); "
        f"import {module} as m; print(json.dumps(m.{func}(*{args!r})))"
    )
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])
