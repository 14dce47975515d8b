"""Per-pixel warps by a disparity map, and disparity rescaling between cameras (paper Eq. 3)."""

from __future__ import annotations

import torch
from kornia.geometry.linalg import inverse_transformation

from .checks import check_shapes, full_precision, is_empty
from ._sampling import sample, sample_map
from .disparity import usable as valid_disparity
from .projection import check_two_view, check_warp, project, ray_terms

__all__ = ["warp_by_disparity", "rescale_disparity"]


def project_map(
    disparity_ref: torch.Tensor, K_ref: torch.Tensor, K_src: torch.Tensor, src_T_ref: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``pi_src(u, d_ref(u))`` for a ``(B, 1, H, W)`` map.

    Returns:
        ``xy (B, H, W, 2)``, ``disparity_src (B, 1, H, W)`` and ``ok (B, H, W)`` bool
        (estimate present and in front of the source camera).
    """
    B, _, H, W = disparity_ref.shape
    Au, b = ray_terms(K_ref, K_src, src_T_ref, H, W)
    d = disparity_ref.reshape(B, 1, H * W)
    xy, d_src, ok = project(Au, b, d, valid_disparity(d))  # (B, 1, H*W, ...)
    return xy.reshape(B, H, W, 2), d_src.reshape(B, 1, H, W), ok.reshape(B, H, W)


@full_precision
def warp_by_disparity(
    src: torch.Tensor,
    disparity_ref: torch.Tensor,
    K_ref: torch.Tensor,
    K_src: torch.Tensor,
    src_T_ref: torch.Tensor,
    *,
    mode: str = "bilinear",
) -> tuple[torch.Tensor, torch.Tensor]:
    """Sample ``src`` at ``pi_src(u, d_ref(u))`` for every reference pixel ``u``.

    Convention:
        ``disparity_ref`` entries ``<= 0`` or non-finite mean "no estimate" and give masked
        zeros. The source image may have another size than the reference map. A source pixel
        with a NaN/inf channel is a hole: samples that give it weight are masked zeros with no
        gradient. ``B``, ``C``, ``H`` or ``W`` = 0 give empty outputs of the right shape, an
        empty source (``Hs`` or ``Ws`` = 0) all-masked zeros.

    Args:
        src: ``(B, C, Hs, Ws)`` source image or features.
        disparity_ref: ``(B, 1, H, W)`` reference disparity map.
        K_ref: ``(B, 3, 3)``; K_src: ``(B, 3, 3)``; src_T_ref: ``(B, 4, 4)``.
        mode: ``"bilinear"`` or ``"nearest"``.

    Returns:
        ``warped`` ``(B, C, H, W)`` and ``mask`` ``(B, 1, H, W)`` bool.

    Raises:
        ValueError: for NaN/inf, singular or non-pinhole ``K_ref``/``K_src`` and a
            non-rigid ``src_T_ref``, naming the argument.

    Example:
        >>> K = torch.tensor([[[40.0, 0, 15.5], [0, 40.0, 11.5], [0, 0, 1]]])
        >>> src = torch.rand(1, 3, 24, 32)
        >>> warped, mask = warp_by_disparity(src, torch.full((1, 1, 24, 32), 0.5), K, K, torch.eye(4)[None])
        >>> torch.allclose(warped, src, atol=1e-5), bool(mask.all())
        (True, True)
    """
    check_warp(src, K_ref, K_src, src_T_ref, mode, disparity_ref=(disparity_ref, "B 1 H W"))
    (B, C, Hs, Ws), (H, W) = src.shape, disparity_ref.shape[-2:]
    if is_empty(B, C, H, W, Hs, Ws):  # empty output, or an empty source: all masked zeros
        return src.new_zeros(B, C, H, W), torch.zeros(
            B, 1, H, W, dtype=torch.bool, device=src.device
        )
    xy, _, ok = project_map(disparity_ref, K_ref, K_src, src_T_ref)
    warped, mask = sample(src, xy, ok, mode=mode)  # (B, C, H, W), (B, H, W)
    return warped, mask[:, None]


@full_precision
def rescale_disparity(
    disparity_src: torch.Tensor, K_ref: torch.Tensor, K_src: torch.Tensor, src_T_ref: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Express a source disparity map as reference-camera disparity, on the source grid (Eq. 3).

    For a source pixel ``u_s`` with disparity ``d_s``, the 3-D point it sees has reference
    disparity ``d_s / h'_z`` with ``h' = K_ref R' K_src^-1 u_s + d_s K_ref t'`` and
    ``[R' | t'] = ref_T_src``: the projection of :mod:`mvsgeom.core.projection` with the roles of
    the cameras swapped (the paper's ``(u^T, 1)^T`` read as ``(x, y, 1, d_s)``).

    Args:
        disparity_src: ``(B, 1, Hs, Ws)`` source disparity map (``<= 0`` / non-finite: none).
        K_ref: ``(B, 3, 3)``; K_src: ``(B, 3, 3)`` (of the source map's grid);
        src_T_ref: ``(B, 4, 4)``.

    Returns:
        ``disparity`` ``(B, 1, Hs, Ws)`` in the reference camera and ``mask``
        ``(B, 1, Hs, Ws)`` bool (estimate present and the point in front of the reference).

    Raises:
        ValueError: for NaN/inf, singular or non-pinhole ``K_ref``/``K_src`` and a
            non-rigid ``src_T_ref`` (a scaled rotation would silently rescale every
            disparity), naming the argument.

    Example:
        >>> K = torch.tensor([[[40.0, 0, 15.5], [0, 40.0, 11.5], [0, 0, 1]]])
        >>> src_T_ref = torch.eye(4)[None].clone(); src_T_ref[0, 2, 3] = -1.0  # source 1 ahead
        >>> d, ok = rescale_disparity(torch.full((1, 1, 24, 32), 0.25), K, K, src_T_ref)
        >>> round(float(d[0, 0, 0, 0]), 6)  # z_src = 4 -> z_ref = 5
        0.2
    """
    dims = check_shapes({"disparity_src": (disparity_src, "B 1 Hs Ws")})
    check_two_view(K_ref, K_src, src_T_ref, dims, disparity_src=disparity_src)
    return _rescale(disparity_src, K_ref, K_src, src_T_ref)


def _rescale(disparity_src, K_ref, K_src, src_T_ref):
    """:func:`rescale_disparity` without validation (for inputs a public caller checked)."""
    ref_T_src = inverse_transformation(src_T_ref)
    _, d_ref, ok = project_map(disparity_src, K_src, K_ref, ref_T_src)
    return d_ref, ok[:, None]


def sample_rescaled(
    disparity_src: torch.Tensor,
    xy: torch.Tensor,
    ok: torch.Tensor,
    K_ref: torch.Tensor,
    K_src: torch.Tensor,
    src_T_ref: torch.Tensor,
    *,
    mode: str,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``d*_src`` sampled at source pixels ``xy (B, N, M, 2)``: ``(B, 1, N, M)`` and mask ``(B, N, M)``
    (unvalidated: the public caller checked the cameras)."""
    d_star, d_ok = _rescale(disparity_src, K_ref, K_src, src_T_ref)
    return sample_map(d_star, d_ok, xy, ok, mode=mode)
