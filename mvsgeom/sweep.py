"""Plane-sweep warping of source features onto the reference's fronto-parallel planes."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from einops import rearrange
from kornia.geometry.conversions import normalize_pixel_coordinates

from .checks import ShapeError, check_choice, check_floating, check_shapes, full_precision, is_empty
from ._sampling import _OUTSIDE, bounds_tolerance, in_bounds
from .projection import check_two_view, project, ray_terms

__all__ = ["plane_sweep"]


@full_precision
def plane_sweep(
    src: torch.Tensor,
    planes: torch.Tensor,
    K_ref: torch.Tensor,
    K_src: torch.Tensor,
    src_T_ref: torch.Tensor,
    *,
    ref_size: tuple[int, int] | None = None,
    chunk: int | None = None,
    mode: str = "bilinear",
) -> tuple[torch.Tensor, torch.Tensor]:
    """Warp source features onto the reference camera's planes of constant disparity.

    For every reference pixel ``u`` and plane ``d_i`` the output holds
    ``src(pi_src(u, d_i))`` (see :mod:`mvsgeom.projection`), sampled bilinearly with
    integer pixel centres. One ``grid_sample`` call per chunk writes straight into the
    ``(B, C, D, H, W)`` layout, so nothing is permuted or copied afterwards.

    Convention:
        ``K_ref`` describes the reference grid of size ``ref_size`` and ``K_src`` the grid of
        ``src``; the two may differ (e.g. features at another stride). Invalid samples
        (behind the source camera, out of its image, negative or non-finite planes) are 0
        and pass no gradient. ``d = 0`` is the plane at infinity and is valid. Empty inputs
        (``B``, ``C``, ``D``, ``H`` or ``W`` = 0) give empty outputs; an empty source image
        (``Hs`` or ``Ws`` = 0) gives all-masked zeros. Non-finite or non-pinhole intrinsics
        and non-rigid poses raise ``ValueError`` naming the argument.

    Args:
        src: ``(B, C, Hs, Ws)`` source features. float16/bfloat16 features are sampled in
            float32 (a half-precision grid misplaces samples) and returned in their dtype;
            use ``chunk`` to bound the float32 working copy. The geometry is computed in the
            dtype of ``K_ref``.
        planes: ``(B, D)`` disparities in the reference camera.
        K_ref: ``(B, 3, 3)`` intrinsics of the reference grid.
        K_src: ``(B, 3, 3)`` intrinsics of ``src``.
        src_T_ref: ``(B, 4, 4)`` reference-to-source rigid transform.
        ref_size: ``(H, W)`` of the reference grid; defaults to ``(Hs, Ws)``.
        chunk: planes warped per ``grid_sample`` call; bounds the working memory to the
            output plus ``chunk / D`` of it. ``None`` warps all planes at once.
        mode: ``"bilinear"`` or ``"nearest"``.

    Returns:
        ``warped`` ``(B, C, D, H, W)`` and ``mask`` ``(B, D, H, W)`` bool.

    Example:
        >>> K = torch.tensor([[[40.0, 0, 15.5], [0, 40.0, 11.5], [0, 0, 1]]])
        >>> src = torch.rand(1, 8, 24, 32)
        >>> planes = torch.linspace(0.0, 1.0, 16)[None]
        >>> warped, mask = plane_sweep(src, planes, K, K, torch.eye(4)[None])
        >>> warped.shape, torch.allclose(warped[:, :, 5], src, atol=1e-5)
        (torch.Size([1, 8, 16, 24, 32]), True)
    """
    dims = check_shapes({"src": (src, "B C Hs Ws"), "planes": (planes, "B D")})
    check_two_view(K_ref, K_src, src_T_ref, dims)
    check_floating(planes=planes, K_ref=K_ref, K_src=K_src, src_T_ref=src_T_ref)
    if not src.is_floating_point():
        raise ShapeError(f"src: expected a floating-point tensor, got dtype {src.dtype}")
    check_choice("mode", mode, ("bilinear", "nearest"))
    H, W = _size(ref_size, src)
    B, C = src.shape[:2]
    D = planes.shape[1]
    if chunk is not None and (not isinstance(chunk, int) or chunk < 1):
        raise ValueError(f"chunk: expected a positive int or None, got {chunk!r}")
    Hs, Ws = src.shape[-2:]
    if is_empty(B, C, D, H, W, Hs, Ws):  # empty output, or an empty source: all masked zeros
        return src.new_zeros(B, C, D, H, W), torch.zeros(B, D, H, W, dtype=torch.bool, device=src.device)
    # fold the pixel -> grid_sample normalisation into K_src, so h / h_z is the grid itself;
    # nearest projects to pixels: its half-open border x < W - 0.5 is not exact in grid units
    K_grid = K_src if mode == "nearest" else _normalizing(Hs, Ws, K_src) @ K_src
    Au, b = ray_terms(K_ref, K_grid, src_T_ref, H, W)
    usable = torch.isfinite(planes) & (planes >= 0)
    if chunk is None or chunk >= D:
        return _sweep(src, planes, usable, Au, b, H, W, mode)
    warped = src.new_empty(B, C, D, H, W)
    mask = torch.empty(B, D, H, W, dtype=torch.bool, device=src.device)
    for s in range(0, D, chunk):
        e = min(s + chunk, D)
        warped[:, :, s:e], mask[:, s:e] = _sweep(src, planes[:, s:e], usable[:, s:e], Au, b, H, W, mode)
    return warped, mask


def _affine(size: int) -> tuple[float, float]:
    """Scale and offset from pixels to ``grid_sample``'s ``[-1, 1]`` (``align_corners=True``)."""
    return (2.0 / (size - 1), -1.0) if size > 1 else (1.0, 0.0)


