"""Geometric cost volumes and reconstruction errors between two views (paper Eq. 2, 4, 5, 6)."""

from __future__ import annotations

import torch

from .checks import DTypeError, check_choice, check_shapes, full_precision
from .disparity import usable as valid_disparity
from .disparity import valid_planes
from .projection import check_two_view, project, ray_terms
from .warp import project_map, sample_rescaled, warp_by_disparity

__all__ = ["geometric_cost_volume", "photometric_error", "geometric_error"]


def _check_maps(disparity_ref, disparity_src, K_ref, K_src, src_T_ref, mode, **planes):
    specs = {
        "disparity_ref": (disparity_ref, "B 1 H W"),
        "disparity_src": (disparity_src, "B 1 Hs Ws"),
    }
    specs.update({name: (p, "B D") for name, p in planes.items()})
    dims = check_shapes(specs)
    check_two_view(
        K_ref,
        K_src,
        src_T_ref,
        dims,
        disparity_ref=disparity_ref,
        disparity_src=disparity_src,
        **planes,
    )
    check_choice("mode", mode, ("nearest", "bilinear"))


@full_precision
def geometric_cost_volume(
    disparity_ref: torch.Tensor,
    disparity_src: torch.Tensor,
    planes: torch.Tensor,
    K_ref: torch.Tensor,
    K_src: torch.Tensor,
    src_T_ref: torch.Tensor,
    *,
    sample_at: str = "estimate",
    mode: str = "nearest",
) -> tuple[torch.Tensor, torch.Tensor]:
    """The geometric cost volume ``V_g = [V_g^ref, V_g^src]`` (paper Eq. 2 and 4).

    ``V_g^ref(u, d_i) = |d_ref(u) - d_i|`` and ``V_g^src(u, d_i) = |d*_src(p) - d_i|`` where
    ``d*_src`` is the source map rescaled into the reference camera
    (:func:`mvsgeom.rescale_disparity`) and ``p`` is

    * ``sample_at="estimate"``: ``pi_src(u, d_ref(u))``, as the paper writes it, or
    * ``sample_at="plane"``: ``pi_src(u, d_i)``, as the authors' release computes it.

    Convention:
        Entries without an estimate (missing reference or source disparity, behind a
        camera, out of the source image) are 0 and flagged ``False`` in the mask; so are all
        entries of a negative or non-finite (NaN, inf) plane, as in :func:`mvsgeom.plane_sweep`.
        Nothing is normalised; the release divides by ``interval * D``. Non-finite or
        non-pinhole intrinsics and non-rigid poses raise ``ValueError`` naming the argument.

    Args:
        disparity_ref: ``(B, 1, H, W)``; disparity_src: ``(B, 1, Hs, Ws)``.
        planes: ``(B, D)``.
        K_ref, K_src: ``(B, 3, 3)`` of the two maps' grids; src_T_ref: ``(B, 4, 4)``.
        sample_at: ``"estimate"`` or ``"plane"``.
        mode: how ``d*_src`` is sampled: ``"nearest"`` or ``"bilinear"`` (valid only where all
            contributing source pixels have an estimate).

    Returns:
        ``volume`` ``(B, 2, D, H, W)`` and ``mask`` ``(B, 2, D, H, W)`` bool.

    Example:
        >>> K = torch.tensor([[[40.0, 0, 15.5], [0, 40.0, 11.5], [0, 0, 1]]])
        >>> d = torch.full((1, 1, 24, 32), 0.5)
        >>> planes = torch.linspace(0.1, 0.9, 9)[None]
        >>> vol, mask = geometric_cost_volume(d, d, planes, K, K, torch.eye(4)[None])
        >>> vol.shape, int(vol[0, 1, :, 0, 0].argmin())
        (torch.Size([1, 2, 9, 24, 32]), 4)
    """
    _check_maps(disparity_ref, disparity_src, K_ref, K_src, src_T_ref, mode, planes=planes)
    check_choice("sample_at", sample_at, ("estimate", "plane"))
    B, _, H, W = disparity_ref.shape
    D = planes.shape[1]
    usable = valid_planes(planes)  # (B, D): negative / non-finite planes are no hypotheses
    plane_ok = usable[:, :, None, None]  # (B, D, 1, 1)
    d_i = torch.where(
        plane_ok, planes[:, :, None, None], torch.zeros_like(planes[:, :, None, None])
    )
    ref_ok = valid_disparity(disparity_ref)  # (B, 1, H, W)
    ref_clean = torch.where(ref_ok, disparity_ref, torch.zeros_like(disparity_ref))
    v_ref = (ref_clean - d_i).abs()  # (B, D, H, W)
    m_ref = ref_ok & plane_ok  # (B, D, H, W)
    if sample_at == "estimate":
        xy, _, ok = project_map(disparity_ref, K_ref, K_src, src_T_ref)  # (B, H, W, 2)
        s, s_ok = sample_rescaled(
            disparity_src, xy, ok, K_ref, K_src, src_T_ref, mode=mode
        )  # (B, 1, H, W)
        v_src = (s - d_i).abs()  # (B, D, H, W)
        m_src = s_ok[:, None] & plane_ok
    else:
        Au, b = ray_terms(K_ref, K_src, src_T_ref, H, W)
        xy, _, ok = project(Au, b, planes[..., None], usable[..., None])  # (B, D, H*W, 2)
        s, s_ok = sample_rescaled(
            disparity_src, xy, ok, K_ref, K_src, src_T_ref, mode=mode
        )  # (B, 1, D, H*W)
        v_src = (s[:, 0].reshape(B, D, H, W) - d_i).abs()
        m_src = s_ok.reshape(B, D, H, W)
    volume = torch.stack([v_ref, v_src], 1)  # (B, 2, D, H, W)
    mask = torch.stack([m_ref, m_src], 1)
    return torch.where(mask, volume, torch.zeros_like(volume)), mask


