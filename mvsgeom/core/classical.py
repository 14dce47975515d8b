"""A training-free multi-view plane-sweep stereo baseline, built from mvsgeom's own ops.

Pipeline for view 0 (the reference), at ``scale`` times the input resolution:

1. grey images, standardised per image; intrinsics by :func:`mvsgeom.scale_intrinsics`;
2. per source view, a plane sweep of the source onto the reference's planes (the core
   projection of :mod:`mvsgeom.core.projection`, a no-gradient variant of
   :func:`mvsgeom.plane_sweep`) and a ``window x window`` ZNCC cost ``1 - ZNCC`` from
   box-filtered window statistics of the swept volume (integral images); a voxel that a
   source does not see costs 1 (an uncorrelated match);
3. occlusion-robust view aggregation: the mean of the ``best_k`` lowest costs per voxel
   (Kang et al. 2001), so a source that is occluded at a pixel does not vote there;
4. cost aggregation over the volume: semi-global matching over 8 (or 4) paths
   (Hirschmueller 2008), or a box filter;
5. winner-take-all over the planes with a parabola fit through the neighbouring planes
   (sub-plane refinement), then a median filter;
6. optionally, a consistency check: the same pipeline with view 1 as the reference, and
   :func:`mvsgeom.geometric_error` between the two maps; a reference pixel keeps its
   estimate only where view 1 sees it and agrees within ``consistency_tol`` plane spacings
   (pixels outside view 1, occluded in it, or contradicted lose their estimate);
7. bilinear upsampling back to the input grid.

Steps 2-5 run in float32 by default (``dtype``; the cameras' ray terms are formed in their own
dtype, the disparities are returned in the inputs'), with the planes swept in chunks of about
``CHUNK_VOXELS`` voxels, each chunk visited by every source before the next: at reconstruct's
call (float64 inputs, 4 sources, 96 planes, 640x480 at scale 0.5) 3.8x faster than the float64
code with a separate pass per source it replaced (5.5x at scale 1.0), with the same maps to
~4e-3 plane spacings (``benchmarks/bench_depth_stage.py``).

The confidence is ``1 - c_1 / c_2`` of the aggregated cost (``c_1`` the minimum, ``c_2``
the smallest cost more than one plane away; the "peak ratio"): near 0 where the match is
ambiguous, near 1 where it is distinct; 0 where there is no estimate.

:data:`NAIVE_ZNCC` holds the options of the naive floor the baseline is measured against:
7x7 ZNCC, the mean over all sources, no aggregation, plain winner-take-all, half resolution.
"""

from __future__ import annotations

import math
from types import MappingProxyType

import torch
import torch.nn.functional as F
from kornia.color import rgb_to_grayscale
from kornia.filters import median_blur

from . import _costs
from .checks import (
    ShapeError,
    check_choice,
    check_floating,
    check_intrinsics,
    check_nonempty,
    check_rigid,
    check_shapes,
)
from .camera import relative_pose, scale_intrinsics
from .consistency import geometric_error
from .disparity import valid_planes

__all__ = ["classical_mvs", "NAIVE_ZNCC"]

#: Options that turn :func:`classical_mvs` into the naive floor: 7x7 ZNCC, mean over all
#: sources, no cost aggregation, plain winner-take-all, half resolution.
NAIVE_ZNCC = MappingProxyType(
    dict(
        window=7,
        best_k="all",
        aggregation="none",
        subpixel=False,
        median=0,
        consistency=False,
        scale=0.5,
    )
)

#: Voxels (planes x pixels) per sweep step when ``chunk=None``: small enough that a step's
#: buffers stay in a server CPU's cache, large enough that the per-step overhead is small;
#: measured best (float32, one thread, AMD EPYC) at 160x120, 320x240 and 640x480 alike
#: (32, 8 and 2 planes), 1.1-1.6x faster than twice or half as many.
CHUNK_VOXELS = 600_000

_INVALID_COST = 1.0  # cost of a voxel that no source sees: that of an uncorrelated match


