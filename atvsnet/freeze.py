"""Stage 2 (paper Sec. 6.2, ``docs/training.md``): train AAM1 and AAM2 only, the rest frozen.

No norm layer keeps running statistics (``atvsnet._blocks``), so freezing is
``requires_grad = False`` and nothing else.
"""

from __future__ import annotations

from torch import nn

from atvsnet.model import ATVSNet


def aggregation_parameters(model: ATVSNet) -> list[nn.Parameter]:
    """The stage-2 parameters: those of the aggregation modules (none for mean pooling).

    Example:
        >>> from atvsnet.config import ATVSNetConfig
        >>> [tuple(p.shape) for p in aggregation_parameters(ATVSNet(ATVSNetConfig.tiny()))]  # W_self, W_others x 2
        [(4, 4, 3, 3, 3), (4, 4, 3, 3, 3), (4, 4, 3, 3, 3), (4, 4, 3, 3, 3)]
    """
    return [p for m in (model.aam1, model.aam2) if m is not None for p in m.parameters()]


def freeze_two_view(model: ATVSNet) -> list[nn.Parameter]:
    """Freeze everything but the aggregation modules; return the parameters left trainable.

    Example:
        >>> from atvsnet.config import ATVSNetConfig
        >>> model = ATVSNet(ATVSNetConfig.tiny())
        >>> trainable = freeze_two_view(model)
        >>> len(trainable), sum(p.requires_grad for p in model.parameters())
        (4, 4)
    """
    trainable = {id(p) for p in aggregation_parameters(model)}
    for p in model.parameters():
        p.requires_grad_(id(p) in trainable)
    return [p for p in model.parameters() if p.requires_grad]


def unfreeze(model: ATVSNet) -> None:
    """Make every parameter trainable again (stage 1).

    Example:
        >>> from atvsnet.config import ATVSNetConfig
        >>> model = ATVSNet(ATVSNetConfig.tiny())
        >>> _ = freeze_two_view(model); unfreeze(model)
        >>> all(p.requires_grad for p in model.parameters())
        True
    """
    for p in model.parameters():
        p.requires_grad_(True)
