"""The training loss (paper Eq. 8): masked L1 on disparity, with intermediate supervision."""

from __future__ import annotations

import torch

import mvsgeom
from atvsnet.nn.model import ATVSNetOutput

REFINED_WEIGHT = 0.8
STACK_WEIGHTS = (0.2, 0.3, 0.5)


def masked_l1(
    prediction: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None = None
) -> torch.Tensor:
    """Mean ``|prediction - target|`` over the valid ground truth of the whole batch -> a scalar.

    ``prediction (B, 1, H, W)`` or ``(B, N, 1, H, W)`` (one map per pair), ``target (B, 1, H, W)``
    valid where finite and positive and ``mask (B, 1, H, W)`` (optional) is true. Invalid pixels
    pass no value and no gradient (NaN included); with none valid the loss is 0, as its gradients.

    Example:
        >>> target = torch.tensor([[[[1.0, 0.0], [float("nan"), 2.0]]]])
        >>> masked_l1(torch.full((1, 1, 2, 2), 1.5), target)
        tensor(0.5000)
    """
    mvsgeom.check_shapes({"target": (target, "B 1 H W")})
    if prediction.dim() == 5:
        target = target.unsqueeze(1)  # (B, 1, 1, H, W) against (B, N, 1, H, W)
        mask = None if mask is None else mask.unsqueeze(1)
    valid = mvsgeom.usable(target)
    if mask is not None:
        valid = valid & mask
    valid = valid.expand_as(prediction)
    diff = prediction - torch.where(valid, target, 0.0)
    diff = torch.where(valid, diff, 0.0)  # before abs: no NaN gradients
    return diff.abs().sum() / valid.sum().clamp_min(1)


def atvsnet_loss(
    output: ATVSNetOutput,
    target: torch.Tensor,
    *,
    mask: torch.Tensor | None = None,
    refined_weight: float = REFINED_WEIGHT,
    stack_weights: tuple[float, ...] = STACK_WEIGHTS,
    intermediate: bool = True,
) -> torch.Tensor:
    """``lambda * l(d^R) + sum_k w_k * l(d^k)`` (paper Eq. 8) -> a scalar, ``l`` :func:`masked_l1` against the
    ``(B, 1, H, W)`` GT disparity ``target`` (and ``mask``); ``refined_weight`` is lambda, ``stack_weights`` one
    ``w_k`` per CRM stack (the model ran with intermediates). Stage 2: ``intermediate=False``, ``lambda * l(d^R)``.

    Example:
        >>> d = torch.ones(1, 1, 2, 2)
        >>> out = ATVSNetOutput(d, d, d, d, (d[:, None],) * 3, torch.zeros(1, 8, 1, 1))
        >>> atvsnet_loss(out, torch.full((1, 1, 2, 2), 2.0))
        tensor(1.8000)
    """
    loss = refined_weight * masked_l1(output.disparity, target, mask)
    if not intermediate:
        return loss
    stacks = output.stack_disparities
    if len(stacks) != len(stack_weights):
        raise ValueError(
            f"stack_weights has {len(stack_weights)} weights but the output has {len(stacks)} stack "
            "disparities; run the model with intermediates=True (the default in training mode) "
            "or pass intermediate=False"
        )
    for weight, disparity in zip(stack_weights, stacks):
        loss = loss + weight * masked_l1(disparity, target, mask)
    return loss
