"""Exact synthetic piecewise-planar scenes for tests and benchmarks (private).

A scene is a list of planar patches in world coordinates, each with a band-limited procedural
texture (a sum of sinusoids in the patch's own coordinates). Every pixel of every camera is
rendered by exact ray-patch intersection: the depth is the nearest hit along the pixel's ray
and the colour is the texture at that 3-D point, so depths and images of all views agree
exactly (up to float rounding), occlusions included.

Convention: ``cam_T_world`` world to camera, OpenCV axes (x right, y down, z forward),
integer pixel centres; depth is ``z`` in the camera, ``0`` where a ray hits nothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from ..core.camera import look_at as _look_at
from .render import Plane, cast_rays

__all__ = ["Patch", "look_at", "as_plane", "render", "default_scene", "plane_distance"]


@dataclass(frozen=True)
class Patch:
    """A planar patch: ``origin + a e1 + b e2`` for ``|a| <= half[0]``, ``|b| <= half[1]``."""

    origin: tuple[float, float, float]
    e1: tuple[float, float, float]
    e2: tuple[float, float, float]
    half: tuple[float, float] = (math.inf, math.inf)
    seed: int = 0
    wavelength: float = 0.05  # shortest texture wavelength, in world units


def look_at(center, target, dtype=torch.float64) -> torch.Tensor:
    """``mvsgeom.look_at`` of two points given as sequences: ``(4, 4)`` ``cam_T_world``."""
    return _look_at(torch.as_tensor(center, dtype=dtype), torch.as_tensor(target, dtype=dtype))


def _texture(a: torch.Tensor, b: torch.Tensor, patch: Patch) -> torch.Tensor:
    g = torch.Generator().manual_seed(patch.seed)
    n = 24
    theta = torch.rand(n, generator=g, dtype=torch.float64) * 2 * math.pi
    # wavelengths log-uniform between patch.wavelength and 8x it; amplitude ~ wavelength
    lam = patch.wavelength * 8 ** torch.rand(n, generator=g, dtype=torch.float64)
    phase = torch.rand(n, generator=g, dtype=torch.float64) * 2 * math.pi
    amp = lam / lam.sum()
    theta, lam, phase, amp = (t.to(a.dtype) for t in (theta, lam, phase, amp))
    arg = (2 * math.pi / lam) * (a[..., None] * theta.cos() + b[..., None] * theta.sin()) + phase
    return 0.5 + 0.9 * (amp * arg.sin()).sum(-1)


def as_plane(patch: Patch, dtype: torch.dtype = torch.float64) -> Plane:
    """The patch as a renderer :class:`~mvsgeom.synthetic.render.Plane` (bounded where ``half`` is finite)."""
    o, e1, e2 = (torch.tensor(x, dtype=dtype) for x in (patch.origin, patch.e1, patch.e2))
    bounds = tuple(
        (sign * e, float(h + sign * (e @ o)))
        for e, h in ((e1, patch.half[0]), (e2, patch.half[1]))
        if math.isfinite(h)
        for sign in (1.0, -1.0)
    )
    return Plane(o, torch.stack([e1, e2, torch.linalg.cross(e1, e2)], 1), bounds)


def render(
    patches: list[Patch], K: torch.Tensor, cam_T_world: torch.Tensor, height: int, width: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Render ``(V, 3, H, W)`` images and ``(V, 1, H, W)`` exact depths (0 = no hit).

    Ray cast by ``render.cast_rays`` (the patches as bounded planes); ``K (V, 3, 3)`` and
    ``cam_T_world (V, 4, 4)`` set the dtype; colour channels are the texture at the hit's
    in-plane coordinates scaled by a per-patch tint.
    """
    dtype = K.dtype
    hits = cast_rays([as_plane(p, dtype) for p in patches], K, cam_T_world, height, width)
    value = torch.zeros(*hits.depth.shape, 3, dtype=dtype)  # (V, H, W, 3)
    for i, p in enumerate(patches):
        tex = _texture(hits.local[..., 0], hits.local[..., 1], p)
        tint = torch.tensor([1.0, 0.9 - 0.2 * (i % 3), 0.7 + 0.15 * (i % 2)], dtype=dtype)
        value = torch.where((hits.obj == i)[..., None], tex[..., None] * tint, value)
    depth = torch.where(torch.isfinite(hits.depth), hits.depth, torch.zeros_like(hits.depth))
    return value.permute(0, 3, 1, 2).clamp(0, 1), depth[:, None]


def default_scene(
    num_views: int = 3,
    height: int = 48,
    width: int = 64,
    *,
    card: bool = True,
    baseline: float = 0.3,
    dtype: torch.dtype = torch.float64,
) -> dict[str, torch.Tensor]:
    """A tilted textured background plane about 4 units away and, optionally, a card in front.

    Cameras sit on a small circle of radius ``baseline`` around the reference (view 0, at the
    origin), all looking at the point ``(0, 0, 4)``. Focal length ``0.9 * width``.

    Returns:
        ``{"images" (V, 3, H, W), "depth" (V, 1, H, W), "K" (V, 3, 3), "cam_T_world" (V, 4, 4),
        "patches": list of Patch}``.
    """
    f = 0.9 * width
    K = torch.tensor([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1]], dtype=dtype)
    Ts = [look_at((0.0, 0.0, 0.0), (0.0, 0.0, 4.0), dtype)]
    for i in range(1, num_views):
        ang = 2 * math.pi * (i - 1) / max(1, num_views - 1)
        Ts.append(
            look_at(
                (baseline * math.cos(ang), baseline * math.sin(ang), 0.0), (0.0, 0.0, 4.0), dtype
            )
        )
    tilt = 0.35
    wl = 4.0 * 4.0 / f  # shortest wavelength ~4 px at the background's depth
    patches = [
        Patch(
            (0.0, 0.0, 4.5),
            (1.0, 0.0, 0.0),
            (0.0, math.cos(tilt), math.sin(tilt)),
            seed=1,
            wavelength=wl,
        )
    ]
    if card:
        patches.append(
            Patch(
                (0.3, 0.1, 3.2),
                (math.cos(0.3), 0.0, -math.sin(0.3)),
                (0.0, 1.0, 0.0),
                (0.55, 0.45),
                seed=2,
                wavelength=0.8 * wl,
            )
        )
    images, depth = render(patches, K.expand(num_views, 3, 3), torch.stack(Ts), height, width)
    return {
        "images": images,
        "depth": depth,
        "K": K.expand(num_views, 3, 3).clone(),
        "cam_T_world": torch.stack(Ts),
        "patches": patches,
    }


def plane_distance(points: torch.Tensor, patches: list[Patch]) -> torch.Tensor:
    """``(N,)`` distance of each ``(N, 3)`` point to the nearest patch's (infinite) plane."""
    dists = []
    for p in patches:
        o, e1, e2 = (
            torch.tensor(x, dtype=points.dtype, device=points.device)
            for x in (p.origin, p.e1, p.e2)
        )
        dists.append(((points - o) @ torch.linalg.cross(e1, e2)).abs())
    return torch.stack(dists).amin(0)
