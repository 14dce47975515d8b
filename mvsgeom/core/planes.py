"""Fronto-parallel plane hypotheses, uniform in disparity (inverse depth).

Convention:
    A plane hypothesis is a disparity ``d = 1 / z`` in the reference camera, ``z`` along its
    optical axis. ``d = 0`` is the plane at infinity and is valid. Planes are ``(B, D)``: one
    set per batch item.
"""

from __future__ import annotations

import torch

from .checks import enabled as checks_enabled

__all__ = ["disparity_planes", "disparity_planes_from_depth", "plane_span"]


def _as_batch(x: float | torch.Tensor, name: str, like: torch.Tensor | None) -> torch.Tensor:
    if isinstance(x, torch.Tensor):
        t = x if x.is_floating_point() else x.to(torch.get_default_dtype())
    else:
        dtype = like.dtype if like is not None and like.is_floating_point() else None
        t = torch.tensor(float(x), dtype=dtype, device=None if like is None else like.device)
    if t.ndim > 1:
        raise ValueError(f"{name}: expected a float or a (B,) tensor, got shape {tuple(t.shape)}")
    return t.reshape(-1)


def _as_batches(
    a: float | torch.Tensor, b: float | torch.Tensor, names: tuple[str, str], num: int, least: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """``num`` checked (an int >= ``least``); ``a``, ``b`` as ``(B,)`` tensors of the first tensor's
    dtype and device."""
    if not isinstance(num, int) or num < least:
        raise ValueError(
            f"num: expected {'a positive int' if least == 1 else f'an int >= {least}'}, got {num!r}"
        )
    like = next((x for x in (a, b) if isinstance(x, torch.Tensor)), None)
    return _as_batch(a, names[0], like), _as_batch(b, names[1], like)


def disparity_planes(
    d_min: float | torch.Tensor, interval: float | torch.Tensor, num: int
) -> torch.Tensor:
    """Planes ``d_i = d_min + i * interval``, ``i = 0 .. num - 1`` (paper Eq. 1).

    Args:
        d_min: smallest disparity, a float or a ``(B,)`` tensor.
        interval: spacing between planes, a float or a ``(B,)`` tensor.
        num: number of planes ``D``.

    Returns:
        ``(B, D)`` disparities (``B = 1`` for float inputs), differentiable in both.

    Example:
        >>> disparity_planes(0.1, 0.05, 4)
        tensor([[0.1000, 0.1500, 0.2000, 0.2500]])
    """
    lo, step = _as_batches(d_min, interval, ("d_min", "interval"), num, 1)
    if lo.numel() != step.numel() and 1 not in (lo.numel(), step.numel()):
        raise ValueError(f"d_min, interval: batch sizes differ ({lo.numel()} vs {step.numel()})")
    i = torch.arange(num, dtype=lo.dtype, device=lo.device)
    return lo[:, None] + step[:, None] * i


def disparity_planes_from_depth(
    depth_min: float | torch.Tensor, depth_max: float | torch.Tensor, num: int
) -> torch.Tensor:
    """``num`` planes uniform in disparity from ``1 / depth_max`` up to ``1 / depth_min``.

    Args:
        depth_min: nearest depth (> 0), a float or a ``(B,)`` tensor.
        depth_max: farthest depth (> depth_min; ``inf`` gives the plane at infinity).
        num: number of planes ``D >= 2``.

    Returns:
        ``(B, D)`` ascending disparities; the first is ``1 / depth_max``, the last ``1 / depth_min``.

    Example:
        >>> disparity_planes_from_depth(1.0, 4.0, 4)
        tensor([[0.2500, 0.5000, 0.7500, 1.0000]])
    """
    near, far = _as_batches(depth_min, depth_max, ("depth_min", "depth_max"), num, 2)
    if checks_enabled() and not (near > 0).all():
        raise ValueError(f"depth_min: must be > 0, got {near.tolist()}")
    if checks_enabled() and not (far > near).all():
        raise ValueError(f"depth_max: must exceed depth_min, got {far.tolist()} vs {near.tolist()}")
    lo, hi = 1.0 / far, 1.0 / near
    return disparity_planes(lo, (hi - lo) / (num - 1), num)


def plane_span(planes: torch.Tensor) -> torch.Tensor:
    """The planes' ``interval * D`` per batch item (for uniform planes ``interval = (d_last - d_first) / (D - 1)``).

    Args:
        planes: ``(B, D)`` uniform disparities, ascending or descending.

    Returns:
        ``(B,)`` spans, clamped to the dtype's smallest positive normal.

    Example:
        >>> plane_span(torch.tensor([[0.0, 0.5, 1.0, 1.5]])).tolist()  # 0.5 * 4, not 1.5
        [2.0]
    """
    D = planes.shape[1]
    span = (planes[:, -1] - planes[:, 0]).abs() * D / max(D - 1, 1)
    return span.clamp_min(torch.finfo(planes.dtype).tiny)
