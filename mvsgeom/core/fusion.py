"""Depth-map fusion into a world point cloud with a multi-view geometric consistency filter.

Convention:
    Every view in turn is the reference. A reference pixel ``u`` with depth ``z`` is projected
    into each other view ``s`` (the projection of :mod:`mvsgeom.core.projection`) and a source
    point is reprojected into the reference: with ``mode="nearest"`` (default) the point of
    the source pixel nearest to the projection (its centre at its depth: the source map
    rescaled into the reference camera, paper Eq. 3, sampled there); with
    ``mode="bilinear"`` the source ray through the projected position at the bilinearly
    interpolated source depth (as MVSNet_pytorch). View ``s`` *agrees* when

    * the reprojected pixel is within ``reproj_px`` of ``u`` (pixels of the reference), and
    * ``|z_reproj - z| / z < rel_depth`` (``z_reproj``: the source point's depth in the
      reference camera).

    The pixel is kept when at least ``min_consistent`` other views agree; its fused depth is
    the mean of ``z`` and the agreeing ``z_reproj``, and its point is the reference ray at
    that depth, in world coordinates. A depth ``<= 0`` or non-finite means "no estimate";
    with ``confidence``, estimates with ``confidence <= conf_threshold`` are dropped from
    every map before the test (as fusibile does; MVSNet_pytorch drops them from the
    reference only). Points are not de-duplicated across views (as in MVSNet_pytorch).

Presets (:data:`FUSION_PRESETS`, pass as ``**FUSION_PRESETS[name]``):

    ``"default"``  conf > 0.8, 1 px, 1 %, >= 2 views: the thresholds that the release and
                   MVSNet share, with the release's view count (the paper's 5-view setting).
    ``"release"``  the A-TVSNet release's fusibile call: prob 0.8, >= 2 views, relative
                   disparity 0.01 (to first order the relative depth), no pixel test
                   (``reproj_px=inf``). fusibile compares depths at the projected source
                   pixel instead of reprojecting, and drops depths below 0.01; this is the
                   nearest equivalent, not a bit-exact replica.
    ``"mvsnet"``   MVSNet_pytorch's filter: conf > 0.8, < 1 px, < 0.01, >= 3 views.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import torch
from kornia.geometry.camera import unproject_points
from kornia.geometry.linalg import inverse_transformation, transform_points

from .checks import check_choice, check_floating, check_intrinsics, check_rigid, check_shapes
from ._sampling import in_bounds, sample_map
from .camera import relative_pose_unchecked
from .disparity import depth_to_disparity
from .projection import pixel_grid, project, ray_terms

__all__ = ["FusedCloud", "fuse_depth_maps", "FUSION_PRESETS"]

#: Named threshold sets for :func:`fuse_depth_maps` (see the module docstring).
FUSION_PRESETS = MappingProxyType(
    {
        "default": MappingProxyType(
            dict(conf_threshold=0.8, reproj_px=1.0, rel_depth=0.01, min_consistent=2)
        ),
        "release": MappingProxyType(
            dict(conf_threshold=0.8, reproj_px=math.inf, rel_depth=0.01, min_consistent=2)
        ),
        "mvsnet": MappingProxyType(
            dict(conf_threshold=0.8, reproj_px=1.0, rel_depth=0.01, min_consistent=3)
        ),
    }
)


@dataclass(frozen=True)
class FusedCloud:
    """A fused point cloud.

    Attributes:
        points: ``(N, 3)`` world coordinates, dtype of the depths.
        colors: ``(N, C)`` the reference image at each point's pixel (dtype of ``images``),
            or ``None`` without images; a NaN/inf image value is given as 0 (the point stays:
            colour does not enter the test) and counted in ``report["nonfinite_color"]``.
        view: ``(N,)`` int64, the view whose pixel produced the point.
        pixel: ``(N, 2)`` int64, that pixel's ``(x, y)``.
        num_consistent: ``(N,)`` int64, how many other views agreed.
        report: why pixels were dropped, counted over all reference pixels: ``no_estimate``
            (depth <= 0 or not finite), ``low_confidence``, ``too_few_views`` (fewer than
            ``min_consistent`` agreed), ``kept``; and over (pixel, other view) pairs of the
            pixels with an estimate: ``pair_unseen`` (outside, behind, or no estimate there),
            ``pair_reprojection`` (seen, reprojected farther than ``reproj_px``),
            ``pair_depth`` (seen, reprojected close, depth off by ``rel_depth`` or more),
            ``pair_agree``; ``min_consistent``, the view count used; with images,
            ``nonfinite_color``, the points whose colour had a NaN/inf channel (given as 0).
    """

    points: torch.Tensor
    colors: torch.Tensor | None
    view: torch.Tensor
    pixel: torch.Tensor
    num_consistent: torch.Tensor
    report: Mapping[str, int] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.points.shape[0])


def fuse_depth_maps(
    depths: torch.Tensor,
    K: torch.Tensor,
    cam_T_world: torch.Tensor,
    *,
    confidence: torch.Tensor | None = None,
    images: torch.Tensor | None = None,
    conf_threshold: float = 0.8,
    reproj_px: float = 1.0,
    rel_depth: float = 0.01,
    min_consistent: int = 2,
    mode: str = "nearest",
) -> FusedCloud:
    """Fuse per-view depth maps into one world point cloud, keeping geometrically consistent pixels.

    See the module docstring for the test and :data:`FUSION_PRESETS` for the release's and
    MVSNet's settings. Vectorised over the source views of each reference; the work is
    ``O(V^2 H W)`` and the memory ``O(V H W)``.

    Args:
        depths: ``(V, 1, H, W)`` depth maps (``z`` along each optical axis; ``<= 0`` or
            non-finite = no estimate).
        K: ``(V, 3, 3)`` intrinsics of the maps' grids (pixels, integer centres).
        cam_T_world: ``(V, 4, 4)`` world-to-camera transforms.
        confidence: optional ``(V, 1, H, W)``; estimates with ``confidence <= conf_threshold``
            are dropped (ignored when ``None``).
        images: optional ``(V, C, H, W)`` colours, returned per point (NaN/inf values as 0).
        conf_threshold: see ``confidence``.
        reproj_px: largest reprojection distance in reference pixels (``inf``: no test).
        rel_depth: largest relative depth difference ``|z_reproj - z| / z``.
        min_consistent: other views that must agree (``0`` keeps every estimate, still
            averaged with the views that agree). With two views it is lowered to 1, with a
            warning (the one source must agree); more than ``V - 1`` otherwise warns that the
            cloud is empty.
        mode: sampling of the source maps, ``"nearest"`` or ``"bilinear"`` (valid only where
            all four neighbours hold an estimate).

    Returns:
        A :class:`FusedCloud` with a ``report`` of the rejections; empty (``N = 0``) when
        nothing passes, e.g. for one view (with a warning).

    Raises:
        ShapeError: for inconsistent shapes, dtypes or devices.
        ValueError: for out-of-range thresholds, NaN/inf, singular or non-pinhole ``K``
            and non-rigid ``cam_T_world`` (naming the argument and the view).

    Example:
        >>> K = torch.tensor([[40.0, 0, 15.5], [0, 40.0, 11.5], [0, 0, 1]]).expand(2, 3, 3)
        >>> T = torch.eye(4).repeat(2, 1, 1); T[1, 0, 3] = -0.1  # view 1 sits 0.1 to the right
        >>> cloud = fuse_depth_maps(torch.full((2, 1, 24, 32), 2.0), K, T, min_consistent=1)
        >>> len(cloud) > 0, bool(torch.allclose(cloud.points[:, 2], torch.tensor(2.0)))
        (True, True)
    """
    specs = {
        "depths": (depths, "V 1 H W"),
        "K": (K, "V 3 3"),
        "cam_T_world": (cam_T_world, "V 4 4"),
    }
    if confidence is not None:
        specs["confidence"] = (confidence, "V 1 H W")
    if images is not None:
        specs["images"] = (images, "V C H W")
    check_shapes(specs)
    check_floating(depths=depths, K=K, cam_T_world=cam_T_world)
    check_intrinsics(K=K)
    check_rigid(cam_T_world=cam_T_world)
    check_choice("mode", mode, ("nearest", "bilinear"))
    _check_thresholds(conf_threshold, reproj_px, rel_depth, min_consistent)
    V, _, H, W = depths.shape
    if min_consistent > V - 1:
        if V == 2:  # one source: it is the only view that can confirm a pixel
            warnings.warn(
                f"fuse_depth_maps: min_consistent={min_consistent} but two views; using min_consistent=1",
                stacklevel=2,
            )
            min_consistent = 1
        else:
            warnings.warn(
                f"fuse_depth_maps: min_consistent={min_consistent} but only {V - 1} other view(s): "
                "the cloud is empty (lower min_consistent; 0 keeps every estimate)",
                stacklevel=2,
            )

    disp, has = depth_to_disparity(depths)  # (V, 1, H, W)
    valid = has & (confidence > conf_threshold) if confidence is not None else has
    disp = torch.where(valid, disp, torch.zeros_like(disp))

    parts: list[tuple[int, torch.Tensor, torch.Tensor, torch.Tensor]] = []
    report = dict(
        no_estimate=int((~has).sum()),
        low_confidence=int((has & ~valid).sum()),
        too_few_views=0,
        kept=0,
        pair_unseen=0,
        pair_reprojection=0,
        pair_depth=0,
        pair_agree=0,
        min_consistent=min_consistent,
    )
    for r in range(V):
        fused, count, pairs = _fuse_reference(
            r, disp, valid, K, cam_T_world, reproj_px, rel_depth, mode
        )
        keep = valid[r, 0].flatten() & (count >= min_consistent)  # (P,)
        idx = keep.nonzero()[:, 0]
        parts.append((r, idx, fused[idx], count[idx]))
        report["kept"] += int(idx.numel())
        report["too_few_views"] += int(valid[r].sum()) - int(idx.numel())
        for k, v in pairs.items():
            report[k] += v
    cloud = _assemble(parts, K, cam_T_world, images, H, W, depths)
    if images is not None:
        report["nonfinite_color"] = _nonfinite_colors(parts, images)
    return FusedCloud(
        cloud.points, cloud.colors, cloud.view, cloud.pixel, cloud.num_consistent, report
    )


def _check_thresholds(conf_threshold, reproj_px, rel_depth, min_consistent) -> None:
    if not isinstance(conf_threshold, (int, float)) or math.isnan(conf_threshold):
        raise ValueError(f"conf_threshold: expected a number, got {conf_threshold!r}")
    if not isinstance(reproj_px, (int, float)) or not reproj_px > 0:
        raise ValueError(
            f"reproj_px: expected a number > 0 (inf disables the test), got {reproj_px!r}"
        )
    if not isinstance(rel_depth, (int, float)) or not rel_depth > 0:
        raise ValueError(
            f"rel_depth: expected a number > 0 (inf disables the test), got {rel_depth!r}"
        )
    if (
        isinstance(min_consistent, bool)
        or not isinstance(min_consistent, int)
        or min_consistent < 0
    ):
        raise ValueError(f"min_consistent: expected an int >= 0, got {min_consistent!r}")


def _fuse_reference(r, disp, valid, K, cam_T_world, reproj_px, rel_depth, mode):
    """Consistency of reference ``r`` against all other views, batched over the sources.

    Returns the fused depth ``(P,)`` (0 where the reference has no estimate), the number
    of agreeing views ``(P,)`` int64 and the pair counts of the report.
    """
    V, _, H, W = disp.shape
    P = H * W
    d_ref = disp[r].reshape(P)
    ok_ref = valid[r].reshape(P)
    z_ref = torch.where(ok_ref, depth_to_disparity(d_ref)[0], torch.zeros_like(d_ref))
    src = [s for s in range(V) if s != r]
    if not src:
        return z_ref, torch.zeros(P, dtype=torch.long, device=disp.device), {}
    S = len(src)
    K_ref = K[r : r + 1].expand(S, 3, 3)
    K_src = K[src]
    src_T_ref = relative_pose_unchecked(
        cam_T_world[r : r + 1].expand(S, 4, 4), cam_T_world[src]
    )  # (S, 4, 4)
    ref_T_src = inverse_transformation(src_T_ref)
    d_src, ok_src = disp[src].reshape(S, 1, P), valid[src].reshape(S, 1, P)

    # reference pixel -> source pixel (the one projection)
    Au, b = ray_terms(K_ref, K_src, src_T_ref, H, W)  # (S, 3, P), (S, 3)
    xy, _, front = project(
        Au, b, d_ref.expand(S, 1, P), ok_ref.expand(S, 1, P)
    )  # (S, 1, P, 2), (S, 1, P)

    if mode == "nearest":
        # the nearest source pixel's own point (its centre at its depth), seen from the reference:
        # the source map rescaled into the reference camera (paper Eq. 3), with its pixel position
        Au_s, b_s = ray_terms(K_src, K_ref, ref_T_src, H, W)
        xy_s, d_s, ok_s = project(
            Au_s, b_s, d_src, ok_src
        )  # (S, 1, P, 2), (S, 1, P): per source pixel
        idx, inside = _nearest_index(xy[:, 0], front[:, 0], H, W)  # (S, P)
        ok_back = inside & ok_s[:, 0].gather(1, idx)
        d_back = d_s[:, 0].gather(1, idx)
        xy_back = xy_s[:, 0].gather(1, idx[..., None].expand(S, P, 2))
    else:
        # the source map interpolated at the projection, reprojected from there (MVSNet_pytorch)
        d_at, ok_at = sample_map(
            disp[src], valid[src], xy, front, mode=mode
        )  # (S, 1, 1, P), (S, 1, P)
        R, t = ref_T_src[:, :3, :3], ref_T_src[:, :3, 3]
        A_back = K_ref @ R @ torch.linalg.inv(K_src)  # (S, 3, 3)
        Au_back = torch.baddbmm(
            A_back[:, :, 2:], A_back[:, :, :2], xy[:, 0].transpose(1, 2)
        )  # (S, 3, P)
        b_back = (K_ref @ t[..., None])[..., 0]
        xy_back, d_back, ok_back = project(
            Au_back, b_back, d_at[:, 0], ok_at
        )  # (S, 1, P, 2), (S, 1, P)
        xy_back, d_back, ok_back = xy_back[:, 0], d_back[:, 0], ok_back[:, 0]
    ok_back = ok_back & (d_back > 0)

    grid = pixel_grid(H, W, K)[:2].T  # (P, 2) reference pixel centres
    dist2 = (xy_back - grid).square().sum(-1)  # (S, P)
    # |z_back - z| < rel z  <=>  |d - d_back| < rel d_back  (both disparities > 0)
    close = dist2 < reproj_px**2
    depth_ok = (d_ref - d_back).abs() < rel_depth * d_back
    agree = ok_back & close & depth_ok
    count = agree.sum(0)
    seen = ok_back & ok_ref  # (S, P)
    pairs = dict(
        pair_unseen=int((~ok_back & ok_ref).sum()),
        pair_reprojection=int((seen & ~close).sum()),
        pair_depth=int((seen & close & ~depth_ok).sum()),
        pair_agree=int(agree.sum()),
    )
    z_back = depth_to_disparity(torch.where(agree, d_back, torch.zeros_like(d_back)))[0]
    total = z_ref + z_back.sum(0)
    fused = total / (1 + count).to(total.dtype)
    return fused, count, pairs


def _nearest_index(xy, ok, H, W):
    """Flat index ``(S, P)`` of the pixel nearest to ``xy (S, P, 2)`` and whether it is usable.

    The same rounding (half to even) and bounds as :func:`mvsgeom.core._sampling.sample` with
    ``mode="nearest"``; unusable entries point at pixel 0.
    """
    inside = ok & in_bounds(xy, H, W, "nearest")
    ij = torch.where(inside[..., None], xy.round(), torch.zeros_like(xy)).long()
    return ij[..., 1] * W + ij[..., 0], inside


def _nonfinite_colors(parts, images) -> int:
    """Points whose pixel has a NaN/inf colour channel (their colour is given as 0)."""
    bad = ~torch.isfinite(images).all(1).flatten(1)  # (V, P)
    return sum(int(bad[r, idx].sum()) for r, idx, _, _ in parts)


def _assemble(parts, K, cam_T_world, images, H, W, like) -> FusedCloud:
    dtype = like.dtype
    points, colors, views, pixels, counts = [], [], [], [], []
    world_T_cam = inverse_transformation(cam_T_world)
    for r, idx, z, count in parts:
        xy = torch.stack([idx % W, idx // W], -1)  # (n, 2) int64
        if idx.numel():
            cam = unproject_points(
                xy.to(dtype), z[:, None], K[r].expand(idx.numel(), 3, 3)
            )  # (n, 3)
            pts = transform_points(world_T_cam[r : r + 1], cam[None])[0]
        else:
            pts = like.new_zeros(0, 3)
        points.append(pts)
        views.append(torch.full_like(idx, r))
        pixels.append(xy)
        counts.append(count)
        if images is not None:
            c = images[r].flatten(1)[:, idx].T  # (n, C)
            colors.append(
                torch.where(torch.isfinite(c), c, torch.zeros_like(c))
            )  # non-finite: 0, counted
    return FusedCloud(
        points=torch.cat(points),
        colors=None if images is None else torch.cat(colors),
        view=torch.cat(views),
        pixel=torch.cat(pixels),
        num_consistent=torch.cat(counts),
    )
