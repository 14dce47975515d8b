"""Depth <-> disparity: the one safe inverse, and the two validity predicates.

Convention: a per-pixel depth or disparity is *usable* where it is finite and ``> 0``; anywhere
else it means "no estimate" and maps to 0. Depth ``z`` and disparity ``1 / z`` are each other's
inverse, so one function converts both ways. A plane hypothesis (a disparity ``d_i``) is *valid*
where it is finite and ``>= 0``: ``d = 0`` is the plane at infinity, a hypothesis like any other.
"""

from __future__ import annotations

import torch

__all__ = ["usable", "valid_planes", "depth_to_disparity"]


def usable(values: torch.Tensor) -> torch.Tensor:
    """Bool mask of usable entries of a depth or disparity map: finite and ``> 0``; any shape.

    Example:
        >>> usable(torch.tensor([2.0, 0.0, -1.0, float("inf"), float("nan")])).tolist()
        [True, False, False, False, False]
    """
    return torch.isfinite(values) & (values > 0)


def valid_planes(planes: torch.Tensor) -> torch.Tensor:
    """Bool mask of valid plane hypotheses: finite and ``>= 0`` (0 is the plane at infinity).

    The rule every plane-sweep op applies: an invalid plane gives masked zeros, never an error
    (use :func:`mvsgeom.core.checks.check_planes` to refuse them). Any shape, e.g. ``(B, D)``.

    Example:
        >>> valid_planes(torch.tensor([0.5, 0.0, -0.1, float("inf"), float("nan")])).tolist()
        [True, True, False, False, False]
    """
    return torch.isfinite(planes) & (planes >= 0)


def depth_to_disparity(values: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``1 / values`` where usable, else 0, and the mask of usable entries; any shape.

    Its own inverse: pass a disparity to get the depth. Values are floored at ``sqrt(tiny)`` of
    the dtype before inverting, so the result and its gradient ``-1 / x^2`` stay finite; no NaN
    passes and unusable entries get no gradient.

    Shapes:
        ``values (...)`` floating -> ``inverse (...)``, ``valid (...)`` bool.

    Example:
        >>> x = torch.tensor([2.0, 0.0, float("nan"), 0.25])
        >>> inv, valid = depth_to_disparity(x)
        >>> inv.tolist(), valid.tolist()
        ([0.5, 0.0, 0.0, 4.0], [True, False, False, True])
        >>> torch.equal(depth_to_disparity(inv)[0], torch.where(valid, x, 0.0))
        True
    """
    valid = usable(values)
    floor = torch.finfo(values.dtype).tiny ** 0.5
    inverse = torch.where(
        valid,
        1 / torch.where(valid, values, torch.ones_like(values)).clamp_min(floor),
        torch.zeros_like(values),
    )
    return inverse, valid


def disparity_to_depth(disparity: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Depth ``1 / disparity`` where usable, else 0, and the mask: :func:`depth_to_disparity`
    (the inverse is its own inverse) under the name that says what comes out.

    Shapes:
        ``disparity (...)`` floating -> ``depth (...)``, ``valid (...)`` bool.

    Example:
        >>> depth, valid = disparity_to_depth(torch.tensor([0.5, 0.0, 4.0]))
        >>> depth.tolist(), valid.tolist()
        ([2.0, 0.0, 0.25], [True, False, True])
    """
    return depth_to_disparity(disparity)
