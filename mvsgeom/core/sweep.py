"""Plane-sweep warping of source features onto the reference's fronto-parallel planes."""

from __future__ import annotations

import torch

from .checks import full_precision, is_empty
from ._sampling import sample
from .disparity import valid_planes
from .projection import check_warp, project_planes, ray_terms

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
    ``src(pi_src(u, d_i))`` (see :mod:`mvsgeom.core.projection`), sampled bilinearly with
    integer pixel centres (the bounds and sampling rules of :mod:`mvsgeom.core.warp`). One
    ``grid_sample`` call per chunk writes straight into the ``(B, C, D, H, W)`` layout, so
    nothing is permuted or copied afterwards.

    Convention:
        ``K_ref`` describes the reference grid of size ``ref_size`` and ``K_src`` the grid of
        ``src``; the two may differ (e.g. features at another stride). Invalid samples
        (behind the source camera, out of its image, negative or non-finite planes, or
        giving bilinear weight to a source pixel with a NaN/inf channel) are 0 and pass no
        gradient. ``d = 0`` is the plane at infinity and is valid.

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
    check_warp(src, K_ref, K_src, src_T_ref, mode, planes=(planes, "B D"))
    H, W = _size(ref_size, src)
    B, C = src.shape[:2]
    D = planes.shape[1]
    if chunk is not None and (not isinstance(chunk, int) or chunk < 1):
        raise ValueError(f"chunk: expected a positive int or None, got {chunk!r}")
    Hs, Ws = src.shape[-2:]
    if is_empty(B, C, D, H, W, Hs, Ws):  # empty output, or an empty source: all masked zeros
        return src.new_zeros(B, C, D, H, W), torch.zeros(
            B, D, H, W, dtype=torch.bool, device=src.device
        )
    Au, b = ray_terms(K_ref, K_src, src_T_ref, H, W)
    usable = valid_planes(planes)
    if chunk is None or chunk >= D:
        return _sweep(src, planes, usable, Au, b, H, W, mode)
    warped = src.new_empty(B, C, D, H, W)
    mask = torch.empty(B, D, H, W, dtype=torch.bool, device=src.device)
    for s in range(0, D, chunk):
        e = min(s + chunk, D)
        warped[:, :, s:e], mask[:, s:e] = _sweep(
            src, planes[:, s:e], usable[:, s:e], Au, b, H, W, mode
        )
    return warped, mask


def _size(ref_size: tuple[int, int] | None, src: torch.Tensor) -> tuple[int, int]:
    if ref_size is None:
        return tuple(src.shape[-2:])
    if len(ref_size) != 2 or any(not isinstance(s, int) or s < 1 for s in ref_size):
        raise ValueError(f"ref_size: expected (H, W) positive ints, got {ref_size!r}")
    return tuple(ref_size)


def _sweep(src, planes, usable, Au, b, H, W, mode):
    """Warp one chunk of planes: ``(B, C, d, H, W)`` and ``(B, d, H, W)``.

    The ``(B, d, H*W, 2)`` pixel coordinates are viewed as one ``(B, d*H, W)`` grid, so one
    sampling call writes straight into the output layout.
    """
    B, C = src.shape[:2]
    d = planes.shape[1]
    xy, front = project_planes(Au, b, planes, usable)  # (B, d, H*W, 2), (B, d, H*W)
    out, mask = sample(
        src, xy.view(B, d * H, W, 2), front.view(B, d * H, W), mode=mode, overwrite=True
    )
    return out.view(B, C, d, H, W), mask.view(B, d, H, W)
