"""The one projection: reference pixel + reference disparity -> source pixel.

Convention:
    For a reference pixel ``u = (x, y, 1)`` and disparity ``d`` (``1/z``), with
    ``src_T_ref = [R | t]``::

        h = A u + d b,    A = K_src R K_ref^-1,    b = K_src t

    The source pixel is ``(h_x / h_z, h_y / h_z)``; the point is in front of the source
    camera iff ``h_z > 0``; its disparity in the source camera is ``d / h_z``. ``d = 0`` is
    the plane at infinity (``h = A u``, the rotation-only homography) and needs no special
    case. Plane sweeps (one ``d`` per plane) and per-pixel warps (``d`` from a map) are the
    same formula.
"""

from __future__ import annotations

import torch
from kornia.geometry import create_meshgrid

from .checks import (
    DTypeError,
    ShapeError,
    check_choice,
    check_floating,
    check_intrinsics,
    check_rigid,
    check_shapes,
    full_precision,
)
from .disparity import valid_planes

__all__ = ["project_disparity"]


def pixel_grid(height: int, width: int, like: torch.Tensor) -> torch.Tensor:
    """Homogeneous pixel centres ``(3, H * W)``: rows x, y, 1 (x fastest)."""
    xy = create_meshgrid(
        height, width, normalized_coordinates=False, device=like.device, dtype=like.dtype
    )
    xy = xy.reshape(-1, 2).T  # (2, H*W)
    return torch.cat([xy, torch.ones_like(xy[:1])], 0)


