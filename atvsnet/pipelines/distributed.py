"""Data-parallel training on PyTorch's own engine, ``torchrun`` + DDP (``docs/training.md``): one
process group (``nccl`` on CUDA, ``gloo`` on the CPU) when ``torchrun`` runs this process."""

from __future__ import annotations

import dataclasses
import functools
import os
from datetime import timedelta

import torch
import torch.distributed as dist

__all__ = ["DistContext", "setup", "teardown", "select_device", "match_grad_strides"]


@dataclasses.dataclass(frozen=True)
class DistContext:
    """Where this process sits: ``rank`` of ``world_size`` on ``device``."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: torch.device = torch.device("cpu")
    backend: str | None = None

    @property
    def distributed(self) -> bool:  # more than one process in a process group
        return self.world_size > 1 and self.backend is not None

    @property
    def is_main(self) -> bool:  # rank 0, the one that logs and writes checkpoints
        return self.rank == 0

    def barrier(self) -> None:  # wait for every rank (no-op without a process group)
        if self.distributed:
            dist.barrier()

    def mean(
        self, value: float
    ) -> float:  # of a scalar over all ranks (itself in a single process)
        if not self.distributed:
            return float(value)
        t = torch.tensor(
            [float(value)],
            dtype=torch.float64,
            device=self.device if self.backend == "nccl" else "cpu",
        )
        dist.all_reduce(t)
        return float(t.item()) / self.world_size


def select_device(name: str = "auto", local_rank: int = 0) -> torch.device:
    """``"auto"``: CUDA device ``local_rank`` if available, else the CPU; or an explicit name
    (ValueError naming ``--device`` if it is none or a CUDA device this machine lacks).

    Example:
        >>> select_device("cpu"), select_device("auto", 0).type in ("cpu", "cuda")
        (device(type='cpu'), True)
    """
    if name == "auto":
        return (
            torch.device("cuda", local_rank) if torch.cuda.is_available() else torch.device("cpu")
        )
    try:
        device = torch.device(name)
    except (RuntimeError, TypeError):
        raise ValueError(
            f"--device {name}: not a device name (auto, cpu, cuda, cuda:N, ...)"
        ) from None
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"--device {name}: CUDA is not available on this machine")
        device = torch.device("cuda", local_rank if device.index is None else device.index)
        if device.index >= torch.cuda.device_count():
            raise ValueError(
                f"--device {name}: this machine has {torch.cuda.device_count()} CUDA device(s)"
            )
    return device


def setup(device: str = "auto", *, timeout_s: float = 600.0) -> DistContext:
    """This process's :class:`DistContext` (the one rank lookup: ``WORLD_SIZE``, ``RANK``,
    ``LOCAL_RANK``), the process group started if ``torchrun`` runs it (its rendezvous,
    ``MASTER_ADDR``, is set); ranks given without one share no group (their barrier is a no-op)."""
    world, rank, local = (
        int(os.environ.get(k, d)) for k, d in (("WORLD_SIZE", 1), ("RANK", 0), ("LOCAL_RANK", 0))
    )
    dev = select_device(device, local)
    if world <= 1:
        return DistContext(0, 1, 0, dev, None)
    backend = "nccl" if dev.type == "cuda" else "gloo"
    if dev.type == "cuda":
        torch.cuda.set_device(dev)
    if not dist.is_initialized():
        if "MASTER_ADDR" not in os.environ:
            return DistContext(rank, world, local, dev, None)
        dist.init_process_group(backend=backend, timeout=timedelta(seconds=timeout_s))
    return DistContext(rank, world, local, dev, backend)


def teardown(ctx: DistContext) -> None:
    """Destroy the process group started by :func:`setup` (if any)."""
    if ctx.distributed and dist.is_initialized():
        dist.destroy_process_group()


def match_grad_strides(module: torch.nn.Module) -> torch.nn.Module:
    """Make each parameter's gradient arrive in its own strides, as DDP's buckets want (``docs/training.md``,
    "Distributed"). Returns ``module``, a hook added to each parameter.

    Example:
        >>> conv = match_grad_strides(torch.nn.Conv2d(4, 8, 1, bias=False))
        >>> g = torch.randn(8, 1, 1, 4).permute(0, 3, 1, 2)  # shape (8, 4, 1, 1), strides (4, 1, 4, 4)
        >>> (conv.weight * 1).backward(g)
        >>> conv.weight.grad.stride(), torch.equal(conv.weight.grad, g)
        ((4, 1, 1, 1), True)
    """
    for p in module.parameters():
        if p.requires_grad:
            p.register_hook(functools.partial(_to_param_strides, p))
    return module


def _to_param_strides(param: torch.Tensor, grad: torch.Tensor) -> torch.Tensor | None:
    if grad.layout != torch.strided or grad.shape != param.shape or grad.stride() == param.stride():
        return None
    return torch.empty_strided(
        grad.shape, param.stride(), dtype=grad.dtype, device=grad.device
    ).copy_(grad)
