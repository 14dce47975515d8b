"""Numeric precision of the network: ``auto``, ``fp32``, ``bf16``, ``fp16`` (CUDA only).

``auto`` is bfloat16 autocast where the hardware has native bfloat16 matrix units (a CPU
with AMX-BF16 or AVX512-BF16, any CUDA GPU; float16 on CUDA GPUs without bfloat16) and
float32 elsewhere; detection reads the CPU's flags, nothing is assumed. Only the network's
convolutions and matrix products run in the reduced dtype: mvsgeom's geometry disables
autocast for itself, and the soft-argmax, softmaxes, losses and metrics run in float32.

Example:
    >>> import torch
    >>> with autocast("fp32", "cpu"):
    ...     y = torch.nn.Linear(4, 4)(torch.rand(2, 4))
    >>> y.dtype, resolve("bf16", "cpu"), resolve("fp32", "cpu")
    (torch.float32, torch.bfloat16, None)
"""

from __future__ import annotations

import contextlib
import sys
from functools import lru_cache

import torch

__all__ = ["PRECISIONS", "cpu_has_native_bf16", "resolve", "autocast", "describe"]

PRECISIONS = ("auto", "fp32", "bf16", "fp16")
_BF16_FLAGS = ("amx_bf16", "avx512_bf16")


def _cpuinfo_flags(text: str) -> set[str]:
    """The ``flags`` of a ``/proc/cpuinfo`` text (those of its first processor)."""
    for line in text.splitlines():
        key, sep, value = line.partition(":")
        if sep and key.strip() in ("flags", "Features"):
            return set(value.split())
    return set()


@lru_cache(maxsize=1)
def cpu_has_native_bf16() -> bool:
    """Whether this CPU has bfloat16 matrix instructions (AMX-BF16 or AVX512-BF16).

    On Linux the flags of ``/proc/cpuinfo``; elsewhere torch's own CPU probe when it has one;
    ``False`` when neither can tell.

    Example:
        >>> isinstance(cpu_has_native_bf16(), bool)
        True
    """
    if sys.platform.startswith("linux"):
        try:
            with open("/proc/cpuinfo") as f:
                return bool(_cpuinfo_flags(f.read()) & set(_BF16_FLAGS))
        except OSError:
            pass
    probe = getattr(torch.cpu, "_is_avx512_bf16_supported", None)  # torch >= 2.2, x86 only
    try:
        return bool(probe()) if probe is not None else False
    except Exception:  # pragma: no cover - a probe that cannot run on this CPU
        return False


def _device_type(device) -> str:
    return torch.device(device).type if not isinstance(device, torch.device) else device.type


def resolve(precision: str, device) -> torch.dtype | None:
    """The autocast dtype of ``precision`` on ``device``; ``None`` means plain float32.

    Raises:
        ValueError: an unknown ``precision``, or ``fp16`` off CUDA.
    """
    if precision not in PRECISIONS:
        raise ValueError(f"precision: expected one of {PRECISIONS}, got {precision!r}")
    kind = _device_type(device)
    if precision == "fp32":
        return None
    if precision == "bf16":
        return torch.bfloat16
    if precision == "fp16":
        if kind != "cuda":
            raise ValueError(f"precision: fp16 runs on CUDA only, the device is {kind!r} (use bf16 or fp32)")
        return torch.float16
    if kind == "cuda":  # auto
        return torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16
    if kind == "cpu" and cpu_has_native_bf16():
        return torch.bfloat16
    return None


def autocast(precision: str, device) -> contextlib.AbstractContextManager:
    """The context to run the network in: ``torch.autocast`` or a no-op for float32."""
    dtype = resolve(precision, device)
    if dtype is None:
        return contextlib.nullcontext()
    return torch.autocast(_device_type(device), dtype=dtype)


def describe(precision: str, device) -> str:
    """``"bf16"`` / ``"fp16"`` / ``"fp32"``: what ``precision`` runs as on ``device`` (for logs)."""
    dtype = resolve(precision, device)
    return {None: "fp32", torch.bfloat16: "bf16", torch.float16: "fp16"}[dtype]
