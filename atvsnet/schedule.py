"""The optimizer and learning-rate schedule of the paper (Sec. 6.2).

RMSProp, learning rate ``1e-3`` multiplied by ``0.9`` every ``10_000`` iterations. The paper
gives no RMSProp ``alpha``/``eps``; PyTorch's defaults (``alpha = 0.99``, ``eps = 1e-8``) are used.
"""

from __future__ import annotations

from collections.abc import Iterable

import torch

from mvsgeom import check_choice

LR = 1e-3
DECAY = 0.9
DECAY_EVERY = 10_000

__all__ = ["LR", "DECAY", "DECAY_EVERY", "make_optimizer", "make_scheduler"]
_OPTIMIZERS = {"rmsprop": torch.optim.RMSprop, "adam": torch.optim.Adam}


def make_optimizer(params: Iterable[torch.nn.Parameter], *, lr: float = LR,
                   name: str = "rmsprop") -> torch.optim.Optimizer:
    """The training optimizer over the trainable ``params``: ``"rmsprop"`` (paper) or ``"adam"``.

    Example:
        >>> opt = make_optimizer([torch.nn.Parameter(torch.zeros(2))])
        >>> type(opt).__name__, opt.param_groups[0]["lr"]
        ('RMSprop', 0.001)
    """
    params = [p for p in params if p.requires_grad]
    if not params:
        raise ValueError("make_optimizer: no trainable parameters (is everything frozen?)")
    check_choice("optimizer", name, tuple(_OPTIMIZERS))
    return _OPTIMIZERS[name](params, lr=lr)


def make_scheduler(optimizer: torch.optim.Optimizer, *, decay: float = DECAY,
                   every: int = DECAY_EVERY) -> torch.optim.lr_scheduler.StepLR:
    """``lr * decay ** (step // every)``, stepped once per optimizer step.

    Example:
        >>> opt = make_optimizer([torch.nn.Parameter(torch.zeros(2))])
        >>> sched = make_scheduler(opt, every=2)
        >>> for _ in range(4):
        ...     opt.step(); sched.step()
        >>> round(opt.param_groups[0]["lr"], 6)
        0.00081
    """
    if every < 1 or not 0 < decay <= 1:
        raise ValueError(f"schedule: need every >= 1 and 0 < decay <= 1, got every={every}, decay={decay}")
    return torch.optim.lr_scheduler.StepLR(optimizer, step_size=every, gamma=decay)
