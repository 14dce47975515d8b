"""Plane-range protocols: where the D disparity hypotheses of a reference view come from.

Every protocol gives a range ``(d_min, d_max)`` in inverse depth; :func:`planes_from_range`
turns it into ``(B, D)`` planes with ``mvsgeom.disparity_planes``.

* ``"camera"``: what the scene file gives (MVSNet cam ``1/depth_max .. 1/depth_min``, the
  release's ``i_cam.npy``); used by the release and for ETH3D point clouds.
* ``"demon_gt"``: the GT inverse depth, 10th percentile / 1.3 .. 90th percentile x 1.3; the
  release's DeMoN test (it uses the GT at test time).
* ``"eth3d_sparse"``: the sparse SfM points seen in the view, 1st percentile / 1.333 .. 99th x
  1.333; the release's ETH3D depth evaluation.
* ``"gt_minmax"``: the exact GT inverse-depth min .. max (synthetic data, an oracle); this project.

Percentiles use linear interpolation (``numpy.percentile``'s default). Percentiles of
disparity and of depth give the same range (``1 / percentile_q(z) = percentile_{100-q}(1 / z)``),
so the protocols are unambiguous.
"""

from __future__ import annotations

import torch

from .disparity import usable
from .planes import disparity_planes
from .scene import Scene

__all__ = [
    "PLANE_PROTOCOLS",
    "range_from_camera",
    "range_from_gt_percentiles",
    "range_from_sparse_points",
    "range_from_gt_minmax",
    "plane_range",
    "with_plane_range",
    "planes_from_range",
]

PLANE_PROTOCOLS = ("camera", "demon_gt", "eth3d_sparse", "gt_minmax")


def _disparities_of(depth: torch.Tensor) -> torch.Tensor:
    """``1 / z`` of the usable entries of a depth map, flattened: ``(N,)``."""
    z = depth.reshape(-1)
    return 1.0 / z[usable(z)]


def range_from_camera(scene: Scene, view: int = 0) -> torch.Tensor:
    """``(2,)`` range the scene's files gave for ``view``.

    Raises:
        ValueError: the scene has no ``disparity_range``.
    """
    if scene.disparity_range is None:
        raise ValueError(
            f"plane protocol 'camera': scene {scene.source!r} has no camera depth range; choose "
            "another with --planes (eth3d_sparse: from sparse points; gt_minmax, demon_gt: from GT depth)"
        )
    return scene.disparity_range[view]


def range_from_gt_percentiles(
    depth: torch.Tensor, *, lo: float = 10.0, hi: float = 90.0, margin: float = 1.3
) -> torch.Tensor:
    """DeMoN-test protocol: ``(p_lo / margin, p_hi * margin)`` of the GT inverse depth.

    Args:
        depth: ``(..., H, W)`` depth of the reference view, 0 / non-finite = unknown.
        lo, hi: percentiles of the inverse depth.
        margin: widening factor.

    Example:
        >>> d = torch.linspace(1, 10, 100).reshape(1, 10, 10)
        >>> r = range_from_gt_percentiles(d)
        >>> bool(r[0] < 1 / 9 and r[1] > 1 / 2)
        True
    """
    disp = _disparities_of(depth)
    if disp.numel() == 0:
        raise ValueError(
            "plane protocol 'demon_gt': the reference view has no valid ground-truth depth"
        )
    q = torch.quantile(
        disp.double(), torch.tensor([lo / 100, hi / 100], dtype=torch.float64, device=disp.device)
    )
    return torch.stack([q[0] / margin, q[1] * margin]).to(depth.dtype)


def range_from_gt_minmax(depth: torch.Tensor) -> torch.Tensor:
    """Oracle range: exact ``(min, max)`` of the GT inverse depth."""
    disp = _disparities_of(depth)
    if disp.numel() == 0:
        raise ValueError(
            "plane protocol 'gt_minmax': the reference view has no valid ground-truth depth"
        )
    return torch.stack([disp.min(), disp.max()])


