"""Camera helpers: relative poses, intrinsics of resized images, look-at poses, pixel rays.

Convention:
    ``cam_T_world`` maps world points to camera points (OpenCV / COLMAP / MVSNet): x right,
    y down, z forward. The pose of a source camera relative to the reference is
    ``src_T_ref = src_T_world @ inverse(ref_T_world)``. Pixel (0, 0) is the centre of the
    top-left pixel.
"""

from __future__ import annotations

import torch
from kornia.geometry.conversions import axis_angle_to_rotation_matrix
from kornia.geometry.linalg import inverse_transformation
from kornia.geometry import create_meshgrid

from .checks import ShapeError, check_floating, check_rigid, check_shapes, full_precision
from .checks import enabled as checks_enabled

__all__ = ["relative_pose", "scale_intrinsics", "look_at", "pixel_rays"]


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
    return relative_pose_unchecked(ref_T_world, src_T_world)


def relative_pose_unchecked(ref_T_world: torch.Tensor, src_T_world: torch.Tensor) -> torch.Tensor:
    """:func:`relative_pose` without validation (for poses a public caller checked)."""
    lead = ref_T_world.shape[:-2]
    ref_inv = inverse_transformation(ref_T_world.reshape(-1, 4, 4))
    return (src_T_world.reshape(-1, 4, 4) @ ref_inv).reshape(*lead, 4, 4)


def _pose_error(a: torch.Tensor, b: torch.Tensor) -> ValueError:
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
        raise ShapeError(f"K: expected shape (*, 3, 3), got {tuple(K.shape)}")
    check_floating(K=K)
    scale_y = scale_x if scale_y is None else scale_y
    for s in (scale_x, scale_y):  # numbers always; tensors (a host sync) while the checks are on
        if isinstance(s, torch.Tensor) and not checks_enabled():
            continue
        if bool((torch.as_tensor(s) <= 0).any()):
            raise ValueError(f"scale_x, scale_y: must be > 0, got {scale_x} and {scale_y}")
    sx = torch.as_tensor(scale_x, dtype=K.dtype, device=K.device)
    sy = torch.as_tensor(scale_y, dtype=K.dtype, device=K.device)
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


def look_at(
    eye: torch.Tensor,
    target: torch.Tensor,
    *,
    down: torch.Tensor | None = None,
    roll: float | torch.Tensor = 0.0,
) -> torch.Tensor:
    """``cam_T_world`` of a camera at ``eye`` looking at ``target``: ``(*, 3), (*, 3) -> (*, 4, 4)``.

    Convention: OpenCV axes. The camera z axis points from ``eye`` to ``target``; its x axis is
    ``down x z`` (normalised) and its y axis ``z x x``, so the image's +y points as close to
    ``down`` (default world +y) as the viewing direction allows. ``roll`` then turns the camera
    about its optical axis (radians, Kornia's axis-angle rotation).

    Raises:
        ValueError: ``eye == target``, or ``down`` parallel to the viewing direction.

    Example:
        >>> T = look_at(torch.tensor([0.0, 0.0, -2.0]), torch.zeros(3))
        >>> torch.allclose(T[:3, :3], torch.eye(3)), T[:3, 3].tolist()
        (True, [0.0, 0.0, 2.0])
        >>> target = torch.tensor([0.0, 0.3, 4.0])
        >>> p = look_at(torch.tensor([1.0, 2.0, 0.5]), target, roll=0.2) @ torch.cat([target, torch.ones(1)])
        >>> torch.allclose(p[:2], torch.zeros(2), atol=1e-6)  # the target is on the optical axis
        True
    """
    check_floating(eye=eye, target=target)
    eye, target = torch.broadcast_tensors(eye, target)
    down = (
        torch.tensor([0.0, 1.0, 0.0], dtype=eye.dtype, device=eye.device) if down is None else down
    )
    z = target - eye
    x = torch.linalg.cross(down.expand_as(z), z, dim=-1)
    if bool((z.norm(dim=-1) == 0).any()) or bool((x.norm(dim=-1) <= 1e-12 * z.norm(dim=-1)).any()):
        raise ValueError("look_at: eye equals target, or down is parallel to the viewing direction")
    z = z / z.norm(dim=-1, keepdim=True)
    x = x / x.norm(dim=-1, keepdim=True)
    R = torch.stack([x, torch.linalg.cross(z, x, dim=-1), z], -2)  # rows: camera axes in world
    roll = torch.as_tensor(roll, dtype=eye.dtype, device=eye.device)
    if bool((roll != 0).any()):
        axis = torch.zeros(*R.shape[:-2], 3, dtype=eye.dtype, device=eye.device)
        axis[..., 2] = roll
        R = axis_angle_to_rotation_matrix(axis.reshape(-1, 3)).reshape(R.shape) @ R
    T = torch.zeros(*R.shape[:-2], 4, 4, dtype=eye.dtype, device=eye.device)
    T[..., :3, :3] = R
    T[..., :3, 3] = -(R @ eye[..., None])[..., 0]
    T[..., 3, 3] = 1
    return T


def pixel_rays(K: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """Camera-frame ray of every pixel centre, scaled to ``z = 1``: ``K^-1 (x, y, 1)``.

    ``K (B, 3, 3) -> (B, H * W, 3)``, x fastest; multiply by a depth map (``z``) to get the
    points. Solved exactly, skew included (Kornia's ``unproject_points`` drops the skew term).

    Example:
        >>> K = torch.tensor([[[2.0, 0.0, 1.0], [0.0, 2.0, 0.5], [0.0, 0.0, 1.0]]])
        >>> pixel_rays(K, 2, 3)[0, [0, 5]].tolist()
        [[-0.5, -0.25, 1.0], [0.5, 0.25, 1.0]]
    """
    check_shapes({"K": (K, "B 3 3")})
    check_floating(K=K)
    xy = create_meshgrid(
        height, width, normalized_coordinates=False, device=K.device, dtype=K.dtype
    ).reshape(-1, 2)
    u = torch.cat([xy, torch.ones_like(xy[:, :1])], 1)  # (H*W, 3)
    return torch.linalg.solve(K, u.T.expand(K.shape[0], 3, -1)).transpose(1, 2)  # (B, H*W, 3)
