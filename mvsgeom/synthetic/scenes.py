"""Procedural multi-view scenes with exact ground truth: ``synthetic_scene(seed)``.

A scene is a textured room (an inside-out box: floor, ceiling, walls, so every ray hits
something) holding spheres, boxes (some resting on the floor) and thin tilted panels, which
occlude each other and the walls. It is ray cast (``render.cast_rays``) for every pixel of every
view: the depth is exact z, and the colour is a view-independent, band-limited texture
(``textures``) under Lambertian shading, so all views agree photometrically (no specularities,
no shadows) up to the texture's own sub-pixel detail.

Randomness comes from ``numpy.random.SeedSequence(seed)`` split into independent streams
(layout, rig, photometric variation, noise): the layout does not depend on ``views``, the
resolution or the photometric options, and the scene only depends on the aspect ratio, not on
the resolution (a 256x320 render is the 128x160 one at twice the resolution, with finer
texture detail).

Rig: view 0 (the reference) sits in the room looking at a target; sources are displaced by
baselines of ``baseline`` x the target distance in random directions and look at the target,
so views overlap. The rig is then moved by a random rigid transform, so ``cam_T_world`` of
the reference is not the identity. Intrinsics: horizontal field of view in ``fov`` degrees,
``fy = fx (1 +- 2 %)``, principal point within 3 % of the image centre.

``style="photo"`` / ``photo=PhotoSceneOptions(...)`` (``photo_style``) adds photo textures,
lights, a camera pipeline, thin structures, real-use rigs and depth scales, and protocol plane
ranges, from extra random streams; with every option off the scene is the default one, bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from kornia.geometry.conversions import axis_angle_to_rotation_matrix, quaternion_to_rotation_matrix
from kornia.geometry.linalg import inverse_transformation

from ..core.camera import look_at
from ..core.checks import check_memory

from .render import Box, Sphere, cast_rays, footprint_covariance
from ..core.scene import Scene
from .photo_style import (
    PLANE_CHOICES,
    RIG_P,
    RIGS,
    PhotoSceneOptions,
    lambert_shading,
    photo_texture,
    point_band_limit,
    protocol_ranges,
    rig_poses,
    rig_reach,
    thin_structures,
)
from .photos import PhotoBank
from .sensor import apply_sensor
from .textures import ImageTexture, TextureBank, WaveTexture, random_wave_texture

__all__ = ["synthetic_scene", "STYLES"]

STYLES = ("default", "photo", "mixed")
MIXED_PHOTO_SHARE = 0.5  # style="mixed": the share of seeds rendered photo-style


FOOTPRINT_QUANTILE = 0.9  # band limits cover this share of a surface's pixels (all views)
FOOTPRINT_SAMPLES = 512  # pixels per surface used to estimate them


def _rot(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation by ``angle`` about ``axis`` (Kornia's axis-angle conversion)."""
    aa = torch.from_numpy(axis / np.linalg.norm(axis) * angle)[None]
    return axis_angle_to_rotation_matrix(aa)[0].numpy()


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random rotation: a normalised Gaussian quaternion ``(w, x, y, z)`` (Kornia)."""
    q = torch.from_numpy(rng.normal(size=4))
    return quaternion_to_rotation_matrix(q / q.norm()).numpy()


def _look_at(center: np.ndarray, target: np.ndarray, roll: float) -> np.ndarray:
    """World-to-camera 4x4 of a camera at ``center`` looking at ``target`` (``mvsgeom.look_at``)."""
    return look_at(
        torch.from_numpy(np.asarray(center, float)),
        torch.from_numpy(np.asarray(target, float)),
        roll=roll,
    ).numpy()


def _layout(
    rng: np.random.Generator,
    tan_half: float,
    aspect: float,
    num_objects: tuple[int, int],
    max_baseline: float,
    natural: float,
    bank: PhotoBank | None,
    *,
    scale_range: tuple[float, float] = (0.5, 10.0),
    surface_texture=None,
):
    """Primitives, their materials (per face), the look-at target and the room, in the rig frame.

    ``surface_texture`` (``size -> texture``) replaces the default texture draws (which use ``rng``).
    """
    scale = float(np.exp(rng.uniform(np.log(scale_range[0]), np.log(scale_range[1]))))
    floor = rng.uniform(0.8, 2.0)
    ceil = -rng.uniform(1.5, 4.0)
    back = rng.uniform(6.0, 14.0)
    front = -rng.uniform(2.0, 4.0)
    half_x = rng.uniform(3.0, 7.0)
    centre = np.array([rng.uniform(-0.5, 0.5), (floor + ceil) / 2, (back + front) / 2])
    half = np.array([half_x, (floor - ceil) / 2, (back - front) / 2])
    room_R = _rot(np.array([0.0, 1.0, 0.0]), rng.uniform(-0.4, 0.4)) @ _rot(
        rng.normal(size=3), rng.uniform(0, 0.06)
    )
    target_z = rng.uniform(0.35, 0.65) * back
    target = np.array([0.0, 0.0, target_z])
    cam_radius = (
        max_baseline * target_z * 1.05 + 0.05
    )  # every camera lies within this of the origin

    def inside_room(p: np.ndarray, r: float) -> bool:
        loc = np.abs(room_R.T @ (p - centre))
        return bool(np.all(loc + r < half))

    materials: list[list[object]] = []
    prims: list[tuple[str, dict]] = []

    def texture(size: float) -> object:
        if surface_texture is not None:
            return surface_texture(size)
        if bank is not None and rng.uniform() < natural:
            idx = int(rng.integers(len(bank)))
            tint = tuple(float(v) for v in np.clip(rng.normal(1.0, 0.12, 3), 0.6, 1.3))
            return ImageTexture(
                bank.image(idx),
                size=size * float(rng.uniform(0.6, 2.0)),
                offset=(float(rng.uniform(0, 50)), float(rng.uniform(0, 50))),
                angle=float(rng.uniform(-0.3, 0.3)),
                tint=tint,
                pyramid_levels=bank.pyramid(idx),
            )
        return random_wave_texture(rng, dim=3)

    room_faces = [texture(float(2 * half[(k // 2 + 1) % 3])) for k in range(6)]
    prims.append(("room", dict(center=centre, rotation=room_R, half=half)))
    materials.append(room_faces)

    n = int(rng.integers(num_objects[0], num_objects[1] + 1))
    for _ in range(n):
        for _attempt in range(30):
            kind = str(rng.choice(["sphere", "box", "panel"], p=[0.35, 0.4, 0.25]))
            z = rng.uniform(0.2, 0.9) * back
            x = rng.uniform(-0.85, 0.85) * tan_half * z
            y = rng.uniform(-0.85, 0.85) * tan_half / aspect * z
            r = z * tan_half * rng.uniform(0.08, 0.3)
            p = np.array([x, y, z])
            on_floor = False
            if kind == "sphere":
                params = dict(center=p, radius=r, rotation=_random_rotation(rng))
                extent = r
            elif kind == "box":
                h = r * rng.uniform(0.4, 1.0, 3)
                on_floor = bool(rng.uniform() < 0.35)
                if on_floor:  # resting on the floor, yawed
                    Rb = room_R @ _rot(np.array([0.0, 1.0, 0.0]), rng.uniform(0, np.pi))
                    loc = room_R.T @ (p - centre)
                    loc[1] = half[1] - h[1]
                    p = centre + room_R @ loc
                else:
                    Rb = _random_rotation(rng)
                params = dict(center=p, rotation=Rb, half=h)
                extent = float(np.linalg.norm(h))
            else:
                h = np.array([r * rng.uniform(0.8, 1.8), r * rng.uniform(0.8, 1.8), r * 0.03])
                Rb = _rot(rng.normal(size=3), rng.uniform(0, 1.0))
                params = dict(center=p, rotation=Rb, half=h)
                extent = float(np.linalg.norm(h))
            clear_of_cameras = np.linalg.norm(p) > cam_radius + 1.5 * extent + 0.05 * target_z
            if clear_of_cameras and inside_room(p, 0.0 if on_floor else extent):
                break
        else:
            continue
        prims.append((kind, params))
        tex = texture(2 * extent)
        if kind == "box" and rng.uniform() < 0.3:  # a different texture per face
            materials.append([texture(2 * extent) for _ in range(6)])
        else:
            materials.append([tex] * (1 if kind == "sphere" else 6))
    room = dict(
        centre=centre,
        rotation=room_R,
        half=half,
        back=back,
        tan_half=tan_half,
        aspect=aspect,
        cam_radius=cam_radius,
    )
    return scale, prims, materials, target, room


def _rig(
    rng: np.random.Generator,
    hfov: float,
    views: int,
    target: np.ndarray,
    baseline: tuple[float, float],
    height: int,
    width: int,
):
    """Shared K (V, 3, 3) and rig-frame poses (V, 4, 4) of the reference and its sources."""
    fx = (width / 2) / math.tan(hfov / 2)
    fy = fx * rng.uniform(0.98, 1.02)
    cx = (width - 1) / 2 + rng.uniform(-0.03, 0.03) * width
    cy = (height - 1) / 2 + rng.uniform(-0.03, 0.03) * height
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    dist = float(np.linalg.norm(target))
    poses = [np.eye(4)]
    for _ in range(views - 1):
        d = rng.normal(size=3) * np.array([1.0, 0.5, 0.5])
        d /= np.linalg.norm(d)
        c = d * rng.uniform(*baseline) * dist
        aim = target + rng.normal(size=3) * 0.05 * dist
        poses.append(_look_at(c, aim, rng.uniform(-0.08, 0.08)))
    return np.repeat(K[None], views, 0), np.stack(poses)


_BYTES_PER_PIXEL = (
    800  # measured peak of the float64 render per pixel and view (740-1010 at 240x320)
)
_BYTES_FIXED = 150 * 2**20  # textures and their pyramids


def render_memory(*, views: int, height: int, width: int) -> int:
    """Estimated peak bytes of :func:`synthetic_scene` (the float64 render of every view at once).

    Example:
        >>> round(render_memory(views=12, height=240, width=320) / 2**20)
        853
    """
    return _BYTES_FIXED + _BYTES_PER_PIXEL * views * height * width


def _redraw_outside(
    seed: int,
    poses: np.ndarray,
    outside: np.ndarray,
    target: np.ndarray,
    baseline: tuple[float, float],
    room: dict,
    scale: float,
    *,
    tries: int = 1000,
) -> np.ndarray:
    """``poses`` (V, 4, 4, scaled) with the views marked ``outside`` drawn again, as :func:`_rig` draws
    them, from a stream of their own, until their centre lies inside the room with a margin.

    With many views (``atvsnet sample --views 300``) a few sources land beyond a wall; they are the
    only ones that change.
    """
    rng = np.random.default_rng([int(seed), 0x0E5CA9E])
    centre, R, half = room["centre"], room["rotation"], room["half"]
    margin = 0.05 * float(np.linalg.norm(target))
    dist = float(np.linalg.norm(target))
    poses = poses.copy()
    for v in np.flatnonzero(outside):
        for _ in range(tries):
            d = rng.normal(size=3) * np.array([1.0, 0.5, 0.5])
            c = d / np.linalg.norm(d) * rng.uniform(*baseline) * dist
            if np.all(np.abs(R.T @ (c - centre)) + margin < half):
                break
        else:  # pragma: no cover - the reference's neighbourhood is inside the room
            raise ValueError(
                f"synthetic_scene({seed}): no camera position inside the room for view {v}"
            )
        pose = _look_at(c, target + rng.normal(size=3) * 0.05 * dist, rng.uniform(-0.08, 0.08))
        pose[:3, 3] *= scale
        poses[v] = pose
    return poses


def _materials_table(
    materials: list[list[object]],
) -> tuple[list[object], list[list[int]], list[int]]:
    """Distinct textures, per-object face -> texture index rows, and each texture's object."""
    flat: list[object] = []
    table = []
    owner: list[int] = []
    for obj, faces in enumerate(materials):
        row = []
        for tex in faces:
            for j, t in enumerate(flat):
                if t is tex:
                    row.append(j)
                    break
            else:
                flat.append(tex)
                owner.append(obj)
                row.append(len(flat) - 1)
        table.append(row)
    return flat, table, owner


