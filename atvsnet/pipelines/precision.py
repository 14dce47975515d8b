"""Numeric precision of the network: ``auto``, ``fp32``, ``bf16``, ``fp16`` (CUDA only).

``auto``: bfloat16 autocast where the hardware has bfloat16 matrix units (a CPU with AMX-BF16;
a CUDA GPU, float16 where it lacks bfloat16), else float32 (AVX512-BF16 alone does not count: on
an AMD EPYC with it bf16 training ran only 1.2x faster and gave sporadic non-finite gradients and
runs that did not repeat bit for bit; ``bf16`` still forces it); mvsgeom's geometry,
the soft-argmax, softmaxes, losses and metrics stay float32.

Example:
    >>> import torch
    >>> with autocast("fp32", "cpu"):
    ...     y = torch.nn.Linear(4, 4)(torch.rand(2, 4))
    >>> y.dtype, resolve("bf16", "cpu"), resolve("fp32", "cpu"), describe("bf16", "cpu")
    (torch.float32, torch.bfloat16, None, 'bf16')
"""

from __future__ import annotations

import contextlib
import sys
from functools import lru_cache

import torch

__all__ = ["PRECISIONS", "cpu_has_native_bf16", "resolve", "autocast", "describe"]

PRECISIONS = ("auto", "fp32", "bf16", "fp16")
_DTYPES = {"fp32": None, "bf16": torch.bfloat16, "fp16": torch.float16}


def _cpuinfo_flags(text: str) -> set[str]:
    """The ``flags`` of a ``/proc/cpuinfo`` text (those of its first processor)."""
    for key, sep, value in (line.partition(":") for line in text.splitlines()):
        if sep and key.strip() in ("flags", "Features"):
            return set(value.split())
    return set()


@lru_cache(maxsize=1)
def cpu_has_native_bf16() -> bool:
    """Whether this CPU has bfloat16 matrix units (AMX-BF16; see the module docstring for why
    AVX512-BF16 alone is not enough): the flags of ``/proc/cpuinfo`` on Linux, elsewhere torch's
    own probe where it has one, else ``False``.

    Example:
        >>> isinstance(cpu_has_native_bf16(), bool)
        True
    """
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError), open("/proc/cpuinfo") as f:
            return "amx_bf16" in _cpuinfo_flags(f.read())
    probe = getattr(torch.cpu, "_is_amx_tile_supported", None)  # x86 only
    try:
        return bool(probe()) if probe is not None else False
    except Exception:  # pragma: no cover - a probe that cannot run on this CPU
        return False


def resolve(precision: str, device) -> torch.dtype | None:
    """The autocast dtype of ``precision`` on ``device`` (``None``: plain float32); ValueError for
    an unknown ``precision`` or ``fp16`` off CUDA."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision: expected one of {PRECISIONS}, got {precision!r}")
    kind = torch.device(device).type
    if precision == "fp16" and kind != "cuda":
        raise ValueError(
            f"precision: fp16 runs on CUDA only, the device is {kind!r} (use bf16 or fp32)"
        )
    if precision != "auto":
        return _DTYPES[precision]
    if kind == "cuda":
        return torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16
    return torch.bfloat16 if kind == "cpu" and cpu_has_native_bf16() else None


def autocast(precision: str, device) -> contextlib.AbstractContextManager:
    """The context to run the network in: ``torch.autocast`` or a no-op for float32."""
    dtype = resolve(precision, device)
    return (
        contextlib.nullcontext()
        if dtype is None
        else torch.autocast(torch.device(device).type, dtype=dtype)
    )


def describe(precision: str, device) -> str:
    """``"bf16"`` / ``"fp16"`` / ``"fp32"``: what ``precision`` runs as on ``device`` (for logs)."""
    return {v: k for k, v in _DTYPES.items()}[resolve(precision, device)]
