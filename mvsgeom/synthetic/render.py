"""Exact ray casting of spheres and oriented boxes (the synthetic scenes' geometry).

Each pixel's ray is ``o + t w`` with ``w = R^T K^-1 (x, y, 1)``: ``w`` has unit z in the camera,
so the hit parameter ``t`` *is* the depth z along the optical axis, exactly (no interpolation,
no conversion from ray length). A box can be seen from outside (an object) or from inside (the
room around everything, so every ray hits something).

Convention: ``K (V, 3, 3)`` pixels with integer pixel centres, ``cam_T_world (V, 4, 4)`` world to
camera, OpenCV axes.
"""

from __future__ import annotations

import dataclasses
import math

import torch

from ..core.camera import pixel_rays

__all__ = ["Sphere", "Box", "Plane", "Hits", "cast_rays", "occluded", "footprint_covariance"]


@dataclasses.dataclass(frozen=True, eq=False)
class Sphere:
    """A sphere; ``rotation (3, 3)`` (columns = local axes in world) orients its solid texture."""

    center: torch.Tensor
    radius: float
    rotation: torch.Tensor


@dataclasses.dataclass(frozen=True, eq=False)
class Box:
    """An oriented box ``center + rotation @ l`` for ``|l_i| <= half_i``; ``inside`` = seen from within."""

    center: torch.Tensor
    rotation: torch.Tensor
    half: torch.Tensor
    inside: bool = False


@dataclasses.dataclass(frozen=True, eq=False)
class Plane:
    """A plane through ``center`` with normal ``rotation[:, 2]``, optionally bounded by half-spaces
    ``m . X <= e`` (``bounds``: pairs ``(m (3,), e)``); ``rotation`` columns are two in-plane axes
    and the normal, so a hit's ``local[:2]`` are its in-plane coordinates."""

    center: torch.Tensor
    rotation: torch.Tensor
    bounds: tuple[tuple[torch.Tensor, float], ...] = ()


@dataclasses.dataclass(frozen=True, eq=False)
class Hits:
    """Per-pixel result of :func:`cast_rays`, all ``(V, H, W, ...)``.

    Attributes:
        depth: z in the camera (``inf`` where nothing is hit).
        obj: index of the primitive hit (``-1`` none).
        face: box face ``2 * axis + (local coordinate > 0)``, 0 for spheres, ``4 + (normal
            faces +z)`` for planes.
        local: hit point in the primitive's frame ``(V, H, W, 3)``.
        normal: unit world normal facing the camera ``(V, H, W, 3)``.
        cosine: ``|<normal, unit ray>|`` ``(V, H, W)``.
        ray: the pixel's world ray direction (unit z in the camera) ``(V, H, W, 3)``.
    """

    depth: torch.Tensor
    obj: torch.Tensor
    face: torch.Tensor
    local: torch.Tensor
    normal: torch.Tensor
    cosine: torch.Tensor
    ray: torch.Tensor