def classical_mvs(
    images: torch.Tensor,
    K: torch.Tensor,
    cam_T_world: torch.Tensor,
    planes: torch.Tensor,
    *,
    scale: float = 0.5,
    window: int = 5,
    best_k: int | str | None = None,
    aggregation: str = "sgm",
    p1: float = 0.05,
    p2: float = 3.0,
    edge_gamma: float | None = None,
    paths: int = 8,
    box_radius: int = 2,
    subpixel: bool = True,
    median: int = 3,
    consistency: bool = False,
    consistency_tol: float = 2.0,
    chunk: int | None = None,
    dtype: torch.dtype | None = torch.float32,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Disparity and confidence of view 0 by a classical (training-free) plane sweep.

    See the module docstring for the pipeline. Costs grow with ``D * H * W * scale^2`` per
    source view, memory with ``(best_k + 2) * D * H * W * scale^2``.

    Args:
        images: ``(V, C, H, W)`` images (``C = 3`` RGB or ``C = 1`` grey, any range), view 0
            the reference, ``V >= 2``.
        K: ``(V, 3, 3)`` intrinsics in pixels of the images' grid.
        cam_T_world: ``(V, 4, 4)`` world-to-camera transforms.
        planes: ``(D,)`` reference disparities (``1 / z``), strictly monotonic, ``>= 0``.
        scale: processing resolution relative to the input (``1.0``: full resolution).
        window: side of the square ZNCC window (odd).
        best_k: per voxel, the mean of the ``best_k`` lowest source costs; ``None`` takes
            ``ceil(S / 2)`` of the ``S = V - 1`` sources, ``"all"`` the plain mean.
        aggregation: ``"sgm"`` (semi-global), ``"box"`` (a ``2 box_radius + 1`` box filter
            per plane) or ``"none"``.
        p1, p2: SGM penalties (cost units, costs lie in ``[0, 2]``) for a one-plane step and
            a larger jump between neighbouring pixels.
        edge_gamma: makes SGM edge-aware: the jump penalty between neighbours whose grey
            values (in image standard deviations) differ by ``g`` is
            ``max(p1, p2 / (1 + g / edge_gamma))``; ``None``: constant ``p2``.
        paths: SGM paths, 4 or 8.
        box_radius: radius of the ``"box"`` aggregation.
        subpixel: parabola refinement between planes.
        median: side of the median filter on the disparity (``0`` or ``1``: none).
        consistency: run view 1 as the reference too and keep only the pixels it confirms
            (about doubles the time).
        consistency_tol: largest disagreement, in plane spacings, of the consistency check.
        chunk: planes swept per step (bounds the working memory); ``None``: about
            ``CHUNK_VOXELS`` (600 k) voxels per step (8 planes at 320x240), so that a step's
            buffers stay in the CPU's cache while every source visits them.
        dtype: the working dtype of the sweep, the costs and the aggregation:
            ``torch.float32`` (default; the cameras and the returned disparities keep the
            inputs' dtype) or ``None`` for the inputs' own dtype (the behaviour before
            ``dtype`` existed: float64 inputs ran in float64, 1.5-2x slower, with maps that
            differ by at most ~4e-3 plane spacings). bfloat16 is refused: on a CPU without
            AMX it was slower than float32 and put only half the pixels within one plane of
            the truth.

    Returns:
        ``disparity`` ``(1, 1, H, W)`` (0 = no estimate) and ``confidence`` ``(1, 1, H, W)``
        in ``[0, 1]``, on the input grid, dtype of ``images``.

    Raises:
        ShapeError: for inconsistent shapes, dtypes or devices, and for empty images
            (``H`` or ``W`` = 0) or no planes (``D`` = 0).
        ValueError: for invalid options or planes, NaN/inf, singular or non-pinhole ``K``
            and non-rigid ``cam_T_world`` (naming the argument and the view).

    Example:
        >>> from mvsgeom.synthetic.patches import default_scene
        >>> s = default_scene(3, 96, 128, card=False)
        >>> planes = torch.linspace(1 / 6, 1 / 3, 32, dtype=torch.float64)
        >>> disp, conf = classical_mvs(s["images"], s["K"], s["cam_T_world"], planes, scale=1.0)
        >>> err = (disp - 1 / s["depth"][:1]).abs() / (planes[1] - planes[0])
        >>> bool((err < 1).double().mean() > 0.9)
        True
    """
    check_shapes(
        {
            "images": (images, "V C H W"),
            "K": (K, "V 3 3"),
            "cam_T_world": (cam_T_world, "V 4 4"),
            "planes": (planes, "D"),
        }
    )
    check_floating(images=images, K=K, cam_T_world=cam_T_world, planes=planes)
    V, C, H, W = images.shape
    check_nonempty(**{"images: H": H, "images: W": W, "planes: D": planes.shape[0]})
    check_intrinsics(K=K)
    check_rigid(cam_T_world=cam_T_world)
    if V < 2:
        raise ShapeError(
            f"images: expected at least 2 views (V >= 2), got shape {tuple(images.shape)}"
        )
    if C not in (1, 3):
        raise ShapeError(f"images: expected 1 or 3 channels, got shape {tuple(images.shape)}")
    _check_planes(planes)
    if not isinstance(scale, (int, float)) or not 0 < scale <= 1:
        raise ValueError(f"scale: expected a number in (0, 1], got {scale!r}")
    if not isinstance(window, int) or window < 1 or window % 2 == 0:
        raise ValueError(f"window: expected an odd int >= 1, got {window!r}")
    if (
        best_k is not None
        and best_k != "all"
        and (isinstance(best_k, bool) or not isinstance(best_k, int) or best_k < 1)
    ):
        raise ValueError(f"best_k: expected None, 'all' or an int >= 1, got {best_k!r}")
    check_choice("aggregation", aggregation, ("sgm", "box", "none"))
    check_choice("paths", paths, (4, 8))
    if not isinstance(median, int) or median < 0 or (median > 1 and median % 2 == 0):
        raise ValueError(f"median: expected 0, 1 or an odd int, got {median!r}")
    if chunk is not None and (isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1):
        raise ValueError(f"chunk: expected None or a positive int, got {chunk!r}")
    if dtype not in (None, torch.float32, torch.float64):
        raise ValueError(f"dtype: expected None, torch.float32 or torch.float64, got {dtype!r}")
    if not (p1 >= 0 and p2 >= p1):
        raise ValueError(f"p1, p2: expected 0 <= p1 <= p2, got {p1!r}, {p2!r}")
    if not isinstance(box_radius, int) or box_radius < 0:
        raise ValueError(f"box_radius: expected an int >= 0, got {box_radius!r}")
    if not consistency_tol > 0:
        raise ValueError(f"consistency_tol: expected a number > 0, got {consistency_tol!r}")
    S = V - 1
    k = math.ceil(S / 2) if best_k is None else (S if best_k == "all" else min(best_k, S))

    h, w = max(1, round(H * scale)), max(1, round(W * scale))
    work = images.dtype if dtype is None else dtype
    grey = _grey(images, (h, w)).to(work)  # (V, 1, h, w)
    Ks = scale_intrinsics(K, w / W, h / H) if (h, w) != (H, W) else K
    opts = dict(
        window=window,
        k=k,
        aggregation=aggregation,
        p1=p1,
        p2=p2,
        gamma=edge_gamma,
        paths=paths,
        box_radius=box_radius,
        subpixel=subpixel,
        median=median,
        chunk=chunk if chunk is not None else max(1, round(CHUNK_VOXELS / (h * w))),
    )

    disp, conf = _estimate(grey, Ks, cam_T_world, planes, **opts)  # (1, 1, h, w) each
    if consistency:
        order = [1, 0] + list(range(2, V))
        disp1, _ = _estimate(grey[order], Ks[order], cam_T_world[order], planes, **opts)
        T10 = relative_pose(cam_T_world[:1], cam_T_world[1:2])
        err, seen = geometric_error(disp, disp1, Ks[:1], Ks[1:2], T10)
        spacing = (
            (planes[1:] - planes[:-1]).abs().mean()
            if planes.numel() > 1
            else planes.new_tensor(1.0)
        )
        keep = seen & (err <= consistency_tol * spacing)  # verified by view 1
        disp = torch.where(keep, disp, torch.zeros_like(disp))
        conf = torch.where(keep, conf, torch.zeros_like(conf))
    disp, conf = disp.to(images.dtype), conf.to(images.dtype)
    if (h, w) != (H, W):
        disp, conf = _upsample(disp, conf, (H, W))
    return disp, conf


def _check_planes(planes: torch.Tensor) -> None:
    if not bool(valid_planes(planes).all()):
        raise ValueError("planes: expected finite disparities >= 0")
    if planes.numel() > 1:
        step = planes[1:] - planes[:-1]
        if not ((step > 0).all() or (step < 0).all()):
            raise ValueError(
                "planes: expected strictly increasing or strictly decreasing disparities"
            )


def _grey(images: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """``(V, C, H, W)`` -> ``(V, 1, h, w)`` grey, resized (antialiased), zero mean, unit std."""
    g = rgb_to_grayscale(images) if images.shape[1] == 3 else images
    if tuple(g.shape[-2:]) != size:
        g = F.interpolate(g, size=size, mode="bilinear", align_corners=False, antialias=True)
    mean = g.mean((1, 2, 3), keepdim=True)
    std = g.std((1, 2, 3), keepdim=True)
    return (g - mean) / std.clamp_min(torch.finfo(g.dtype).eps)


def _estimate(
    grey,
    K,
    cam_T_world,
    planes,
    *,
    window,
    k,
    aggregation,
    p1,
    p2,
    gamma,
    paths,
    box_radius,
    subpixel,
    median,
    chunk,
):
    """Disparity and confidence ``(1, 1, h, w)`` of view 0 at the working resolution."""
    V, _, h, w = grey.shape
    D = planes.shape[0]
    S = V - 1
    zncc = _costs.ZNCC(grey[0, 0], window // 2)
    sweeps = [
        _costs.GreySweep(
            grey[s],
            K[:1],
            K[s : s + 1],
            relative_pose(cam_T_world[:1], cam_T_world[s : s + 1]),
            (h, w),
            grey.dtype,
        )
        for s in range(1, V)
    ]
    # per voxel: the k lowest source costs (ascending), or the running sum when k = S; planes
    # in chunks outermost, so a chunk's buffers stay in cache while every source visits them
    best = grey.new_full((k, D, h, w), math.inf) if k < S else grey.new_zeros(1, D, h, w)
    for a in range(0, D, chunk):
        e = min(a + chunk, D)
        for sweep in sweeps:
            warped, valid = sweep(planes[a:e])  # (1, d, h, w), (d, h, w)
            cost = zncc(warped[0]).masked_fill_(~valid, _INVALID_COST)  # unseen: uncorrelated
            if k < S:
                _costs.insert_best_k(best[:, a:e], cost)
            else:
                best[0, a:e] += cost
    volume = best.mean(0) if k < S else best[0] / S  # (D, h, w)
    del best
    if aggregation == "sgm" and D > 1:
        volume = _costs.sgm(volume, p1, p2, paths=paths, guide=grey[0, 0], gamma=gamma)
    elif aggregation == "box":
        volume = _costs.box_mean(volume, box_radius)
    disp, conf = _winner(volume, planes, subpixel)
    if median > 1:
        disp = median_blur(disp[None, None], (median, median))[0, 0]
    return disp[None, None], conf[None, None]


def _winner(
    volume: torch.Tensor, planes: torch.Tensor, subpixel: bool
) -> tuple[torch.Tensor, torch.Tensor]:
    """Winner-take-all with an optional parabola fit; peak-ratio confidence. ``(h, w)`` each."""
    D = volume.shape[0]
    c1, idx = volume.min(0)  # (h, w)
    disp = planes[idx]
    if D < 3:
        return disp, torch.ones_like(c1)
    lo = (idx - 1).clamp_min(0)
    hi = (idx + 1).clamp_max(D - 1)
    c_lo = volume.gather(0, lo[None])[0]
    c_hi = volume.gather(0, hi[None])[0]
    # confidence: the best cost against the best one more than one plane away
    others = volume.clone().scatter_(0, torch.stack([lo, idx, hi]), math.inf)
    c2 = others.amin(0)
    del others
    conf = torch.where(
        c2 > 0, 1 - c1 / torch.where(c2 > 0, c2, torch.ones_like(c2)), torch.zeros_like(c2)
    ).clamp(0, 1)
    if subpixel:
        curv = c_lo - 2 * c1 + c_hi
        ok = (idx > 0) & (idx < D - 1) & (curv > 0)
        offset = torch.where(
            ok,
            (c_lo - c_hi) / (2 * torch.where(ok, curv, torch.ones_like(curv))),
            torch.zeros_like(curv),
        )
        offset = offset.clamp(-0.5, 0.5)
        # planes are monotonic: move towards the neighbour on the offset's side
        nb = torch.where(offset >= 0, planes[hi], planes[lo])
        disp = disp + offset.abs() * (nb - disp)
    return disp, conf


def _upsample(
    disp: torch.Tensor, conf: torch.Tensor, size: tuple[int, int]
) -> tuple[torch.Tensor, torch.Tensor]:
    """Bilinear upsampling; a pixel keeps an estimate only if every contributing one had one."""
    ok = (disp > 0).to(disp.dtype)
    up = F.interpolate(
        torch.cat([disp, conf, ok], 1), size=size, mode="bilinear", align_corners=False
    )
    keep = up[:, 2:3] > 1 - 1e-6
    zero = torch.zeros_like(up[:, :1])
    return torch.where(keep, up[:, :1], zero), torch.where(keep, up[:, 1:2], zero)