def synthetic_scene(
    seed: int,
    *,
    views: int = 3,
    height: int = 128,
    width: int = 160,
    num_objects: tuple[int, int] = (3, 8),
    natural_textures: float = 0.5,
    baseline: tuple[float, float] = (0.04, 0.2),
    fov: tuple[float, float] = (50.0, 80.0),
    photometric: float = 0.0,
    noise: float = 0.0,
    band_limit: float = 1.0,
    textures: PhotoBank | None = None,
    style: str = "default",
    photo: PhotoSceneOptions | Mapping[str, Any] | None = None,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
) -> Scene:
    """Render one procedural scene with exact depth for every view.

    Args:
        seed: non-negative integer; the scene is a pure function of it and the options.
        views: number of views V (view 0 the reference).
        height, width: image size.
        num_objects: inclusive range of the number of objects in the room.
        natural_textures: probability that a surface gets a natural image texture (the rest get
            procedural band-limited waves); 0 needs no image files.
        baseline: source camera distance from the reference, as a fraction of the distance
            to the look-at target.
        fov: range of the horizontal field of view, degrees.
        photometric: strength of per-view exposure / white balance / gamma changes (0 = none,
            1 = about 20 % gain, 5 % white balance, 10 % gamma spread).
        noise: standard deviation of additive Gaussian pixel noise.
        band_limit: texture low-pass, in pixels of the worst view (Gaussian sigma).
        textures: a :class:`TextureBank` (or any ``PhotoBank``) to reuse (datasets pass one);
            default a fresh one.
        style: ``"default"`` (this renderer as it always was) or ``"photo"``: shorthand for
            ``photo=PhotoSceneOptions()`` (photo textures, lights, a camera pipeline, thin
            structures, real-use rigs and depth scales, protocol plane ranges; see
            ``photo_style``), or ``"mixed"``: per seed one of the two, photo-style for a share
            ``MIXED_PHOTO_SHARE`` of the seeds (drawn from the seed alone, so the scene is bit for
            bit the default or the photo scene of that seed).
        photo: explicit :class:`~mvsgeom.synthetic.photo_style.PhotoSceneOptions`, or a mapping
            of its fields to change (``PhotoSceneOptions.from_mapping``, e.g. ``{"lights": None}``,
            what ``--synthetic photo.lights=none`` gives): the photo style used instead of the
            defaults (for every seed, or with ``style="mixed"`` for the photo seeds only);
            ``PhotoSceneOptions.off()`` renders the default scene bit for bit.
        dtype, device: of the returned tensors (rendering runs in float64 on ``device``).

    Returns:
        Scene with images, K, cam_T_world, depth (exact z, every pixel valid),
        ``disparity_range`` = (1 / max depth, 1 / min depth) per view, and extras (all
        ``(V, 1, H, W)`` unless noted): ``object_id`` (0 = the room), ``surface_id`` (one id per
        object face: colour may jump across a change of id even where depth is continuous),
        ``planar`` (bool, the pixel sees a plane, not a sphere) and, when ``photometric`` or
        ``noise`` is set, ``images_clean (V, 3, H, W)`` (the noise-free, unvaried render).
        With ``photo.planes`` set, ``disparity_range`` is the protocol's padded range of every
        view (not GT-tight) and, for ``"eth3d_sparse"``, ``points`` / ``point_visibility`` hold
        the sparse points it came from; ``images_clean`` is then also the render before the
        camera pipeline.

    Example:
        >>> s = synthetic_scene(0, views=2, height=24, width=32, natural_textures=0)
        >>> tuple(s.images.shape), bool((s.depth > 0).all())
        ((2, 3, 24, 32), True)
        >>> torch.equal(s.images, synthetic_scene(0, views=2, height=24, width=32, natural_textures=0).images)
        True
    """
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    if views < 1:
        raise ValueError(f"views must be >= 1, got {views}")
    check_memory(
        render_memory(views=views, height=height, width=width),
        what=f"rendering {views} views of {height}x{width}",
        flag="synthetic_scene(views, height, width)",
        device=device,
    )
    if style not in STYLES:
        raise ValueError(f"style must be one of {STYLES}, got {style!r}")
    if isinstance(photo, Mapping):
        photo = PhotoSceneOptions.from_mapping(photo)
    if photo is not None and not isinstance(photo, PhotoSceneOptions):
        raise ValueError(
            f"photo must be a PhotoSceneOptions, a mapping of its fields or None, "
            f"got {type(photo).__name__}"
        )
    if (
        style == "mixed"
    ):  # an own stream of the seed: the other streams stay those of the chosen style
        photo_seed = np.random.default_rng([int(seed), 0x5717E]).uniform() < MIXED_PHOTO_SHARE
        style, photo = ("photo", photo) if photo_seed else ("default", None)
    if photo is None and style == "photo":
        photo = PhotoSceneOptions()
    # children 0..3 are the default streams whatever the count, so extra streams change nothing of them
    streams = np.random.SeedSequence(int(seed)).spawn(4 if photo is None else 9)
    rng_layout, rng_rig, rng_photo, rng_noise = (np.random.default_rng(s) for s in streams[:4])
    if photo is not None:
        rng_style, rng_tex, rng_light, rng_sensor, rng_planes = (
            np.random.default_rng(s) for s in streams[4:]
        )
    else:
        photo = PhotoSceneOptions.off()
    bank = None
    surface_texture = None
    if photo.photo_textures is not None:
        pbank = (
            photo.photos
            if photo.photos is not None
            else (
                textures if isinstance(textures, PhotoBank) and textures.available else PhotoBank()
            )
        )
        share = photo.photo_textures

        def surface_texture(size: float) -> object:
            if rng_tex.uniform() < share:
                return photo_texture(rng_tex, pbank, size, photo)
            return random_wave_texture(rng_tex, dim=3)
    elif natural_textures > 0:
        bank = textures if textures is not None else TextureBank()
        if not bank.available:
            raise ImportError(
                "synthetic_scene(natural_textures > 0) needs scikit-image's sample images: "
                "pip install mvsgeom-atvsnet[data], or pass natural_textures=0"
            )
    rig = None
    if photo.rig is not None:
        rig = str(rng_style.choice(RIGS, p=RIG_P)) if photo.rig == "mixed" else photo.rig
        rig = None if rig == "default" else rig
    reach = baseline[1] if rig is None else rig_reach(rig, views, baseline)
    hfov = math.radians(rng_rig.uniform(*fov))  # the layout fills the reference's frustum
    scale, prims, materials, target, room = _layout(
        rng_layout,
        math.tan(hfov / 2),
        width / height,
        num_objects,
        reach,
        natural_textures,
        bank,
        scale_range=photo.scale or (0.5, 10.0),
        surface_texture=surface_texture,
    )
    if photo.thin_structures is not None:
        texture = surface_texture or (lambda size: random_wave_texture(rng_style, dim=3))
        for kind, params, faces in thin_structures(rng_style, room, photo.thin_structures, texture):
            prims.append((kind, params))
            materials.append(faces)
    Kn, poses = _rig(rng_rig, hfov, views, target, baseline, height, width)
    if rig is not None:  # same intrinsics, the rig's poses
        poses = rig_poses(rng_rig, rig, views, target, room)

    f64 = torch.float64
    dev = torch.device(device) if device is not None else torch.device("cpu")
    prim_objs: list[Sphere | Box] = []
    for kind, p in prims:
        c = torch.tensor(p["center"] * scale, dtype=f64, device=dev)
        R = torch.tensor(p["rotation"], dtype=f64, device=dev)
        if kind == "sphere":
            prim_objs.append(Sphere(c, float(p["radius"] * scale), R))
        else:
            prim_objs.append(
                Box(
                    c,
                    R,
                    torch.tensor(p["half"] * scale, dtype=f64, device=dev),
                    inside=(kind == "room"),
                )
            )
    poses = poses.copy()
    poses[:, :3, 3] *= scale
    K = torch.tensor(Kn, dtype=f64, device=dev)
    cam_T_rig = torch.tensor(poses, dtype=f64, device=dev)
    hits = cast_rays(prim_objs, K, cam_T_rig, height, width)
    escaped = (
        (~torch.isfinite(hits.depth)).flatten(1).any(1)
    )  # (V,): a source drawn outside the room
    if bool(
        escaped.any()
    ):  # only then: every scene whose rays all close stays bit for bit the same
        poses = _redraw_outside(seed, poses, escaped.cpu().numpy(), target, baseline, room, scale)
        cam_T_rig = torch.tensor(poses, dtype=f64, device=dev)
        hits = cast_rays(prim_objs, K, cam_T_rig, height, width)
        if not bool(
            torch.isfinite(hits.depth).all()
        ):  # pragma: no cover - the redrawn centres are inside
            raise RuntimeError(f"synthetic_scene({seed}): a ray escaped the room")

    # materials, band limits (per material, worst footprint over all views), shading
    flat, table, mat_obj = _materials_table(materials)
    max_faces = max(len(r) for r in table)
    lut = torch.tensor(
        [r + [r[-1]] * (max_faces - len(r)) for r in table], dtype=torch.long, device=dev
    )
    face = hits.face.clamp(max=max_faces - 1)
    mat = lut[hits.obj, face]  # spheres report face 0
    albedo = torch.zeros(*hits.depth.shape, 3, dtype=f64, device=dev)
    keep_dims = torch.tensor([[1, 2], [0, 2], [0, 1]], device=dev)
    flat_mat = mat.reshape(-1)
    for m, tex in enumerate(flat):
        sel = mat == m
        where = torch.nonzero(flat_mat == m)[:, 0]
        n_sel = where.numel()
        if n_sel == 0:
            continue
        take = torch.arange(0, n_sel, max(1, n_sel // FOOTPRINT_SAMPLES), device=dev)
        cov, w2 = footprint_covariance(
            hits, K, where[take]
        )  # pixel footprints on this surface, world frame
        R = prim_objs[mat_obj[m]].rotation
        c_loc = R.T @ cov @ R * (band_limit / scale) ** 2  # texture frame, rig units
        sigma0 = band_limit * float(torch.quantile(w2, FOOTPRINT_QUANTILE).sqrt()) / scale
        loc = hits.local[sel] / scale
        if isinstance(tex, WaveTexture):
            albedo[sel] = tex.evaluate(loc, sigma0, c_loc, FOOTPRINT_QUANTILE)
        elif photo.per_point_band_limit:
            keep = keep_dims[hits.face[sel] // 2]
            albedo[sel] = tex.evaluate_per_point(
                loc.gather(1, keep),
                point_band_limit(hits, sel, cam_T_rig, K, prim_objs[mat_obj[m]])
                * band_limit
                / scale,
            )
        else:
            keep = keep_dims[hits.face[sel] // 2]  # the two in-face axes (spheres: y, z)
            ks = keep[take]
            ar = torch.arange(ks.shape[0], device=dev)[:, None, None]
            c_uv = c_loc[ar, ks[:, :, None], ks[:, None, :]]
            albedo[sel] = tex.evaluate(loc.gather(1, keep), sigma0, c_uv, FOOTPRINT_QUANTILE)
    light = 0.6 * rng_layout.normal(size=3) + np.array(
        [0.0, 1.5, 0.6]
    )  # direction of travel: down, forward
    light /= np.linalg.norm(light)
    ambient = rng_layout.uniform(0.35, 0.6)
    lt = torch.tensor(light, dtype=f64, device=dev)
    diffuse = (-(hits.normal @ lt)).clamp(min=0)
    shade = (ambient + (1 - ambient) * diffuse * 1.15)[..., None]
    if photo.lights is not None:
        shade = lambert_shading(rng_light, hits, cam_T_rig, photo, room, scale, prim_objs)
    clean = (albedo.clamp(0, 1) * shade).clamp(0, 1).permute(0, 3, 1, 2)  # (V, 3, H, W)

    images = clean
    if photometric > 0:
        gain = np.exp(rng_photo.normal(0, 0.2 * photometric, (views, 1, 1, 1)))
        wb = np.exp(rng_photo.normal(0, 0.05 * photometric, (views, 3, 1, 1)))
        gamma = np.exp(rng_photo.normal(0, 0.1 * photometric, (views, 1, 1, 1)))
        images = (images * torch.tensor(gain * wb, dtype=f64, device=dev)).clamp(
            0, 1
        ) ** torch.tensor(gamma, dtype=f64, device=dev)
    if noise > 0:
        n = rng_noise.standard_normal(size=tuple(images.shape))
        images = (images + noise * torch.tensor(n, dtype=f64, device=dev)).clamp(0, 1)
    if photo.sensor.enabled:
        images = apply_sensor(images, photo.sensor, rng_sensor)

    depth = hits.depth[:, None]
    world_T_rig = np.vstack(
        [
            np.hstack([_random_rotation(rng_layout), rng_layout.normal(0, 3.0 * scale, (3, 1))]),
            [[0, 0, 0, 1]],
        ]
    )
    rig_T_world = inverse_transformation(torch.tensor(world_T_rig, dtype=f64, device=dev)[None])[
        0
    ]  # rigid inverse
    cam_T_world = cam_T_rig @ rig_T_world
    flat_depth = depth.flatten(1)
    disparity_range = torch.stack(
        [1.0 / flat_depth.max(1).values, 1.0 / flat_depth.min(1).values], -1
    )
    planar = torch.tensor([kind != "sphere" for kind, _ in prims], device=dev)[hits.obj]
    extras = {
        "object_id": hits.obj[:, None].clone(),
        "surface_id": (hits.obj * 6 + hits.face)[:, None],
        "planar": planar[:, None],
    }
    if photometric > 0 or noise > 0 or photo.sensor.enabled:
        extras["images_clean"] = clean.to(dtype)
    points = visibility = None
    if photo.planes is not None:
        protocol = (
            str(rng_planes.choice(PLANE_CHOICES)) if photo.planes == "mixed" else photo.planes
        )
        disparity_range, points, visibility = protocol_ranges(
            rng_planes, protocol, depth, K, cam_T_world, photo.sparse_points
        )
        points = None if points is None else points.to(dtype)
    return Scene(
        images=images.to(dtype),
        K=K.to(dtype),
        cam_T_world=cam_T_world.to(dtype),
        depth=depth.to(dtype),
        disparity_range=disparity_range.to(dtype),
        names=tuple(str(i) for i in range(views)),
        extras=extras,
        points=points,
        point_visibility=visibility,
        source=f"synthetic:{seed}",
    )