def range_from_sparse_points(
    points: torch.Tensor,
    cam_T_world: torch.Tensor,
    *,
    visibility: torch.Tensor | None = None,
    lo: float = 1.0,
    hi: float = 99.0,
    margin: float = 1.333,
) -> torch.Tensor:
    """ETH3D protocol: ``(p_lo / margin, p_hi * margin)`` of the inverse depth of the sparse points.

    Args:
        points: ``(P, 3)`` world points.
        cam_T_world: ``(4, 4)`` of the reference view.
        visibility: optional ``(P,)`` bool, the points observed in this view (default all
            points in front of the camera).
        lo, hi, margin: percentiles and widening factor.
    """
    z = points @ cam_T_world[2, :3] + cam_T_world[2, 3]  # depth of each point in this camera
    keep = z > 0
    if visibility is not None:
        keep = keep & visibility.to(keep.device)
    z = z[keep]
    if z.numel() == 0:
        raise ValueError(
            "plane protocol 'eth3d_sparse': no sparse point is seen in front of the reference view"
        )
    disp = 1.0 / z.double()
    q = torch.quantile(
        disp, torch.tensor([lo / 100, hi / 100], dtype=torch.float64, device=disp.device)
    )
    return torch.stack([q[0] / margin, q[1] * margin]).to(points.dtype)


def plane_range(scene: Scene, protocol: str, *, view: int = 0) -> torch.Tensor:
    """``(2,)`` plane range of ``view`` by a named protocol (``PLANE_PROTOCOLS``).

    Example:
        >>> depth = torch.tensor([[[[1.0, 2.0], [4.0, 0.0]]]])  # 0 = unknown
        >>> s = Scene(torch.zeros(1, 3, 2, 2), torch.eye(3)[None], torch.eye(4)[None], depth=depth)
        >>> plane_range(s, "gt_minmax").tolist()
        [0.25, 1.0]
    """
    if protocol == "camera":
        return range_from_camera(scene, view)
    if protocol in ("demon_gt", "gt_minmax"):
        if scene.depth is None:
            raise ValueError(
                f"plane protocol {protocol!r}: scene {scene.source!r} has no ground-truth depth"
            )
        d = scene.depth[view]
        return range_from_gt_percentiles(d) if protocol == "demon_gt" else range_from_gt_minmax(d)
    if protocol == "eth3d_sparse":
        if scene.points is None:
            raise ValueError(
                f"plane protocol 'eth3d_sparse': scene {scene.source!r} has no sparse points"
            )
        vis = None if scene.point_visibility is None else scene.point_visibility[view]
        return range_from_sparse_points(scene.points, scene.cam_T_world[view], visibility=vis)
    raise ValueError(f"unknown plane protocol {protocol!r}; known: {PLANE_PROTOCOLS}")


def with_plane_range(scene: Scene, protocol: str, *, views: str = "reference") -> Scene:
    """The scene with ``disparity_range`` set by ``protocol``.

    Args:
        scene: input scene.
        protocol: a name from ``PLANE_PROTOCOLS``.
        views: ``"reference"`` computes view 0's range and keeps the others from the scene
            (or copies view 0's where the scene has none); ``"all"`` computes every view's.

    Example:
        >>> depth = torch.tensor([[[[1.0, 2.0], [4.0, 0.0]]]])
        >>> s = Scene(torch.zeros(1, 3, 2, 2), torch.eye(3)[None], torch.eye(4)[None], depth=depth)
        >>> with_plane_range(s, "gt_minmax").disparity_range.tolist()
        [[0.25, 1.0]]
    """
    if protocol == "camera":
        range_from_camera(scene, 0)
        return scene
    V = scene.num_views
    if views == "all":
        rng = torch.stack([plane_range(scene, protocol, view=v) for v in range(V)])
    elif views == "reference":
        r0 = plane_range(scene, protocol, view=0)
        rng = (
            scene.disparity_range.clone()
            if scene.disparity_range is not None
            else r0.expand(V, 2).clone()
        )
        rng[0] = r0.to(rng.dtype)
    else:
        raise ValueError(f"views must be 'reference' or 'all', got {views!r}")
    return scene.replace(disparity_range=rng.to(scene.images.dtype))


def planes_from_range(
    disparity_range: torch.Tensor, num: int, *, endpoint: bool = True
) -> torch.Tensor:
    """``(B, D)`` planes uniform in disparity over ``disparity_range (B, 2)`` (or ``(2,)``).

    Args:
        disparity_range: ``(d_min, d_max)`` rows.
        num: D.
        endpoint: ``True``: ``d_max`` is the last plane (interval ``(d_max - d_min) / (D - 1)``);
            ``False``: interval ``(d_max - d_min) / D``, the release's rule ("interval = range / 128").

    Example:
        >>> planes_from_range(torch.tensor([0.1, 0.5], dtype=torch.float64), 5).tolist()
        [[0.1, 0.2, 0.30000000000000004, 0.4, 0.5]]
    """
    r = disparity_range if disparity_range.ndim == 2 else disparity_range[None]
    d_min, d_max = r[:, 0], r[:, 1]
    interval = (d_max - d_min) / (max(num - 1, 1) if endpoint else num)
    return disparity_planes(d_min, interval, num)
