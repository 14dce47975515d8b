"""Soft-argmax disparity regression and MVSNet's confidence."""

from __future__ import annotations

import torch

from .checks import ShapeError, check_floating, check_shapes

__all__ = ["expected_disparity", "confidence"]


def _volume(x: torch.Tensor, name: str) -> torch.Tensor:
    if x.ndim == 5:
        if x.shape[1] != 1:
            raise ShapeError(
                f"{name}: expected shape (B, D, H, W) or (B, 1, D, H, W), got {tuple(x.shape)}"
            )
        return x[:, 0]
    check_shapes({name: (x, "B D H W")})
    return x


def _planes(planes: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    B, D, H, W = like.shape
    dims = {"B": B, "D": D, "H": H, "W": W}
    check_shapes({"planes": (planes, "B D|B D H W")}, dims=dims)
    return planes[:, :, None, None] if planes.ndim == 2 else planes


def expected_disparity(
    logits: torch.Tensor, planes: torch.Tensor, *, return_probability: bool = False
) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
    """Soft argmax: softmax over the plane axis, then the expected disparity.

    Args:
        logits: ``(B, D, H, W)`` or ``(B, 1, D, H, W)`` scores (higher = more likely; negate a
            cost first, as the release does with ``softmax(-cost)``). float16/bfloat16 logits
            (autocast) are normalised in the planes' dtype, which the outputs then have.
        planes: ``(B, D)`` plane disparities or ``(B, D, H, W)`` per-pixel hypotheses.
        return_probability: also return the ``(B, D, H, W)`` distribution.

    Returns:
        ``disparity`` ``(B, 1, H, W)`` (and ``probability`` if asked). A pixel whose logits
        have no finite maximum (all ``-inf``, or any ``+inf`` or NaN) has no distribution:
        its probability is 0 on every plane and its disparity 0 ("no estimate"), with zero
        gradient; ``-inf`` on only some planes is a valid zero probability. ``planes`` must
        be finite (not checked).

    Example:
        >>> logits = torch.zeros(1, 3, 2, 2)
        >>> expected_disparity(logits, torch.tensor([[0.1, 0.2, 0.3]]))[0, 0, 0, 0].item()
        0.2000000...
    """
    logits = _volume(logits, "logits")
    check_floating(
        logits=logits, planes=planes.to(logits.dtype) if planes.is_floating_point() else planes
    )
    # half-precision logits (autocast) are normalised in the planes' precision
    x = logits.to(torch.promote_types(logits.dtype, planes.dtype))
    # a pixel whose logits have no finite maximum (all -inf, a +inf or a NaN) has no
    # distribution: probability 0, disparity 0, no gradient (softmax would give NaN)
    bad = (
        ~torch.isfinite(x.amax(1, keepdim=True))
        if x.shape[1]
        else torch.zeros_like(x[:, :1], dtype=torch.bool)
    )
    x = torch.where(bad, torch.zeros_like(x), x)
    prob = torch.where(bad, torch.zeros_like(x), x.softmax(1))
    disparity = (prob * _planes(planes, logits)).sum(1, keepdim=True)
    return (disparity, prob) if return_probability else disparity


def confidence(
    probability: torch.Tensor, planes: torch.Tensor, disparity: torch.Tensor
) -> torch.Tensor:
    """Probability mass of the four planes around the estimate (MVSNet's photometric confidence).

    With ``i`` the index of the last plane not beyond ``disparity`` (``floor`` of the
    fractional plane index; planes may ascend or descend), the confidence is
    ``p[i-1] + p[i] + p[i+1] + p[i+2]``, the window clipped to the volume.

    Args:
        probability: ``(B, D, H, W)`` or ``(B, 1, D, H, W)``, summing to 1 over ``D``.
        planes: ``(B, D)`` or ``(B, D, H, W)`` monotonic disparities.
        disparity: ``(B, 1, H, W)`` estimate (e.g. :func:`expected_disparity`).

    Returns:
        ``(B, 1, H, W)`` in ``[0, 1]``; differentiable with respect to ``probability``.

    Example:
        >>> p = torch.zeros(1, 8, 1, 1); p[0, 3] = 1.0
        >>> planes = torch.linspace(0, 0.7, 8)[None]
        >>> confidence(p, planes, torch.full((1, 1, 1, 1), 0.3)).item()
        1.0
    """
    probability = _volume(probability, "probability")
    B, D, H, W = probability.shape
    check_shapes(
        {"probability": (probability, "B D H W"), "disparity": (disparity, "B 1 H W")},
        dims={"B": B, "H": H, "W": W},
    )
    check_floating(
        probability=probability,
        planes=planes.to(probability.dtype) if planes.is_floating_point() else planes,
    )
    pl = _planes(planes, probability).expand(B, D, H, W)
    if D > 1 and bool((pl[:, 0] > pl[:, -1]).any()):  # descending planes: flip the axis
        pl, probability = pl.flip(1), probability.flip(1)
    seq = pl.permute(0, 2, 3, 1).contiguous()  # (B, H, W, D), sorted along the last axis
    val = disparity.detach().permute(0, 2, 3, 1).contiguous().to(seq.dtype)  # (B, H, W, 1)
    i = (
        (torch.searchsorted(seq, val, right=True) - 1).clamp(0, D - 1).permute(0, 3, 1, 2)
    )  # (B, 1, H, W)
    cum = torch.cat(
        [torch.zeros_like(probability[:, :1]), probability.cumsum(1)], 1
    )  # (B, D+1, H, W)
    lo, hi = (i - 1).clamp(0, D), (i + 3).clamp(0, D)
    return cum.gather(1, hi) - cum.gather(1, lo)
