"""Masked sampling of images and disparity maps at pixel coordinates (private).

The one bounds test and the one sampler of mvsgeom: :func:`mvsgeom.plane_sweep`,
:func:`mvsgeom.warp_by_disparity` (hence :func:`mvsgeom.photometric_error`), the classical
sweep and fusion all use them.

Convention:
    Coordinates are pixels with integer centres; sampling uses
    ``grid_sample(..., align_corners=True)`` after Kornia's ``normalize_pixel_coordinates``,
    so an identity grid returns the input exactly. A bilinear sample is in bounds when
    ``0 <= x <= W - 1`` and ``0 <= y <= H - 1`` (up to :func:`bounds_tolerance`, and such
    samples are clamped onto the border); a nearest sample when ``-0.5 <= x < W - 0.5``
    and ``-0.5 <= y < H - 0.5`` (half-open), and it is rounded half to even *before*
    sampling, so mask and value always agree. Out-of-bounds and invalid samples are
    exactly zero and carry no gradient: their grid entries are replaced by a point far
    outside the image before sampling, so no NaN or infinity ever reaches ``grid_sample``
    (an image 1 pixel wide or high, where every grid value lands on pixel 0, is masked by
    multiplication instead). float16/bfloat16 sources are sampled in float32 with a
    float32 grid (a half-precision grid misplaces samples by up to ~0.1 pixel at W=1000)
    and returned in their dtype.

Non-finite values:
    A pixel of ``src`` with a NaN or inf in any channel is a hole: a sample that gives it a
    bilinear weight above ``1e3 eps`` (nearest: lands on it) is invalid, exactly as a sample out
    of bounds (mask ``False``, value 0, zero gradient to ``src``, the coordinates and everything
    upstream); the other samples are unchanged (the hole enters them with weight ~0).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

_OUTSIDE = -8.0  # a normalized coordinate whose whole bilinear footprint is outside
_CHECKED_DEVICES = (
    "cpu",
)  # where finite_part may test finiteness on the host (no device to wait for)


def bounds_tolerance(dtype: torch.dtype) -> float:
    """Pixels by which a bilinear sample may leave ``[0, W - 1]`` through rounding alone.

    An identity warp computes ``K K^-1 u``, which lands a hair outside the first and last
    pixel; such samples are kept and clamped onto the border.
    """
    return float(torch.finfo(dtype).eps) ** 0.5


def _axis_in_bounds(v: torch.Tensor, size: int, mode: str) -> torch.Tensor:
    if mode == "nearest":
        return (v >= -0.5) & (v < size - 0.5)
    tol = bounds_tolerance(v.dtype)
    return (v >= -tol) & (v <= size - 1 + tol)


def in_bounds(xy: torch.Tensor, height: int, width: int, mode: str) -> torch.Tensor:
    """``(..., 2)`` pixel coordinates -> ``(...)`` bool, inside the image for ``mode``."""
    return _axis_in_bounds(xy[..., 0], width, mode) & _axis_in_bounds(xy[..., 1], height, mode)


def to_grid(
    xy: torch.Tensor,
    valid: torch.Tensor,
    height: int,
    width: int,
    *,
    mode: str,
    overwrite: bool = False,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Pixel coordinates -> ``grid_sample`` grid with the mask folded in.

    Args:
        xy: ``(B, N, M, 2)`` pixel coordinates (any values, NaN included where not ``valid``).
        valid: ``(B, N, M)`` bool, samples to keep.
        overwrite: ``xy`` may be used as the grid buffer (when it needs no gradient).

    Returns:
        ``grid (B, N, M, 2)`` in at least float32 (invalid entries far outside, bilinear
        samples clamped onto the border, nearest ones rounded to their pixel centre) and
        the mask ``valid & in bounds``.
    """
    mask = valid & in_bounds(xy, height, width, mode)
    inplace = not xy.requires_grad  # with a gradient, the out-of-place twin below keeps the graph
    if xy.dtype in (torch.float16, torch.bfloat16):
        xy = xy.float()
    elif inplace and not overwrite:
        xy = xy.clone()
    scale = torch.tensor(
        [2.0 / max(width - 1, 1), 2.0 / max(height - 1, 1)], dtype=xy.dtype, device=xy.device
    )
    offset = torch.tensor(
        [-1.0 if width > 1 else 0.0, -1.0 if height > 1 else 0.0], dtype=xy.dtype, device=xy.device
    )
    if mode == "nearest":
        xy = xy.round_() if inplace else xy.round()
    x, y = xy[..., 0], xy[..., 1]
    if inplace:
        x.clamp_(0, width - 1)  # a no-op inside the bounds; NaN and the outside are masked below
        y.clamp_(0, height - 1)
        grid = xy.mul_(scale).add_(offset)
        grid[..., 0].masked_fill_(
            ~mask, _OUTSIDE
        )  # x alone far outside puts the whole footprint outside
    else:
        xy = torch.stack([x.clamp(0, width - 1), y.clamp(0, height - 1)], -1)
        grid = torch.where(mask[..., None], xy * scale + offset, torch.full_like(xy, _OUTSIDE))
    return grid, mask