@full_precision
def ray_terms(
    K_ref: torch.Tensor, K_src: torch.Tensor, src_T_ref: torch.Tensor, height: int, width: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """``A u`` for every reference pixel ``(B, 3, H*W)`` and ``b = K_src t`` ``(B, 3)``."""
    R, t = src_T_ref[:, :3, :3], src_T_ref[:, :3, 3]
    A = K_src @ R @ torch.linalg.inv(K_ref)  # (B, 3, 3)
    Au = A @ pixel_grid(height, width, K_ref)  # (B, 3, H*W)
    b = (K_src @ t[..., None])[..., 0]  # (B, 3)
    return Au, b


def _front_eps(dtype: torch.dtype) -> float:
    # smallest h_z treated as "in front": keeps h_xy / h_z finite in the dtype
    return float(torch.finfo(dtype).tiny) ** 0.5


def project(
    Au: torch.Tensor, b: torch.Tensor, disparity: torch.Tensor, usable: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Core of the projection on flattened pixels.

    Args:
        Au: ``(B, 3, P)``; b: ``(B, 3)``.
        disparity: ``(B, D, P)`` or ``(B, D, 1)`` hypotheses.
        usable: bool, same shape as ``disparity``: hypotheses to project at all.

    Returns:
        ``xy (B, D, P, 2)``, ``disparity_src (B, D, P)``, ``in_front (B, D, P)``; entries
        that are not ``usable & in front`` hold 0 and pass no gradient.
    """
    d = torch.where(usable, disparity, torch.zeros_like(disparity))
    hx, hy, hz = (Au[:, i : i + 1] + d * b[:, i, None, None] for i in range(3))  # (B, D, P) each
    in_front = usable & (hz > _front_eps(hz.dtype))
    inv_z = torch.where(
        in_front, 1 / torch.where(in_front, hz, torch.ones_like(hz)), torch.zeros_like(hz)
    )
    xy = torch.stack([hx * inv_z, hy * inv_z], -1)  # (B, D, P, 2), 0 where not in front
    return xy, d * inv_z, in_front


def project_planes(
    Au: torch.Tensor, b: torch.Tensor, planes: torch.Tensor, usable: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`project` of fronto-parallel planes ``(B, d)``: ``xy (B, d, P, 2)`` and ``in_front (B, d, P)``.

    Without gradients the same formula is evaluated straight into the ``xy`` buffer (a
    third of the passes); entries not in front then hold anything (NaN included) and must
    be masked by ``in_front``. With gradients it is :func:`project` itself.
    """
    if torch.is_grad_enabled() and (Au.requires_grad or b.requires_grad or planes.requires_grad):
        xy, _, front = project(Au, b, planes[..., None], usable[..., None])
        return xy, front
    d = torch.where(usable, planes, torch.zeros_like(planes))[..., None]  # (B, d, 1)
    hz = torch.addcmul(Au[:, 2:3], d, b[:, 2, None, None])  # (B, d, P)
    front = hz > _front_eps(hz.dtype)
    front &= usable[..., None]
    inv_z = hz.reciprocal_()
    xy = torch.empty(*hz.shape, 2, dtype=hz.dtype, device=hz.device)
    for i in range(2):
        torch.mul(torch.addcmul(Au[:, i : i + 1], d, b[:, i, None, None]), inv_z, out=xy[..., i])
    return xy, front


def check_two_view(
    K_ref: torch.Tensor,
    K_src: torch.Tensor,
    src_T_ref: torch.Tensor,
    dims: dict[str, int] | None = None,
    **tensors: torch.Tensor,
) -> dict[str, int]:
    """Validate the ``(K_ref, K_src, src_T_ref)`` triple shared by every two-view op.

    Shapes (``B`` bound with ``dims``), one floating dtype and device over the triple and the
    other ``tensors`` of the op (shapes checked by the caller), and the values: pinhole
    intrinsics, a rigid pose (two host syncs; skipped while the checks are off, see
    :mod:`mvsgeom.core.checks`).
    """
    dims = check_shapes(
        {"K_ref": (K_ref, "B 3 3"), "K_src": (K_src, "B 3 3"), "src_T_ref": (src_T_ref, "B 4 4")},
        dims=dims,
    )
    check_floating(K_ref=K_ref, K_src=K_src, src_T_ref=src_T_ref, **tensors)
    check_intrinsics(K_ref=K_ref, K_src=K_src)
    check_rigid(src_T_ref=src_T_ref)
    return dims


def check_warp(
    src: torch.Tensor,
    K_ref: torch.Tensor,
    K_src: torch.Tensor,
    src_T_ref: torch.Tensor,
    mode: str,
    **by: tuple[torch.Tensor, str],
) -> dict[str, int]:
    """Validate a warp of ``src (B, C, Hs, Ws)`` by ``by`` (name: (tensor, pattern)), e.g. the
    planes of a sweep: their shapes, then :func:`check_two_view` (``src`` may have its own
    floating dtype: half-precision features are sampled in float32)."""
    dims = check_shapes({"src": (src, "B C Hs Ws"), **by})
    check_two_view(K_ref, K_src, src_T_ref, dims, **{name: x for name, (x, _) in by.items()})
    if not src.is_floating_point():
        raise DTypeError(f"src: expected a floating-point tensor, got dtype {src.dtype}")
    check_choice("mode", mode, ("bilinear", "nearest"))
    return dims


@full_precision
def project_disparity(
    disparity: torch.Tensor,
    K_ref: torch.Tensor,
    K_src: torch.Tensor,
    src_T_ref: torch.Tensor,
    *,
    size: tuple[int, int] | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Project reference-grid disparity hypotheses into the source camera (``pi_src``).

    Args:
        disparity: ``(B, D)`` fronto-parallel planes (then ``size`` gives the reference grid)
            or ``(B, D, H, W)`` per-pixel hypotheses. ``0`` is the plane at infinity;
            negative or non-finite hypotheses are invalid.
        K_ref: ``(B, 3, 3)`` reference intrinsics.
        K_src: ``(B, 3, 3)`` source intrinsics.
        src_T_ref: ``(B, 4, 4)`` reference-to-source rigid transform.
        size: ``(H, W)`` of the reference grid, required for ``(B, D)`` planes.

    Returns:
        ``xy`` ``(B, D, H, W, 2)`` source pixel coordinates, ``disparity_src``
        ``(B, D, H, W)`` the hypotheses' disparities in the source camera, and ``in_front``
        ``(B, D, H, W)`` bool. Entries not in front hold 0. Bounds are not checked here.

    Raises:
        ValueError: for NaN/inf, singular or non-pinhole ``K_ref``/``K_src`` and a
            non-rigid ``src_T_ref``, naming the argument.

    Example:
        >>> K = torch.tensor([[[50.0, 0, 15.5], [0, 50.0, 11.5], [0, 0, 1]]])
        >>> T = torch.eye(4)[None]
        >>> xy, d_src, ok = project_disparity(torch.tensor([[0.5]]), K, K, T, size=(24, 32))
        >>> xy.shape, bool(ok.all()), float(xy[0, 0, 3, 7, 0])
        (torch.Size([1, 1, 24, 32, 2]), True, 7.0)
    """
    if disparity.ndim == 2:
        dims = check_shapes({"disparity": (disparity, "B D")})
        if size is None:
            raise ValueError(
                "size: required (H, W) of the reference grid when disparity is (B, D) planes"
            )
        H, W = size
        d = disparity[..., None]  # (B, D, 1)
    elif disparity.ndim == 4:
        dims = check_shapes({"disparity": (disparity, "B D H W")})
        H, W = disparity.shape[-2:]
        if size is not None and tuple(size) != (H, W):
            raise ValueError(f"size: {tuple(size)} disagrees with disparity's grid {(H, W)}")
        d = disparity.flatten(2)  # (B, D, H*W)
    else:
        raise ShapeError(
            f"disparity: expected shape (B, D) or (B, D, H, W), got {tuple(disparity.shape)}"
        )
    check_two_view(K_ref, K_src, src_T_ref, dims, disparity=disparity)
    Au, b = ray_terms(K_ref, K_src, src_T_ref, H, W)
    usable = valid_planes(d)
    xy, d_src, front = project(Au, b, d, usable)
    B, D = disparity.shape[:2]
    if disparity.ndim == 2:  # planes: broadcast the validity of each hypothesis over pixels
        front = front.expand(B, D, H * W)
    return xy.reshape(B, D, H, W, 2), d_src.reshape(B, D, H, W), front.reshape(B, D, H, W)