@full_precision
def photometric_error(
    ref: torch.Tensor,
    src: torch.Tensor,
    disparity_ref: torch.Tensor,
    K_ref: torch.Tensor,
    K_src: torch.Tensor,
    src_T_ref: torch.Tensor,
    *,
    mode: str = "bilinear",
) -> tuple[torch.Tensor, torch.Tensor]:
    """Photometric reconstruction error ``e_p = |src(pi_src(u, d_ref(u))) - ref(u)|`` (Eq. 5).

    Args:
        ref: ``(B, C, H, W)`` reference image or features.
        src: ``(B, C, Hs, Ws)`` source image or features.
        disparity_ref: ``(B, 1, H, W)``.
        K_ref, K_src: ``(B, 3, 3)``; src_T_ref: ``(B, 4, 4)``.
        mode: sampling of ``src``: ``"bilinear"`` or ``"nearest"``.

    Returns:
        ``e_p`` ``(B, C, H, W)`` (0 where invalid) and ``mask`` ``(B, 1, H, W)`` bool: invalid
        where the warp is (see :func:`mvsgeom.warp_by_disparity`; a source sample touching a
        NaN/inf pixel included) and where the reference pixel has a NaN/inf channel; invalid
        entries pass no gradient.

    Raises:
        ValueError: for NaN/inf, singular or non-pinhole ``K_ref``/``K_src`` and a
            non-rigid ``src_T_ref``, naming the argument.
        DTypeError: for ``ref`` and ``src`` of different dtypes.

    Example:
        >>> K = torch.tensor([[[40.0, 0, 15.5], [0, 40.0, 11.5], [0, 0, 1]]])
        >>> img = torch.rand(1, 3, 24, 32)
        >>> e, m = photometric_error(img, img, torch.ones(1, 1, 24, 32), K, K, torch.eye(4)[None])
        >>> bool(e.max() < 1e-5)
        True
    """
    check_shapes(
        {
            "ref": (ref, "B C H W"),
            "src": (src, "B C Hs Ws"),
            "disparity_ref": (disparity_ref, "B 1 H W"),
        }
    )
    if ref.dtype != src.dtype:
        raise DTypeError(f"ref, src: dtypes differ ({ref.dtype} vs {src.dtype})")
    warped, mask = warp_by_disparity(src, disparity_ref, K_ref, K_src, src_T_ref, mode=mode)
    finite = torch.isfinite(
        ref
    )  # a non-finite reference pixel is a hole, as a non-finite source one
    mask = mask & finite.all(1, keepdim=True)
    err = (warped - torch.where(finite, ref, torch.zeros_like(ref))).abs()
    return torch.where(mask, err, torch.zeros_like(err)), mask


@full_precision
def geometric_error(
    disparity_ref: torch.Tensor,
    disparity_src: torch.Tensor,
    K_ref: torch.Tensor,
    K_src: torch.Tensor,
    src_T_ref: torch.Tensor,
    *,
    mode: str = "nearest",
) -> tuple[torch.Tensor, torch.Tensor]:
    """Geometric reconstruction error ``e_g = |d*_src(pi_src(u, d_ref(u))) - d_ref(u)|`` (Eq. 6).

    Args:
        disparity_ref: ``(B, 1, H, W)``; disparity_src: ``(B, 1, Hs, Ws)``.
        K_ref, K_src: ``(B, 3, 3)``; src_T_ref: ``(B, 4, 4)``.
        mode: sampling of ``d*_src``: ``"nearest"`` (default) or ``"bilinear"`` (valid only
            where all contributing source pixels have an estimate).

    Returns:
        ``e_g`` ``(B, 1, H, W)`` in reference disparity units (0 where invalid) and ``mask``.

    Raises:
        ValueError: for NaN/inf, singular or non-pinhole ``K_ref``/``K_src`` and a
            non-rigid ``src_T_ref``, naming the argument.

    Example:
        >>> K = torch.tensor([[[40.0, 0, 15.5], [0, 40.0, 11.5], [0, 0, 1]]])
        >>> d = torch.full((1, 1, 24, 32), 0.5)
        >>> e, m = geometric_error(d, d, K, K, torch.eye(4)[None])
        >>> float(e.abs().max()), bool(m.all())
        (0.0, True)
    """
    _check_maps(disparity_ref, disparity_src, K_ref, K_src, src_T_ref, mode)
    xy, _, ok = project_map(disparity_ref, K_ref, K_src, src_T_ref)
    s, s_ok = sample_rescaled(
        disparity_src, xy, ok, K_ref, K_src, src_T_ref, mode=mode
    )  # (B, 1, H, W)
    err = (s - disparity_ref).abs()
    mask = s_ok[:, None]
    return torch.where(mask, err, torch.zeros_like(err)), mask
