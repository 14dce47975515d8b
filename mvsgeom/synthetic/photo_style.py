"""Options that make ``synthetic_scene`` look like photographs of real scenes, and their pieces.

:class:`PhotoSceneOptions` (``synthetic_scene(seed, style="photo")`` uses its defaults) turns on,
each separately:

* photo textures: photographs of a :class:`~mvsgeom.synthetic.photos.PhotoBank` on surfaces
  (``textures.ImageTexture``), with a random crop (offset), scale, rotation, tint, saturation and
  gamma (:func:`photo_texture`);
* shading: ambient plus a few directional or point lights, Lambertian with the exact normals of the
  ray caster (:func:`lambert_shading`): a function of the surface point only, so every view sees
  the same colour of a point;
* a camera pipeline per view (``sensor.SensorEffects``: exposure, white balance, blur, noise,
  gamma, JPEG), on the images only;
* thin structures (poles and bars, a few pixels wide) in front of the background
  (:func:`thin_structures`);
* camera rigs of real use (:func:`rig_poses`): ``"demon"`` (short baselines, mostly forward motion,
  the DeMoN / SUN3D / RGB-D video pairs), ``"eth3d"`` (wide baselines looking at a common target,
  ETH3D-like photo collections) or ``"default"`` (the renderer's own), or ``"mixed"``;
* a depth scale range (the room's units times a log-uniform factor: depths ~0.5 to ~100);
* plane ranges the way test-time protocols draw them (:func:`protocol_ranges`, ``mvsgeom.core.ranges``):
  ``"eth3d_sparse"`` from sparse points seen in each view (1st / 99th percentile, padded by
  1.333), ``"demon_gt"`` from GT percentiles (10th / 90th, padded by 1.3), or ``"mixed"``.

Every option has an off value (``PhotoSceneOptions.off()``), and with all of them off the scene is
bit-identical to the default one: the new randomness comes from extra ``SeedSequence`` children, and
the default streams are drawn exactly as before.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from kornia.geometry.conversions import axis_angle_to_rotation_matrix

from ..core.camera import look_at, pixel_rays
from ..core.ranges import range_from_gt_percentiles, range_from_sparse_points
from .photos import PhotoBank
from .render import Hits, occluded
from .sensor import SensorEffects
from .textures import ImageTexture

__all__ = [
    "PhotoSceneOptions",
    "RIGS",
    "PLANE_CHOICES",
    "photo_texture",
    "lambert_shading",
    "thin_structures",
    "rig_poses",
    "rig_reach",
    "protocol_ranges",
    "point_band_limit",
]

RIGS = ("default", "demon", "eth3d")
SHADOW_SAMPLES = 6  # shadow rays per light and point (an area light)
SHADOW_SPREAD = 0.1  # its angular radius (directional, radians) / radius as a share of d0 (point)
PLANE_CHOICES = ("eth3d_sparse", "demon_gt")
RIG_P = (0.2, 0.4, 0.4)  # "mixed": default, demon, eth3d


def _pair(name: str, v, *, positive: bool = True) -> None:
    if v is None:
        return
    lo, hi = v
    if not (lo <= hi and (lo > 0 if positive else lo >= 0)):
        raise ValueError(
            f"{name}: expected (lo, hi) with {'0 <' if positive else '0 <='} lo <= hi, got {v!r}"
        )


@dataclasses.dataclass(frozen=True)
class PhotoSceneOptions:
    """Photo-like rendering options of ``synthetic_scene`` (``photo=...``; ``style="photo"`` = the defaults).

    Args:
        photos: the photo bank (default: the ``textures`` bank given to ``synthetic_scene``,
            else a fresh ``PhotoBank()`` of scikit-image's photos, loaded per call); pass
            ``PhotoBank(["my/photos"])`` to add your own.
        photo_textures: share of surfaces with a photograph (the rest get procedural waves), or
            None: the default textures (``natural_textures`` and the default bank).
        texture_scale: log-uniform range of a photo's world width relative to its surface.
        texture_colour: standard deviation of a photo texture's log tint per channel.
        texture_saturation: uniform range of its saturation.
        texture_gamma: standard deviation of its log gamma.
        lights: inclusive range of the number of lights, or None: the default single light.
        ambient: uniform range of the ambient share of the light.
        point_lights: probability that a light is a point light near the ceiling (else directional).
        thin_structures: inclusive range of the number of poles / bars, or None.
        rig: ``"default"``, ``"demon"``, ``"eth3d"``, ``"mixed"`` (random per scene), or None: the
            default rig (``baseline`` applies).
        scale: log-uniform range of the scene's unit (the room is 6..14 units deep times it), or
            None: the default ``(0.5, 10)``.
        sensor: per-view camera effects (``SensorEffects()`` = none).
        planes: ``"eth3d_sparse"``, ``"demon_gt"``, ``"mixed"``, or None: the exact GT range.
        sparse_points: number of sparse points drawn for ``"eth3d_sparse"``.
        per_point_band_limit: band-limit photo textures per surface point
            (:func:`point_band_limit`: sharp where every view sees the surface closely) instead of
            per surface (its worst pixel footprint everywhere, which blurs a whole floor).
        shadows: the objects cast soft shadows (``SHADOW_SAMPLES`` shadow rays per light towards
            a small area light, ``render.occluded``). Off by default: the shading stays an exact
            function of the point, but shadow edges are not band-limited, so on surfaces seen at
            grazing angles they alias (the GT warp check's 95th percentile rises to 0.046 on
            some seeds, from 0.006).

    Example:
        >>> PhotoSceneOptions.off().enabled, PhotoSceneOptions().enabled
        (False, True)
    """

    photos: PhotoBank | None = None
    photo_textures: float | None = 0.85
    texture_scale: tuple[float, float] = (0.15, 1.5)
    texture_colour: float = 0.12
    texture_saturation: tuple[float, float] = (0.6, 1.3)
    texture_gamma: float = 0.2
    lights: tuple[int, int] | None = (1, 3)
    ambient: tuple[float, float] = (0.15, 0.45)
    point_lights: float = 0.5
    thin_structures: tuple[int, int] | None = (1, 4)
    rig: str | None = "mixed"
    scale: tuple[float, float] | None = (0.4, 8.0)
    sensor: SensorEffects = SensorEffects(
        exposure=0.25,
        white_balance=0.06,
        gamma=0.1,
        blur=1.0,
        noise=(0.002, 0.02),
        jpeg=(40, 95),
        jpeg_probability=0.5,
    )
    planes: str | None = "mixed"
    sparse_points: int = 600
    per_point_band_limit: bool = True
    shadows: bool = False

    def __post_init__(self) -> None:
        if self.photo_textures is not None and not 0 <= self.photo_textures <= 1:
            raise ValueError(
                f"photo_textures: expected a share in [0, 1] or None, got {self.photo_textures!r}"
            )
        _pair("texture_scale", self.texture_scale)
        _pair("texture_saturation", self.texture_saturation, positive=False)
        _pair("ambient", self.ambient, positive=False)
        _pair("scale", self.scale)
        if self.lights is not None and not (1 <= self.lights[0] <= self.lights[1]):
            raise ValueError(f"lights: expected (lo, hi) with 1 <= lo <= hi, got {self.lights!r}")
        if self.thin_structures is not None and not (
            0 <= self.thin_structures[0] <= self.thin_structures[1]
        ):
            raise ValueError(
                f"thin_structures: expected (lo, hi) with 0 <= lo <= hi, got {self.thin_structures!r}"
            )
        if self.rig is not None and self.rig not in RIGS + ("mixed",):
            raise ValueError(f"rig: expected one of {RIGS + ('mixed',)} or None, got {self.rig!r}")
        if self.planes is not None and self.planes not in PLANE_CHOICES + ("mixed",):
            raise ValueError(
                f"planes: expected one of {PLANE_CHOICES + ('mixed',)} or None, got {self.planes!r}"
            )
        if self.sparse_points < 10:
            raise ValueError(f"sparse_points: expected at least 10, got {self.sparse_points!r}")

    @classmethod
    def from_mapping(cls, changes: Mapping[str, Any]) -> PhotoSceneOptions:
        """The defaults with ``changes`` replaced: a plain mapping, as a command line or a JSON
        file gives it (lists become tuples; ``sensor`` None means no sensor effects, a mapping
        replaces fields of the default ``SensorEffects``). ValueError naming an unknown key.

        Example:
            >>> o = PhotoSceneOptions.from_mapping({"lights": None, "sensor": None, "texture_scale": [0.5, 1]})
            >>> o.lights, o.sensor.enabled, o.texture_scale, o.thin_structures
            (None, False, (0.5, 1), (1, 4))
        """
        known = {f.name for f in dataclasses.fields(cls)} - {"photos"}
        values: dict[str, Any] = {}
        for key, value in changes.items():
            if key not in known:
                raise ValueError(f"unknown PhotoSceneOptions field {key!r}; known: {sorted(known)}")
            if key == "sensor":
                value = (
                    SensorEffects()
                    if value is None
                    else value
                    if isinstance(value, SensorEffects)
                    else dataclasses.replace(
                        cls().sensor, **{k: _tuple(v) for k, v in dict(value).items()}
                    )
                )
            values[key] = _tuple(value)
        return dataclasses.replace(cls(), **values)

    @classmethod
    def off(cls) -> PhotoSceneOptions:
        """Every option off: ``synthetic_scene(seed, photo=PhotoSceneOptions.off())`` is the default scene."""
        return cls(
            photo_textures=None,
            lights=None,
            thin_structures=None,
            rig=None,
            scale=None,
            sensor=SensorEffects(),
            planes=None,
            per_point_band_limit=False,
            shadows=False,
        )

    @property
    def enabled(self) -> bool:
        """Whether any option is on."""
        return dataclasses.replace(self, photos=None) != PhotoSceneOptions.off()


def _tuple(value: Any) -> Any:
    return tuple(value) if isinstance(value, list) else value


def _rot(axis: np.ndarray, angle: float) -> np.ndarray:
    aa = torch.from_numpy(np.asarray(axis, float) / np.linalg.norm(axis) * angle)[None]
    return axis_angle_to_rotation_matrix(aa)[0].numpy()


def photo_texture(
    rng: np.random.Generator, bank: PhotoBank, size: float, opts: PhotoSceneOptions
) -> ImageTexture:
    """A random photograph of ``bank`` for a surface about ``size`` world units wide.

    Draws the photo, its world width ``size * s`` (``s`` log-uniform in ``opts.texture_scale``),
    a crop offset anywhere in one image period, an in-plane rotation in ``[-pi, pi)``, a tint
    ``exp(N(0, texture_colour))`` per channel, a saturation and a gamma.

    Example:
        >>> t = photo_texture(np.random.default_rng(0), PhotoBank(), 2.0, PhotoSceneOptions())
        >>> t.evaluate(torch.zeros(4, 2, dtype=torch.float64), 0.05).shape
        torch.Size([4, 3])
    """
    idx = int(rng.integers(len(bank)))
    lo, hi = opts.texture_scale
    width = size * float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
    offset = (float(rng.uniform(0, 2 * width)), float(rng.uniform(0, 2 * width)))
    angle = float(rng.uniform(-math.pi, math.pi))
    tint = tuple(float(v) for v in np.exp(rng.normal(0, opts.texture_colour, 3)))
    saturation = float(rng.uniform(*opts.texture_saturation))
    gamma = float(np.exp(rng.normal(0, opts.texture_gamma)))
    return ImageTexture(
        bank.image(idx),
        size=width,
        offset=offset,
        angle=angle,
        tint=tint,
        pyramid_levels=bank.pyramid(idx),
        saturation=saturation,
        gamma=gamma,
    )


def point_band_limit(
    hits: Hits,
    sel: torch.Tensor,
    cam_T_rig: torch.Tensor,
    K: torch.Tensor,
    prim,
    *,
    min_cosine: float = 0.1,
) -> torch.Tensor:
    """``(N,)`` worst pixel footprint over all views of the surface points hit at ``sel``.

    For a point ``X`` with normal ``n`` and every camera ``u`` (centre ``C_u``, focal ``f_u``):
    ``|X - C_u| / f_u / max(cos_u, min_cosine)`` with ``cos_u = |<n, X - C_u>| / |X - C_u|``,
    maximised over ``u`` (whether ``u`` sees ``X`` or not), so it is a function of the point alone
    and a texture filtered by it is the same in every view.
    """
    R = cam_T_rig[:, :3, :3]
    C = -(R.transpose(1, 2) @ cam_T_rig[:, :3, 3:])[..., 0]  # (V, 3)
    X = (C[:, None, None, :] + hits.depth[..., None] * hits.ray)[sel]  # (N, 3)
    n = hits.normal[sel]
    d = X[:, None, :] - C[None]  # (N, V, 3)
    dist = d.norm(dim=-1).clamp(min=1e-12)
    cos = ((n[:, None, :] * d).sum(-1).abs() / dist).clamp(min=min_cosine)
    f = torch.sqrt(K[:, 0, 0] * K[:, 1, 1])
    return (dist / f / cos).amax(1)


def lambert_shading(
    rng: np.random.Generator,
    hits: Hits,
    cam_T_rig: torch.Tensor,
    opts: PhotoSceneOptions,
    room: dict,
    scale: float,
    primitives: list | None = None,
) -> torch.Tensor:
    """``(V, H, W, 3)`` shading: ambient plus ``opts.lights`` Lambertian lights, coloured.

    ``shade(X) = a c_a + sum_k w_k c_k f_k(X) max(0, <n(X), l_k(X)>)`` with ``l_k`` the unit
    direction to light k (fixed for a directional light; towards its position for a point light,
    whose falloff is ``f = 2 / (1 + (d / d0)^2)``, ``d0`` half the room's size), times 0 where
    ``primitives`` (given and ``opts.shadows``) block the way to the light. Every term is a
    function of the surface point ``X`` and its normal only, never of the view.
    """
    dtype, dev = hits.depth.dtype, hits.depth.device
    n_lights = int(rng.integers(opts.lights[0], opts.lights[1] + 1))
    ambient = float(rng.uniform(*opts.ambient))
    amb_col = np.exp(rng.normal(0, 0.05, 3))
    weights = rng.dirichlet(np.ones(n_lights)) * (1 - ambient) * rng.uniform(1.1, 1.5)
    R_rc = cam_T_rig[:, :3, :3]
    centres = -(R_rc.transpose(1, 2) @ cam_T_rig[:, :3, 3:])[
        ..., 0
    ]  # (V, 3) camera centres in the rig frame
    X = centres[:, None, None, :] + hits.depth[..., None] * hits.ray  # (V, H, W, 3) surface points
    n = hits.normal
    shade = (
        torch.tensor(ambient * amb_col, dtype=dtype, device=dev)
        .expand(*hits.depth.shape, 3)
        .clone()
    )
    rc, rR, rh = room["centre"], room["rotation"], room["half"]
    d0 = 0.5 * float(np.linalg.norm(rh)) * scale
    for k in range(n_lights):
        col = torch.tensor(np.exp(rng.normal(0, 0.08, 3)), dtype=dtype, device=dev)
        point = rng.uniform() < opts.point_lights
        loc = (
            np.array([rng.uniform(-0.8, 0.8), -rng.uniform(0.5, 0.95), rng.uniform(-0.6, 0.9)]) * rh
        )
        direction = rng.normal(0, 0.6, 3) + np.array([0.0, -1.5, -0.6])
        if point:
            pos = torch.tensor((rc + rR @ loc) * scale, dtype=dtype, device=dev)
            L = pos - X
            d = L.norm(dim=-1, keepdim=True).clamp(min=1e-9)
            cos = ((n * L / d).sum(-1)).clamp(min=0) * (2.0 / (1.0 + (d[..., 0] / d0) ** 2))
        else:
            lt = torch.tensor(direction / np.linalg.norm(direction), dtype=dtype, device=dev)
            cos = (n @ lt).clamp(min=0)
        jitter = rng.normal(
            size=(SHADOW_SAMPLES, 3)
        )  # drawn whatever the options (fixed stream use)
        if primitives is not None and opts.shadows:
            lit = cos > 0
            Xl, vis = X[lit], torch.zeros(int(lit.sum()), dtype=dtype, device=dev)
            own = hits.obj[lit]  # convex primitives do not shadow their own lit side
            for j in range(SHADOW_SAMPLES):  # an area light: soft shadows
                if point:
                    Lj = (
                        pos
                        + torch.tensor(jitter[j] * SHADOW_SPREAD * d0, dtype=dtype, device=dev)
                        - Xl
                    )
                    reach_j = Lj.norm(dim=-1).clamp(min=1e-9)
                    dj = Lj / reach_j[:, None]
                else:
                    dj = lt + torch.tensor(jitter[j] * SHADOW_SPREAD, dtype=dtype, device=dev)
                    dj, reach_j = (dj / dj.norm()).expand_as(Xl), None
                vis += (~occluded(primitives, Xl, dj, reach_j, ignore=own, eps=1e-6 * scale)).to(
                    dtype
                )
            cos = cos.masked_scatter(lit, cos[lit] * vis / SHADOW_SAMPLES)
        shade = shade + float(weights[k]) * cos[..., None] * col
    return shade


def thin_structures(
    rng: np.random.Generator, room: dict, count: tuple[int, int], texture
) -> list[tuple[str, dict, list]]:
    """Poles (vertical, standing on the floor) and bars (horizontal), each a thin box a few pixels wide.

    Args:
        rng: the only source of randomness.
        room: the layout's room (``centre``, ``rotation``, ``half``, ``back``, ``tan_half``,
            ``aspect``, ``cam_radius``), rig frame, rig units.
        count: inclusive range of how many.
        texture: ``size -> texture`` for their surfaces.

    Returns:
        ``[("box", params, faces)]`` in the layout's format.
    """
    out = []
    rc, rR, rh = room["centre"], room["rotation"], room["half"]
    back, tan_half, aspect = room["back"], room["tan_half"], room["aspect"]
    for _ in range(int(rng.integers(count[0], count[1] + 1))):
        for _attempt in range(20):
            z = rng.uniform(0.25, 0.85) * back
            x = rng.uniform(-0.9, 0.9) * tan_half * z
            r = z * tan_half * rng.uniform(0.012, 0.04)
            if rng.uniform() < 0.6:  # pole on the floor, slightly tilted
                length = rng.uniform(0.4, 1.0) * 2 * rh[1]
                loc = rR.T @ (np.array([x, 0.0, z]) - rc)
                loc[1] = rh[1] - length / 2
                p = rc + rR @ loc
                R = rR @ _rot(rng.normal(size=3), rng.uniform(0, 0.12))
                half = np.array([r, length / 2, r * rng.uniform(0.6, 1.6)])
                axis = R[:, 1]
            else:  # horizontal bar
                y = rng.uniform(-0.8, 0.8) * tan_half / aspect * z
                length = rng.uniform(0.5, 2.0) * tan_half * z
                p = np.array([x, y, z])
                R = (
                    rR
                    @ _rot(np.array([0.0, 1.0, 0.0]), rng.uniform(-0.8, 0.8))
                    @ _rot(np.array([0.0, 0.0, 1.0]), rng.uniform(-0.3, 0.3))
                )
                half = np.array([length / 2, r, r * rng.uniform(0.6, 1.6)])
                axis = R[:, 0]
            # distance of the rig origin to the structure's axis segment: all cameras lie within cam_radius
            s = float(np.clip(-p @ axis, -half.max(), half.max()))
            if np.linalg.norm(p + s * axis) > room["cam_radius"] + 3 * r + 0.05 * z:
                break
        else:
            continue
        tex = texture(2 * float(half.max()))
        out.append(("box", dict(center=p, rotation=R, half=half), [tex] * 6))
    return out


def rig_reach(kind: str, views: int, baseline: tuple[float, float]) -> float:
    """Largest camera distance from the reference, as a fraction of the target distance."""
    if kind == "demon":
        return 0.12 * 1.2 * max(views - 1, 1)
    if kind == "eth3d":
        return 0.45
    return baseline[1]


def rig_poses(
    rng: np.random.Generator, kind: str, views: int, target: np.ndarray, room: dict
) -> np.ndarray:
    """Rig-frame ``cam_T_rig (V, 4, 4)`` of a ``"demon"`` or ``"eth3d"`` rig (view 0 at the origin).

    ``"demon"``: the cameras follow one motion, mostly forward (towards the target; lateral
    share random), ``k x`` a step of 3..12 % of the target distance, each with a small jitter,
    looking at the target. ``"eth3d"``: sources 15..45 % of the target distance away, mostly
    sideways, converging on the target with up to 0.15 rad of roll. Cameras are pulled towards
    the reference until they are inside the room (``room``: ``centre``, ``rotation``, ``half``).
    """
    dist = float(np.linalg.norm(target))
    poses = [np.eye(4)]
    rc, rR, rh = room["centre"], room["rotation"], room["half"]
    if kind == "demon":
        d = np.array([0.0, 0.0, 1.0]) + rng.normal(size=3) * np.array(
            [1.0, 0.4, 0.0]
        ) * rng.uniform(0.1, 1.0)
        d /= np.linalg.norm(d)
        step = rng.uniform(0.03, 0.12) * dist
    for k in range(1, views):
        if kind == "demon":
            c = d * step * k + rng.normal(size=3) * 0.1 * step
            aim = target + rng.normal(size=3) * 0.03 * dist
            roll = rng.uniform(-0.03, 0.03)
        elif kind == "eth3d":
            dd = rng.normal(size=3) * np.array([1.0, 0.35, 0.35])
            c = dd / np.linalg.norm(dd) * rng.uniform(0.15, 0.45) * dist
            aim = target + rng.normal(size=3) * 0.06 * dist
            roll = rng.uniform(-0.15, 0.15)
        else:
            raise ValueError(f"rig: expected 'demon' or 'eth3d', got {kind!r}")
        for _ in range(12):  # keep every camera inside the room
            if np.all(np.abs(rR.T @ (c - rc)) < 0.95 * rh):
                break
            c = 0.7 * c
        poses.append(look_at(torch.from_numpy(c), torch.from_numpy(aim), roll=roll).numpy())
    return np.stack(poses)


def protocol_ranges(
    rng: np.random.Generator,
    protocol: str,
    depth: torch.Tensor,
    K: torch.Tensor,
    cam_T_world: torch.Tensor,
    num_points: int,
):
    """Plane ranges ``(V, 2)`` of every view drawn by a test-time protocol (``mvsgeom.core.ranges``).

    ``"demon_gt"``: ``range_from_gt_percentiles`` of each view's depth. ``"eth3d_sparse"``:
    ``num_points`` pixels drawn uniformly over all views become world points (the GT depth
    back-projected, like triangulated SfM points); a point is seen in a view where it projects
    inside the image in front of the camera and its depth agrees with that view's GT depth at the
    nearest pixel within 1 %; ``range_from_sparse_points`` of each view's seen points.

    Returns:
        ``(ranges (V, 2), points (P, 3) or None, visibility (V, P) or None)``.
    """
    V, _, H, W = depth.shape
    if protocol == "demon_gt":
        return torch.stack([range_from_gt_percentiles(depth[v]) for v in range(V)]), None, None
    per_view = max(1, num_points // V)
    rays = pixel_rays(K, H, W)  # (V, H*W, 3), z = 1
    pts = []
    for v in range(V):
        idx = torch.from_numpy(rng.choice(H * W, size=min(per_view, H * W), replace=False)).to(
            depth.device
        )
        Xc = rays[v][idx].T * depth[v, 0].reshape(-1)[idx]  # (3, m) camera frame
        R, t = cam_T_world[v, :3, :3], cam_T_world[v, :3, 3:]
        pts.append((R.T @ (Xc - t)).T)
    points = torch.cat(pts)  # (P, 3)
    vis = []
    for v in range(V):
        Xc = cam_T_world[v, :3, :3] @ points.T + cam_T_world[v, :3, 3:]
        z = Xc[2]
        uv = (K[v] @ Xc)[:2] / z.clamp(min=1e-12)
        u, w = uv[0].round().long(), uv[1].round().long()
        inside = (z > 0) & (u >= 0) & (u < W) & (w >= 0) & (w < H)
        gt = depth[v, 0][w.clamp(0, H - 1), u.clamp(0, W - 1)]
        vis.append(inside & ((z - gt).abs() <= 0.01 * gt))
    visibility = torch.stack(vis)
    ranges = torch.stack(
        [
            range_from_sparse_points(points, cam_T_world[v], visibility=visibility[v])
            for v in range(V)
        ]
    )
    return ranges, points, visibility
