"""Masked sampling of images and disparity maps at pixel coordinates (private).

Convention:
    Coordinates are pixels with integer centres; sampling uses
    ``grid_sample(..., align_corners=True)`` after Kornia's ``normalize_pixel_coordinates``,
    so an identity grid returns the input exactly. A bilinear sample is in bounds when
    ``0 <= x <= W - 1`` and ``0 <= y <= H - 1``; a nearest sample when
    ``-0.5 <= x < W - 0.5`` (it rounds to a pixel). Out-of-bounds and invalid samples are
    exactly zero and carry no gradient: their grid entries are replaced by a point far
    outside the image before sampling, so no NaN or infinity ever reaches ``grid_sample``
    (an image 1 pixel wide or high, where every grid value lands on pixel 0, is masked by
    multiplication instead).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from kornia.geometry.conversions import normalize_pixel_coordinates

_OUTSIDE = -8.0  # a normalized coordinate whose whole bilinear footprint is outside


def bounds_tolerance(dtype: torch.dtype) -> float:
    """Pixels by which a bilinear sample may leave ``[0, W - 1]`` through rounding alone.

    An identity warp computes ``K K^-1 u``, which lands a hair outside the first and last
    pixel; such samples are kept and clamped onto the border.
    """
    return float(torch.finfo(dtype).eps) ** 0.5


def in_bounds(xy: torch.Tensor, height: int, width: int, mode: str) -> torch.Tensor:
    """``(..., 2)`` pixel coordinates -> ``(...)`` bool, inside the image for ``mode``."""
    x, y = xy.unbind(-1)
    if mode == "nearest":
        return (x >= -0.5) & (x < width - 0.5) & (y >= -0.5) & (y < height - 0.5)
    tol = bounds_tolerance(xy.dtype)
    return (x >= -tol) & (x <= width - 1 + tol) & (y >= -tol) & (y <= height - 1 + tol)


def sample(
    src: torch.Tensor, xy: torch.Tensor, valid: torch.Tensor, *, mode: str
) -> tuple[torch.Tensor, torch.Tensor]:
    """Sample ``src`` at pixel coordinates.

    Args:
        src: ``(B, C, Hs, Ws)``.
        xy: ``(B, N, M, 2)`` pixel coordinates (any finite or non-finite values).
        valid: ``(B, N, M)`` bool, samples to keep (e.g. in front of the camera).
        mode: ``"bilinear"`` or ``"nearest"``.

    Returns:
        ``(B, C, N, M)`` samples (exactly 0 where invalid) and the ``(B, N, M)`` mask
        ``valid & in bounds``.
    """
    height, width = src.shape[-2:]
    mask = valid & in_bounds(xy, height, width, mode)
    # in-bounds samples land on the image: bilinear ones within the rounding tolerance of the
    # border, nearest ones that the grid's rounding would push to the pixel past the border
    xy = torch.stack([xy[..., 0].clamp(0, width - 1), xy[..., 1].clamp(0, height - 1)], -1)
    grid = normalize_pixel_coordinates(xy, height, width)
    grid = torch.where(mask[..., None], grid, torch.full_like(grid, _OUTSIDE))
    out = F.grid_sample(src, grid.to(src.dtype), mode=mode, padding_mode="zeros", align_corners=True)
    if min(height, width) == 1:  # a 1-pixel axis maps every grid value to pixel 0: mask explicitly
        out = out * mask[:, None].to(out.dtype)
    return out, mask


def valid_disparity(disparity: torch.Tensor) -> torch.Tensor:
    """Bool mask of usable entries of a disparity map: finite and ``> 0``."""
    return torch.isfinite(disparity) & (disparity > 0)


def sample_map(
    values: torch.Tensor, values_valid: torch.Tensor, xy: torch.Tensor, valid: torch.Tensor, *, mode: str
) -> tuple[torch.Tensor, torch.Tensor]:
    """Sample a map that has holes: a sample is valid only if every contributing pixel is.

    Args:
        values: ``(B, 1, Hs, Ws)`` map (e.g. a disparity map); entries outside
            ``values_valid`` may hold anything, NaN included.
        values_valid: ``(B, 1, Hs, Ws)`` bool.
        xy: ``(B, N, M, 2)`` pixel coordinates; valid: ``(B, N, M)`` bool.
        mode: ``"bilinear"`` (interpolate, valid where all four neighbours with non-zero
            weight are valid) or ``"nearest"``.

    Returns:
        ``(B, 1, N, M)`` samples (0 where invalid) and the ``(B, N, M)`` bool mask.
    """
    clean = torch.where(values_valid, values, torch.zeros_like(values))
    stacked = torch.cat([clean, values_valid.to(values.dtype)], 1)  # (B, 2, Hs, Ws)
    out, mask = sample(stacked, xy, valid, mode=mode)
    tol = 1e3 * torch.finfo(values.dtype).eps if values.dtype != torch.float16 else 1e-2
    mask = mask & (out[:, 1] > 1 - tol)
    sampled = torch.where(mask[:, None], out[:, :1], torch.zeros_like(out[:, :1]))
    return sampled, mask