def _normalizing(height: int, width: int, like: torch.Tensor) -> torch.Tensor:
    """``(3, 3)`` map from pixel coordinates to normalised grid coordinates."""
    (sx, ox), (sy, oy) = _affine(width), _affine(height)
    return torch.tensor([[sx, 0.0, ox], [0.0, sy, oy], [0.0, 0.0, 1.0]], dtype=like.dtype, device=like.device)


def _inside(g: torch.Tensor, size: int) -> torch.Tensor:
    """Bilinear bounds test in grid units: pixels ``[0, size - 1]``, with a rounding tolerance
    of :func:`mvsgeom._sampling.bounds_tolerance` pixels."""
    s, o = _affine(size)
    tol = bounds_tolerance(g.dtype) * s
    return (g >= o - tol) & (g <= s * (size - 1) + o + tol)


def _size(ref_size: tuple[int, int] | None, src: torch.Tensor) -> tuple[int, int]:
    if ref_size is None:
        return tuple(src.shape[-2:])
    if len(ref_size) != 2 or any(not isinstance(s, int) or s < 1 for s in ref_size):
        raise ValueError(f"ref_size: expected (H, W) positive ints, got {ref_size!r}")
    return tuple(ref_size)


def _clamp(g: torch.Tensor, size: int) -> torch.Tensor:
    s, o = _affine(size)
    return g.clamp(o, s * (size - 1) + o)


def _sweep(src, planes, usable, Au, b, H, W, mode):
    """Warp one chunk of planes: ``(B, C, d, H, W)`` and ``(B, d, H, W)``.

    ``Au`` and ``b`` carry the normalisation, so the projection yields grid coordinates;
    the bilinear bounds test is done on them (``|g| <= 1``); nearest ``Au, b`` yield pixels.
    """
    B, C, Hs, Ws = src.shape
    d = planes.shape[1]
    grid, _, front = project(Au, b, planes[..., None], usable[..., None])  # (B, d, H*W, 2)
    if mode == "nearest":  # pixels: the bounds of warp_by_disparity, then grid units
        mask = front & in_bounds(grid, Hs, Ws, mode)
        grid = normalize_pixel_coordinates(grid, Hs, Ws)
    else:
        mask = front & _inside(grid[..., 0], Ws) & _inside(grid[..., 1], Hs)
    # in-bounds samples land on the image: bilinear ones within the rounding tolerance of the
    # border, nearest ones that the grid's rounding would push to the pixel past the border
    gx, gy = grid.unbind(-1)
    grid = torch.stack([_clamp(gx, Ws), _clamp(gy, Hs)], -1)
    # half-precision features are sampled in float32: a float16 grid would misplace samples by
    # up to ~0.1 pixel on a 1000-pixel-wide image
    work = src if src.dtype in (torch.float32, torch.float64) else src.float()
    grid = torch.where(mask[..., None], grid, torch.full_like(grid, _OUTSIDE)).to(work.dtype)
    grid = rearrange(grid, "b d (h w) two -> b (d h) w two", h=H, w=W)
    out = _grid_sample(work, grid, mode).to(src.dtype)  # (B, C, d*H, W)
    if min(Hs, Ws) == 1:  # a 1-pixel axis maps every grid value to pixel 0: mask explicitly
        out = out * mask.view(B, 1, d * H, W).to(out.dtype)
    return out.view(B, C, d, H, W), mask.view(B, d, H, W)


def _grid_sample(src: torch.Tensor, grid: torch.Tensor, mode: str) -> torch.Tensor:
    """``grid_sample`` of ``(B, C, Hs, Ws)`` at ``(B, N, M, 2)``, zero padding, corner aligned.

    CPU ``grid_sample`` parallelises over the batch axis only. On the CPU, when the grid
    needs no gradient, the channels are folded into the batch axis and the grid broadcast (a
    view, not a copy): every core works and the output is already ``(B, C, N, M)``. With a
    grid gradient this would materialise ``C`` grid gradients, and GPUs parallelise over every
    output anyway, so there the plain call is used.
    """
    kw = dict(mode=mode, padding_mode="zeros", align_corners=True)
    if grid.requires_grad or src.device.type != "cpu":
        return F.grid_sample(src, grid, **kw)
    B, C, Hs, Ws = src.shape
    N, M = grid.shape[1:3]
    outs = [F.grid_sample(src[i].reshape(C, 1, Hs, Ws), grid[i : i + 1].expand(C, N, M, 2), **kw) for i in range(B)]
    return outs[0].view(1, C, N, M) if B == 1 else torch.stack(outs).view(B, C, N, M)
