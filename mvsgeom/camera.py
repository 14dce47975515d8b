"""Camera helpers: relative poses and intrinsics of resized images.

Convention:
    ``cam_T_world`` maps world points to camera points (OpenCV / COLMAP / MVSNet): x right,
    y down, z forward. The pose of a source camera relative to the reference is
    ``src_T_ref = src_T_world @ inverse(ref_T_world)``. Pixel (0, 0) is the centre of the
    top-left pixel.
"""

from __future__ import annotations

import torch
from kornia.geometry.linalg import inverse_transformation

from ._checks import check_floating, check_rigid, full_precision

__all__ = ["relative_pose", "scale_intrinsics"]


@full_precision
def relative_pose(ref_T_world: torch.Tensor, src_T_world: torch.Tensor) -> torch.Tensor:
    """Pose of the source camera relative to the reference camera.

    Args:
        ref_T_world: ``(*, 4, 4)`` world-to-reference rigid transforms.
        src_T_world: ``(*, 4, 4)`` world-to-source rigid transforms, same leading shape.

    Returns:
        ``src_T_ref``, ``(*, 4, 4)``: reference-camera points to source-camera points.
        Uses Kornia's closed-form rigid inverse (``R^T, -R^T t``), so it is exact and
        differentiable.

    Raises:
        ValueError: for a pose that is not rigid (NaN/inf, bottom row not ``(0, 0, 0, 1)``,
            rotation block not orthonormal or a reflection; see :func:`mvsgeom.check_rigid`),
            naming the argument: the closed-form inverse would be silently wrong.

    Example:
        >>> T = torch.eye(4)[None]
        >>> relative_pose(T, T)[0].diagonal()
        tensor([1., 1., 1., 1.])
    """
    if ref_T_world.shape[-2:] != (4, 4) or ref_T_world.shape != src_T_world.shape:
        raise _pose_error(ref_T_world, src_T_world)
    check_floating(ref_T_world=ref_T_world, src_T_world=src_T_world)
    check_rigid(ref_T_world=ref_T_world, src_T_world=src_T_world)
    lead = ref_T_world.shape[:-2]
    ref_inv = inverse_transformation(ref_T_world.reshape(-1, 4, 4))
    return (src_T_world.reshape(-1, 4, 4) @ ref_inv).reshape(*lead, 4, 4)


def _pose_error(a: torch.Tensor, b: torch.Tensor) -> ValueError:
    from ._checks import ShapeError

    return ShapeError(
        "ref_T_world, src_T_world: expected two (*, 4, 4) tensors of one shape, "
        f"got {tuple(a.shape)} and {tuple(b.shape)}"
    )


@full_precision
def scale_intrinsics(
    K: torch.Tensor, scale_x: float | torch.Tensor, scale_y: float | torch.Tensor | None = None
) -> torch.Tensor:
    """Intrinsics of an image resized by ``scale_x`` (and ``scale_y``), or of a strided feature map.

    Convention (the *area* rule): a pixel is a unit square centred on its integer
    coordinate, and resizing scales the image's extent ``[-0.5, W - 0.5]``. A point at
    ``x`` moves to ``x' = s * (x + 0.5) - 0.5``, so ``f' = s f`` and ``c' = s (c + 0.5) - 0.5``.
    This is what ``F.interpolate(..., align_corners=False)``, ``F.avg_pool2d`` and a
    stride-``1/s`` convolution with "same" padding do. (Kornia's ``PinholeCamera.scale``
    multiplies ``c`` by ``s``, which shifts the image by ``(s - 1) / 2`` pixels.)

    Args:
        K: ``(*, 3, 3)`` intrinsics in pixels.
        scale_x: new width / old width (e.g. ``0.25`` for a stride-4 feature map), a float
            or a tensor broadcastable to ``K.shape[:-2]``.
        scale_y: new height / old height; defaults to ``scale_x``.

    Returns:
        ``(*, 3, 3)`` intrinsics of the resized image.

    Example:
        >>> K = torch.tensor([[[100.0, 0.0, 63.5], [0.0, 100.0, 47.5], [0.0, 0.0, 1.0]]])
        >>> scale_intrinsics(K, 0.25)[0]
        tensor([[25.0000,  0.0000, 15.5000],
                [ 0.0000, 25.0000, 11.5000],
                [ 0.0000,  0.0000,  1.0000]])
    """
    if K.shape[-2:] != (3, 3):
        from ._checks import ShapeError

        raise ShapeError(f"K: expected shape (*, 3, 3), got {tuple(K.shape)}")
    check_floating(K=K)
    scale_y = scale_x if scale_y is None else scale_y
    sx = torch.as_tensor(scale_x, dtype=K.dtype, device=K.device)
    sy = torch.as_tensor(scale_y, dtype=K.dtype, device=K.device)
    if (sx <= 0).any() or (sy <= 0).any():
        raise ValueError(f"scale_x, scale_y: must be > 0, got {scale_x} and {scale_y}")
    ones = torch.ones_like(sx * sy)
    S = torch.stack(  # (*, 3, 3) maps old homogeneous pixels to new ones
        [
            torch.stack([sx * ones, 0 * ones, 0.5 * sx - 0.5], -1),
            torch.stack([0 * ones, sy * ones, 0.5 * sy - 0.5], -1),
            torch.stack([0 * ones, 0 * ones, ones], -1),
        ],
        -2,
    )
    return S @ K