def grid_sample(src: torch.Tensor, grid: torch.Tensor, mode: str) -> torch.Tensor:
    """``grid_sample`` of ``(B, C, Hs, Ws)`` at a :func:`to_grid` grid ``(B, N, M, 2)``.

    Zero padding, corner aligned; half-precision ``src`` is sampled in float32 and the
    result returned in its dtype; a float64 grid is used as is for float64 ``src``.

    CPU ``grid_sample`` parallelises over the batch axis only. On the CPU with more than
    one thread and a grid that needs no gradient, the channels are folded into the batch
    axis and the grid broadcast (a view, not a copy): every core works and the output is
    already ``(B, C, N, M)``. With one thread the plain call is faster (the weights are
    computed once for all channels); with a grid gradient folding would materialise ``C``
    grid gradients; GPUs parallelise over every output anyway.
    """
    work = src if src.dtype in (torch.float32, torch.float64) else src.float()
    grid = grid.to(work.dtype)
    kw = dict(mode=mode, padding_mode="zeros", align_corners=True)
    B, C, Hs, Ws = work.shape
    if (
        grid.requires_grad
        or work.device.type != "cpu"
        or torch.get_num_threads() == 1
        or C == 1
        or B >= torch.get_num_threads()
    ):
        out = F.grid_sample(work, grid, **kw)
    else:
        N, M = grid.shape[1:3]
        outs = [
            F.grid_sample(work[i].reshape(C, 1, Hs, Ws), grid[i : i + 1].expand(C, N, M, 2), **kw)
            for i in range(B)
        ]
        out = outs[0].view(1, C, N, M) if B == 1 else torch.stack(outs).view(B, C, N, M)
    return out.to(src.dtype)


def finite_part(src: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
    """``src (B, C, H, W)`` with non-finite entries replaced by 0, and the ``(B, 1, H, W)`` float
    indicator of pixels with a non-finite channel (``None``: every entry is finite).

    On the CPU a finite ``src`` is returned as is after one reduction (no device to wait for); on
    other devices the cleaned copy and the indicator are always made, so no host synchronisation
    is added to a network's forward pass.
    """
    if src.device.type in _CHECKED_DEVICES and bool(torch.isfinite(src).all()):
        return src, None
    finite = torch.isfinite(src)
    bad = ~finite.all(1, keepdim=True)
    return torch.where(finite, src, torch.zeros((), dtype=src.dtype, device=src.device)), bad.to(
        torch.promote_types(src.dtype, torch.float32)
    )


def _weight_tolerance(dtype: torch.dtype) -> float:
    # bilinear weight below which a neighbour does not count (rounding of an on-pixel sample)
    return 1e3 * float(torch.finfo(dtype).eps)


def sample(
    src: torch.Tensor, xy: torch.Tensor, valid: torch.Tensor, *, mode: str, overwrite: bool = False
) -> tuple[torch.Tensor, torch.Tensor]:
    """Sample ``src`` at pixel coordinates (``overwrite``: see :func:`to_grid`).

    Args:
        src: ``(B, C, Hs, Ws)``.
        xy: ``(B, N, M, 2)`` pixel coordinates (any finite or non-finite values).
        valid: ``(B, N, M)`` bool, samples to keep (e.g. in front of the camera).
        mode: ``"bilinear"`` or ``"nearest"``.

    Returns:
        ``(B, C, N, M)`` samples (exactly 0 where invalid) and the ``(B, N, M)`` mask
        ``valid & in bounds`` and, where ``src`` has non-finite entries, ``& footprint finite``:
        a sample that gives a non-zero bilinear weight (nearest: the pixel) to a pixel with a
        NaN or inf channel is invalid (0, no gradient, no NaN anywhere).
    """
    height, width = src.shape[-2:]
    grid, mask = to_grid(xy, valid, height, width, mode=mode, overwrite=overwrite)
    src, bad = finite_part(src)
    if bad is not None:  # samples that give weight to a non-finite pixel: masked, moved outside
        hit = grid_sample(bad, grid.detach(), mode)[:, 0] > _weight_tolerance(
            bad.dtype
        )  # (B, N, M)
        mask = mask & ~hit
        grid = grid.masked_fill(hit[..., None], _OUTSIDE)
    out = grid_sample(src, grid, mode)
    if min(height, width) == 1:  # a 1-pixel axis maps every grid value to pixel 0: mask explicitly
        out = out * mask[:, None].to(out.dtype)
    return out, mask


def sample_map(
    values: torch.Tensor,
    values_valid: torch.Tensor,
    xy: torch.Tensor,
    valid: torch.Tensor,
    *,
    mode: str,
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