def _rays(
    K: torch.Tensor, cam_T_world: torch.Tensor, height: int, width: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Origins ``(V, 3)`` and directions ``(V, H*W, 3)`` (unit z in the camera) in world."""
    R = cam_T_world[:, :3, :3]
    t = cam_T_world[:, :3, 3]
    origin = -(R.transpose(1, 2) @ t[..., None])[..., 0]  # (V, 3)
    cam_dir = pixel_rays(K, height, width).transpose(1, 2)  # (V, 3, P), z = 1
    return origin, (R.transpose(1, 2) @ cam_dir).transpose(1, 2).contiguous()  # world dir (V, P, 3)


def cast_rays(
    primitives: list[Sphere | Box | Plane],
    K: torch.Tensor,
    cam_T_world: torch.Tensor,
    height: int,
    width: int,
    *,
    eps: float = 1e-9,
) -> Hits:
    """Nearest hit of every pixel ray of every view.

    Args:
        primitives: spheres, boxes and planes (world frame); cameras must lie outside every
            object and inside every ``inside`` box.
        K: ``(V, 3, 3)``; its dtype and device are used throughout (float64 recommended).
        cam_T_world: ``(V, 4, 4)``.
        height, width: image size.
        eps: smallest accepted hit parameter.

    Returns:
        :class:`Hits`.

    Example:
        >>> import torch
        >>> K = torch.tensor([[[50.0, 0, 15.5], [0, 50, 11.5], [0, 0, 1]]], dtype=torch.float64)
        >>> T = torch.eye(4, dtype=torch.float64)[None]
        >>> s = Sphere(torch.tensor([0.0, 0, 5], dtype=torch.float64), 1.0, torch.eye(3, dtype=torch.float64))
        >>> h = cast_rays([s], K, T, 24, 32)
        >>> round(h.depth.min().item(), 6)  # the sphere's front point, seen near the image centre
        4.0
    """
    V = K.shape[0]
    dtype, device = K.dtype, K.device
    origin, dirs = _rays(K, cam_T_world, height, width)
    P = dirs.shape[1]
    spheres = [(i, p) for i, p in enumerate(primitives) if isinstance(p, Sphere)]
    boxes = [(i, p) for i, p in enumerate(primitives) if isinstance(p, Box)]
    best_t = torch.full((V, P), math.inf, dtype=dtype, device=device)
    best_obj = torch.full((V, P), -1, dtype=torch.long, device=device)
    best_face = torch.zeros((V, P), dtype=torch.long, device=device)
    inf = torch.tensor(math.inf, dtype=dtype, device=device)
    tiny = torch.finfo(dtype).tiny
    if spheres:
        c = torch.stack([p.center for _, p in spheres]).to(device, dtype)  # (S, 3)
        r = torch.tensor([p.radius for _, p in spheres], dtype=dtype, device=device)
        oc = origin[:, None, :] - c[None]  # (V, S, 3)
        b = torch.einsum("vpk,vsk->vps", dirs, oc)
        a = (dirs * dirs).sum(-1, keepdim=True)  # (V, P, 1)
        cc = (oc * oc).sum(-1) - r**2  # (V, S)
        disc = b * b - a * cc[:, None, :]
        root = torch.sqrt(disc.clamp(min=0))
        # numerically stable near root: t = cc / (-b + root) (equals (-b - root) / a)
        t = cc[:, None, :] / (-b + root)
        t = torch.where((disc >= 0) & (b < 0) & (t > eps), t, torch.full_like(t, math.inf))
        tmin, k = t.min(-1)
        ids = torch.tensor([i for i, _ in spheres], device=device)
        better = tmin < best_t
        best_t = torch.where(better, tmin, best_t)
        best_obj = torch.where(better, ids[k], best_obj)
        best_face = torch.where(better, torch.zeros_like(best_face), best_face)
    for i, box in boxes:
        c = box.center.to(device, dtype)
        Rb = box.rotation.to(device, dtype)
        h = box.half.to(device, dtype)
        ol = (origin - c) @ Rb  # (V, 3) ray origins in the box frame
        dl = dirs @ Rb  # (V, P, 3) directions in the box frame
        inv = 1.0 / torch.where(dl.abs() < tiny, torch.full_like(dl, tiny), dl)
        lo_b = (-h - ol[:, None]) * inv
        hi_b = (h - ol[:, None]) * inv
        lo = torch.minimum(lo_b, hi_b).unbind(-1)
        hi = torch.maximum(lo_b, hi_b).unbind(-1)
        if box.inside:  # exit point: the smallest far slab
            t01 = torch.minimum(hi[0], hi[1])
            tfar = torch.minimum(t01, hi[2])
            axis = torch.where(hi[2] <= t01, 2, torch.where(hi[1] <= hi[0], 1, 0))
            tnear = torch.maximum(torch.maximum(lo[0], lo[1]), lo[2])
            t = torch.where((tnear <= tfar) & (tfar > eps), tfar, inf)
            positive = dl.gather(-1, axis[..., None])[..., 0] > 0
        else:  # entry point: the largest near slab
            t01 = torch.maximum(lo[0], lo[1])
            tnear = torch.maximum(t01, lo[2])
            axis = torch.where(lo[2] >= t01, 2, torch.where(lo[1] >= lo[0], 1, 0))
            tfar = torch.minimum(torch.minimum(hi[0], hi[1]), hi[2])
            t = torch.where((tnear <= tfar) & (tnear > eps), tnear, inf)
            positive = dl.gather(-1, axis[..., None])[..., 0] < 0
        better = t < best_t
        best_t = torch.where(better, t, best_t)
        best_obj = torch.where(better, i, best_obj)
        best_face = torch.where(better, 2 * axis + positive.long(), best_face)

    for i, plane in enumerate(primitives):
        if not isinstance(plane, Plane):
            continue
        n = plane.rotation[:, 2].to(device, dtype)
        den = dirs @ n  # (V, P)
        num = (plane.center.to(device, dtype) - origin) @ n  # (V,)
        t = num[:, None] / torch.where(den == 0, torch.ones_like(den), den)
        ok = (den != 0) & torch.isfinite(t) & (t > eps)
        X = origin[:, None, :] + torch.where(ok, t, torch.zeros_like(t))[..., None] * dirs
        for m, e in plane.bounds:
            ok = ok & (X @ m.to(device, dtype) <= e)
        t = torch.where(ok, t, inf)
        better = t < best_t
        best_t = torch.where(better, t, best_t)
        best_obj = torch.where(better, i, best_obj)
        best_face = torch.where(better, 4 + (den < 0).long(), best_face)

    # hit geometry of the winning primitive
    point = origin[:, None, :] + best_t.clamp(max=torch.finfo(dtype).max)[..., None] * dirs
    C = torch.stack([p.center for p in primitives]).to(device, dtype)  # (O, 3)
    Rs = torch.stack([p.rotation for p in primitives]).to(device, dtype)  # (O, 3, 3)
    is_sphere = torch.tensor([isinstance(p, Sphere) for p in primitives], device=device)
    radius = torch.tensor(
        [p.radius if isinstance(p, Sphere) else 1.0 for p in primitives], dtype=dtype, device=device
    )
    flip = torch.tensor(
        [-1.0 if getattr(p, "inside", False) else 1.0 for p in primitives],
        dtype=dtype,
        device=device,
    )
    o = best_obj.clamp(min=0)
    rel = point - C[o]  # (V, P, 3)
    R_o = Rs[o]  # (V, P, 3, 3)
    local = torch.einsum("vpk,vpkj->vpj", rel, R_o)
    axis, sign = best_face // 2, (best_face % 2).to(dtype) * 2 - 1
    n_local = torch.zeros_like(local).scatter_(-1, axis[..., None], (sign * flip[o])[..., None])
    n_box = torch.einsum("vpj,vpkj->vpk", n_local, R_o)
    normal = torch.where(is_sphere[o][..., None], rel / radius[o][..., None], n_box)
    unit = dirs / dirs.norm(dim=-1, keepdim=True)
    cosine = (normal * unit).sum(-1).abs()
    shape = (V, height, width)
    return Hits(
        best_t.reshape(shape),
        best_obj.reshape(shape),
        best_face.reshape(shape),
        local.reshape(*shape, 3),
        normal.reshape(*shape, 3),
        cosine.reshape(shape),
        dirs.reshape(*shape, 3),
    )


def occluded(
    primitives: list[Sphere | Box | Plane],
    points: torch.Tensor,
    directions: torch.Tensor,
    max_t: torch.Tensor | None = None,
    *,
    ignore: torch.Tensor | None = None,
    eps: float = 1e-6,
) -> torch.Tensor:
    """Whether the segment ``points + t directions``, ``eps < t < max_t``, hits a sphere or an
    outside box (shadow rays; ``inside`` boxes and planes are ignored: lights are in the room).

    Args:
        primitives: as for :func:`cast_rays`.
        points: ``(N, 3)`` ray origins (surface points).
        directions: ``(N, 3)`` unit directions towards the light.
        max_t: ``(N,)`` distance to the light (default infinite: a directional light).
        ignore: optional ``(N,)`` index of a primitive each ray skips (the convex primitive its
            point lies on, which cannot shadow it where it faces the light).
        eps: smallest accepted hit parameter (world units): a point on a surface is blocked by
            its own primitive exactly when the ray enters it (the chord beyond ``eps``).

    Returns:
        ``(N,)`` bool.

    Example:
        >>> s = Sphere(torch.tensor([0.0, 0, 5], dtype=torch.float64), 1.0, torch.eye(3, dtype=torch.float64))
        >>> o = torch.zeros(2, 3, dtype=torch.float64)
        >>> d = torch.tensor([[0.0, 0, 1], [1.0, 0, 0]], dtype=torch.float64)
        >>> occluded([s], o, d).tolist(), occluded([s], o, d, torch.tensor([3.0, 3.0], dtype=torch.float64)).tolist()
        ([True, False], [False, False])
    """
    N = points.shape[0]
    dtype, device = points.dtype, points.device
    tmax = torch.full((N,), math.inf, dtype=dtype, device=device) if max_t is None else max_t
    tiny = torch.finfo(dtype).tiny
    blocked = torch.zeros(N, dtype=torch.bool, device=device)
    for i, p in enumerate(primitives):
        hit = None
        if isinstance(p, Sphere):
            oc = points - p.center.to(device, dtype)
            b = (directions * oc).sum(-1)
            cc = (oc * oc).sum(-1) - p.radius**2
            disc = b * b - (directions * directions).sum(-1) * cc
            root = torch.sqrt(disc.clamp(min=0))
            t1 = -b - root
            t2 = -b + root
            # the chord (t1, t2) meets (eps, max_t); a point on the surface is blocked iff the ray goes in
            hit = (disc > 0) & (t2 > eps) & (t1.clamp(min=eps) < tmax)
        elif isinstance(p, Box) and not p.inside:
            Rb = p.rotation.to(device, dtype)
            h = p.half.to(device, dtype)
            ol = (points - p.center.to(device, dtype)) @ Rb
            dl = directions @ Rb
            inv = 1.0 / torch.where(dl.abs() < tiny, torch.full_like(dl, tiny), dl)
            lo_b, hi_b = (-h - ol) * inv, (h - ol) * inv
            tnear = torch.minimum(lo_b, hi_b).amax(-1)
            tfar = torch.maximum(lo_b, hi_b).amin(-1)
            hit = (tnear <= tfar) & (tfar > eps) & (tnear.clamp(min=eps) < tmax)
        if hit is not None:
            blocked |= hit if ignore is None else hit & (ignore != i)
    return blocked


def footprint_covariance(
    hits: Hits, K: torch.Tensor, index: torch.Tensor | None = None, *, min_cosine: float = 0.1
) -> tuple[torch.Tensor, torch.Tensor]:
    """Covariance of pixel footprints on the surfaces they see (world frame), and ``w^2``.

    A pixel subtends about ``1 / f`` radians (``f = sqrt(fx fy)``), i.e. a width ``w = l / f`` at
    ray length ``l``; on a surface tilted by ``theta`` to the ray it stretches to ``w / cos``
    along the ray's projection ``e`` on the tangent plane: ``C = w^2 (P + (1/cos^2 - 1) e e^T)``
    with ``P = I - n n^T``. ``cos`` is clamped below at ``min_cosine``.

    Args:
        hits: from :func:`cast_rays`.
        K: ``(V, 3, 3)``.
        index: optional flat indices into ``(V, H, W)``: only those pixels (``(M, 3, 3)`` and
            ``(M,)``); default all (``(V, H, W, 3, 3)`` and ``(V, H, W)``).
    """
    dtype = hits.depth.dtype
    V, H, W = hits.depth.shape
    f = torch.sqrt(K[:, 0, 0] * K[:, 1, 1]).to(dtype)[:, None, None].expand(V, H, W)
    pick = (
        (lambda t: t.reshape(V * H * W, *t.shape[3:])[index])
        if index is not None
        else (lambda t: t)
    )
    n, ray, depth, cos, f = (
        pick(hits.normal),
        pick(hits.ray),
        pick(hits.depth),
        pick(hits.cosine),
        pick(f),
    )
    norm = ray.norm(dim=-1)
    unit = ray / norm[..., None]
    w2 = (depth * norm / f) ** 2
    cos = cos.clamp(min=min_cosine)
    tangent = unit - (unit * n).sum(-1, keepdim=True) * n
    e = tangent / tangent.norm(dim=-1, keepdim=True).clamp(min=1e-12)
    eye = torch.eye(3, dtype=dtype, device=n.device)
    P = eye - n[..., :, None] * n[..., None, :]
    C = P + (1.0 / cos**2 - 1.0)[..., None, None] * (e[..., :, None] * e[..., None, :])
    return w2[..., None, None] * C, w2
