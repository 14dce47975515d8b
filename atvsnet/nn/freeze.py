"""Which parameters train: stage 2 (paper Sec. 6.2) trains AAM1 and AAM2 only. No norm layer
keeps running statistics (``atvsnet.nn.blocks``), so freezing is ``requires_grad = False``."""

from __future__ import annotations

from collections.abc import Iterable

from torch import nn

from atvsnet.nn.model import ATVSNet


def aggregation_parameters(model: ATVSNet) -> list[nn.Parameter]:
    """The stage-2 parameters: those of the aggregation modules (none for mean pooling).

    Example:
        >>> from atvsnet.nn.config import ATVSNetConfig
        >>> [tuple(p.shape) for p in aggregation_parameters(ATVSNet(ATVSNetConfig.tiny()))]  # W_self, W_others x 2
        [(4, 4, 3, 3, 3), (4, 4, 3, 3, 3), (4, 4, 3, 3, 3), (4, 4, 3, 3, 3)]
    """
    return [p for m in (model.aam1, model.aam2) if m is not None for p in m.parameters()]


def train_only(model: nn.Module, params: Iterable[nn.Parameter]) -> list[nn.Parameter]:
    """Freeze every parameter of ``model`` but ``params``; return those left trainable (model order)."""
    keep = {id(p) for p in params}
    for p in model.parameters():
        p.requires_grad_(id(p) in keep)
    return [p for p in model.parameters() if p.requires_grad]


def freeze_two_view(model: ATVSNet) -> list[nn.Parameter]:
    """Freeze everything but the aggregation modules (stage 2); return the parameters left trainable.

    Example:
        >>> from atvsnet.nn.config import ATVSNetConfig
        >>> model = ATVSNet(ATVSNetConfig.tiny())
        >>> trainable = freeze_two_view(model)
        >>> len(trainable), sum(p.requires_grad for p in model.parameters())
        (4, 4)
    """
    return train_only(model, aggregation_parameters(model))


def unfreeze(model: nn.Module) -> None:
    """Make every parameter trainable again (stage 1).

    Example:
        >>> net = nn.Linear(2, 1)
        >>> train_only(net, []), unfreeze(net), all(p.requires_grad for p in net.parameters())
        ([], None, True)
    """
    train_only(model, model.parameters())
