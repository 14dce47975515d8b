"""A point cloud seen from a camera: one-pixel splats with a z-buffer (nearest point wins).

Convention: a world point ``X`` lands on the pixel nearest to ``K (cam_T_world X)`` projected
(integer pixel centres); points behind the camera (``z <= 0``), outside the image or not
finite are dropped. Each pixel shows the colour of its nearest point; pixels no point hits
hold 0 and depth 0 ("no estimate"). For previews of fused clouds, not a surface renderer.
"""

from __future__ import annotations

import torch
from kornia.geometry.linalg import transform_points

from .checks import ShapeError, check_floating, check_shapes

__all__ = ["splat_points"]


def splat_points(
    points: torch.Tensor,
    colors: torch.Tensor,
    K: torch.Tensor,
    cam_T_world: torch.Tensor,
    size: tuple[int, int],
) -> tuple[torch.Tensor, torch.Tensor]:
    """Render ``points`` into one camera with a z-buffer.

    Args:
        points: ``(N, 3)`` world points.
        colors: ``(N, C)`` per-point values.
        K: ``(3, 3)`` intrinsics (pixels, integer centres).
        cam_T_world: ``(4, 4)`` world to camera.
        size: ``(H, W)`` of the picture.

    Returns:
        ``image (C, H, W)`` (dtype of ``colors``) and ``depth (1, H, W)`` (dtype of
        ``points``), 0 where no point lands.

    Example:
        >>> pts = torch.tensor([[0.0, 0, 2], [0, 0, 4], [5, 0, 1]])
        >>> img, z = splat_points(pts, torch.tensor([[1.0], [2.0], [3.0]]), torch.eye(3), torch.eye(4), (2, 2))
        >>> img[0, 0, 0].item(), z[0, 0, 0].item(), int((z > 0).sum())  # nearest of the two at (0, 0)
        (1.0, 2.0, 1)
    """
    check_shapes(
        {
            "points": (points, "N 3"),
            "colors": (colors, "N C"),
            "K": (K, "3 3"),
            "cam_T_world": (cam_T_world, "4 4"),
        }
    )
    check_floating(points=points, K=K, cam_T_world=cam_T_world)
    H, W = (int(s) for s in size)
    if H < 1 or W < 1:
        raise ShapeError(f"size: expected positive (H, W), got {size}")
    cam = transform_points(cam_T_world.to(points.dtype)[None], points[None])[0]  # (N, 3)
    z = cam[:, 2]
    front = torch.isfinite(cam).all(-1) & (z > 0)
    zs = torch.where(front, z, torch.ones_like(z))
    uv = (cam[:, :2] / zs[:, None]) @ K[:2, :2].to(points.dtype).T + K[:2, 2].to(points.dtype)
    px = torch.round(uv)
    ok = (
        front
        & torch.isfinite(px).all(-1)
        & (px[:, 0] >= 0)
        & (px[:, 0] <= W - 1)
        & (px[:, 1] >= 0)
        & (px[:, 1] <= H - 1)
    )
    idx = (px[ok, 1] * W + px[ok, 0]).long()
    zk, ck = z[ok], colors[ok]
    zbuf = torch.full((H * W,), float("inf"), dtype=points.dtype, device=points.device)
    zbuf.scatter_reduce_(0, idx, zk, reduce="amin")
    win = zk == zbuf[idx]  # ties: the last write wins, any of them is right
    image = colors.new_zeros(H * W, colors.shape[1])
    image[idx[win]] = ck[win]
    depth = torch.where(torch.isfinite(zbuf), zbuf, torch.zeros_like(zbuf))
    return image.T.reshape(-1, H, W), depth.reshape(1, H, W)
