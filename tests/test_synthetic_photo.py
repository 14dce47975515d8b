"""Photo-like synthetic scenes (``synthetic_scene(style="photo")``): the ground truth stays exact
(GT-disparity warps reproduce the reference before the camera pipeline, lit or not), the camera
pipeline touches images only, all options off is the default scene bit for bit, plane ranges are the
test-time protocols' (recomputed with ``mvsgeom.core.ranges``), rigs and thin structures are what they say."""

from __future__ import annotations

import dataclasses
import functools
import importlib.util

import numpy as np
import pytest
import torch

import mvsgeom
from mvsgeom.core.ranges import plane_range, range_from_gt_minmax, range_from_gt_percentiles
from mvsgeom.synthetic import PhotoSceneOptions, SensorEffects, synthetic_scene
from mvsgeom.synthetic.photo_style import rig_poses

pytestmark = pytest.mark.skipif(
    importlib.util.find_spec("skimage") is None,
    reason="scikit-image (the 'data' extra) ships the photos these scenes use",
)

SIZE = dict(height=64, width=80)
SEEDS = (0, 1, 2, 3)


@pytest.fixture(scope="module")
def scenes():
    return {
        s: synthetic_scene(s, style="photo", views=3, dtype=torch.float64, **SIZE) for s in SEEDS
    }


def _interior(surface_id):
    s = surface_id.double()
    return torch.nn.functional.max_pool2d(s, 3, 1, 1) == -torch.nn.functional.max_pool2d(
        -s, 3, 1, 1
    )


def _warp_errors(s, images, disp_scale=1.0):
    """Per-pixel |warped source - reference| on co-visible interior pixels, both sources."""
    disp = s.disparity * disp_scale
    sid = s.extras["surface_id"].double()
    interior = _interior(s.extras["surface_id"]).double()
    errs, share = [], []
    for src in (1, 2):
        Kr, Ks = s.K[:1], s.K[src : src + 1]
        T = mvsgeom.relative_pose(s.cam_T_world[:1], s.cam_T_world[src : src + 1])
        warped, m = mvsgeom.warp_by_disparity(images[src : src + 1], disp[:1], Kr, Ks, T)
        w_int, _ = mvsgeom.warp_by_disparity(interior[src : src + 1], s.disparity[:1], Kr, Ks, T)
        w_sid, _ = mvsgeom.warp_by_disparity(
            sid[src : src + 1], s.disparity[:1], Kr, Ks, T, mode="nearest"
        )
        covis = m & (w_int > 1 - 1e-9) & (w_sid == sid[:1]) & (interior[:1] > 0)
        share.append(covis.float().mean())
        errs.append((warped - images[:1]).abs().mean(1, keepdim=True)[covis])
    return torch.cat(errs), min(share)


@pytest.mark.parametrize("seed", SEEDS)
def test_gt_warp_reproduces_the_lit_clean_reference(scenes, seed):
    """Photo textures under several lights: the clean render of a source, warped at the GT
    disparity, is the reference (Lambertian shading is a function of the surface point only)."""
    s = scenes[seed]
    err, share = _warp_errors(s, s.extras["images_clean"])
    assert share > 0.1
    assert err.median() < 0.0015, err.median()
    assert err.quantile(0.95) < 0.01, err.quantile(0.95)
    assert err.quantile(0.99) < 0.02, err.quantile(0.99)
    bad, _ = _warp_errors(s, s.extras["images_clean"], disp_scale=1.15)  # the check has teeth
    assert bad.median() > 2 * err.median()


def test_view_dependent_shading_would_fail_the_check(scenes):
    """Shading each view from its own light (what a view-dependent model does) breaks the warp check."""
    s = scenes[0]
    g = torch.tensor([1.0, 0.8, 1.25], dtype=torch.float64).view(3, 1, 1, 1)
    err, _ = _warp_errors(s, s.extras["images_clean"])
    err_vd, _ = _warp_errors(s, s.extras["images_clean"] * g)
    assert err_vd.median() > 5 * err.median()


def test_lights_and_camera_pipeline_change_images_only():
    full = PhotoSceneOptions()
    variants = [
        dataclasses.replace(full, sensor=SensorEffects()),
        dataclasses.replace(full, lights=None),
        dataclasses.replace(full, shadows=True),
    ]
    a = synthetic_scene(5, photo=full, views=2, **SIZE)
    for opts in variants:
        b = synthetic_scene(5, photo=opts, views=2, **SIZE)
        for f in ("depth", "K", "cam_T_world", "disparity_range"):
            assert torch.equal(getattr(a, f), getattr(b, f)), f
        assert torch.equal(a.extras["surface_id"], b.extras["surface_id"])
        assert not torch.equal(a.images, b.images)
    no_sensor = synthetic_scene(5, photo=variants[0], views=2, **SIZE)
    assert torch.equal(
        a.extras["images_clean"], no_sensor.images
    )  # the pipeline acts after the clean render
    assert (a.images - no_sensor.images).abs().mean() > 0.005


def test_every_option_off_is_the_default_scene_bit_for_bit():
    for seed, kw in [
        (0, {}),
        (3, dict(natural_textures=1.0, photometric=1.0, noise=0.01, views=2)),
    ]:
        a = synthetic_scene(seed, **SIZE, **kw)
        b = synthetic_scene(seed, photo=PhotoSceneOptions.off(), **SIZE, **kw)
        for f in ("images", "depth", "K", "cam_T_world", "disparity_range"):
            assert torch.equal(getattr(a, f), getattr(b, f)), f
        assert a.extras.keys() == b.extras.keys()
        assert all(torch.equal(a.extras[k], b.extras[k]) for k in a.extras)
        assert b.points is None
    assert not PhotoSceneOptions.off().enabled


def test_deterministic_per_seed(scenes):
    again = synthetic_scene(1, style="photo", views=3, dtype=torch.float64, **SIZE)
    s = scenes[1]
    for f in ("images", "depth", "K", "cam_T_world", "disparity_range"):
        assert torch.equal(getattr(s, f), getattr(again, f)), f
    assert not torch.equal(scenes[1].images, scenes[2].images)
    assert not torch.equal(scenes[1].depth, scenes[2].depth)


@pytest.mark.parametrize("protocol", ["eth3d_sparse", "demon_gt"])
def test_plane_ranges_are_the_test_time_protocols(protocol):
    opts = dataclasses.replace(PhotoSceneOptions(), planes=protocol, sensor=SensorEffects())
    s = synthetic_scene(4, photo=opts, views=3, dtype=torch.float64, **SIZE)
    for v in range(3):
        if protocol == "eth3d_sparse":
            expected = plane_range(s, "eth3d_sparse", view=v)
            # the sparse points lie on the surfaces: their depth in the views that see them is the GT's
            Xc = s.cam_T_world[v, :3, :3] @ s.points.T + s.cam_T_world[v, :3, 3:]
            uv = (s.K[v] @ Xc)[:2] / Xc[2]
            seen = s.point_visibility[v]
            assert seen.sum() > 50
            gt = s.depth[v, 0][uv[1, seen].round().long(), uv[0, seen].round().long()]
            assert ((Xc[2, seen] - gt).abs() <= 0.01 * gt).all()
        else:
            expected = range_from_gt_percentiles(s.depth[v])
        torch.testing.assert_close(s.disparity_range[v], expected)
        exact = range_from_gt_minmax(s.depth[v])
        assert not torch.allclose(s.disparity_range[v], exact)  # padded percentiles, never GT-tight
        assert s.disparity_range[v, 0] < exact[1] and s.disparity_range[v, 1] > exact[0]


def test_rigs_short_forward_and_wide():
    rng = np.random.default_rng(0)
    room = dict(
        centre=np.array([0.0, 0.0, 5.0]), rotation=np.eye(3), half=np.array([6.0, 3.0, 8.0])
    )
    target = np.array([0.0, 0.0, 5.0])
    for _ in range(20):
        demon = rig_poses(rng, "demon", 3, target, room)
        eth3d = rig_poses(rng, "eth3d", 3, target, room)
        c_d = -np.einsum("vji,vj->vi", demon[:, :3, :3], demon[:, :3, 3])  # camera centres
        c_e = -np.einsum("vji,vj->vi", eth3d[:, :3, :3], eth3d[:, :3, 3])
        b_d, b_e = np.linalg.norm(c_d[1], axis=-1) / 5.0, np.linalg.norm(c_e[1:], axis=-1) / 5.0
        assert 0.02 < b_d < 0.16 and ((b_e > 0.15 * 0.7**2) & (b_e < 0.46)).all()
        assert abs(c_d[1, 2]) > 0.5 * np.linalg.norm(c_d[1])  # mostly along the optical axis
        assert np.linalg.norm(c_d[2]) > np.linalg.norm(
            c_d[1]
        )  # one motion: view 2 farther along it
        assert (np.abs(c_e - room["centre"]) < room["half"]).all()


def test_depth_scales_and_thin_structures():
    depths, thin = [], 0
    for seed in range(6):
        s = synthetic_scene(seed, style="photo", views=2, height=48, width=60)
        depths.append((float(s.depth.min()), float(s.depth.max())))
        obj = s.extras["object_id"][0, 0]
        for o in obj.unique():
            cols = (obj == o).any(0).sum()
            rows = (obj == o).any(1).sum()
            thin += int(min(cols, rows) <= 4 and max(cols, rows) >= 12)  # a few pixels wide, long
    lo, hi = min(d[0] for d in depths), max(d[1] for d in depths)
    assert lo < 4 and hi > 40, (lo, hi)
    assert thin >= 2


@functools.cache
def _small_images(seed: int, style: str | None = None) -> torch.Tensor:
    """The images of a small scene, rendered once per seed and style for the tests below (which
    only compare them)."""
    kw = {} if style is None else {"style": style}
    return synthetic_scene(seed, views=2, height=24, width=32, natural_textures=0, **kw).images


def test_mixed_style_is_the_default_or_the_photo_scene_of_each_seed():
    picked = []
    for seed in range(16):
        mixed = _small_images(seed, "mixed")
        default = _small_images(seed)
        photo = _small_images(seed, "photo")
        assert torch.equal(mixed, default) != torch.equal(mixed, photo), (
            seed
        )  # exactly one of the two
        picked.append(torch.equal(mixed, photo))
    assert 4 <= sum(picked) <= 12, picked  # about MIXED_PHOTO_SHARE = 0.5 of 16 seeds


def test_photo_mapping_is_the_options_it_names_and_mixed_uses_it_for_the_photo_seeds():
    # a plain mapping (what --synthetic photo.KEY=VALUE and options.json give) = the dataclass it names
    changes = {"lights": None, "sensor": None, "planes": "demon_gt", "texture_scale": [0.5, 1.0]}
    explicit = PhotoSceneOptions(
        lights=None, sensor=SensorEffects(), planes="demon_gt", texture_scale=(0.5, 1.0)
    )
    assert PhotoSceneOptions.from_mapping(changes) == explicit
    assert PhotoSceneOptions.from_mapping({"sensor": {"blur": 0.0}}).sensor == dataclasses.replace(
        PhotoSceneOptions().sensor, blur=0.0
    )
    small = dict(views=2, height=24, width=32, natural_textures=0)
    picked = []
    for seed in range(8):
        by_map = synthetic_scene(seed, photo=changes, **small)
        by_class = synthetic_scene(seed, photo=explicit, **small)
        assert torch.equal(by_map.images, by_class.images), seed
        assert torch.equal(by_map.disparity_range, by_class.disparity_range)
        mixed = synthetic_scene(seed, style="mixed", photo=changes, **small).images
        default = _small_images(seed)
        assert torch.equal(mixed, default) != torch.equal(mixed, by_map.images), (
            seed
        )  # exactly one of the two
        # the photo seeds are the ones plain style="mixed" picks
        plain = _small_images(seed, "mixed")
        picked.append(torch.equal(mixed, by_map.images))
        assert picked[-1] == (not torch.equal(plain, default)), seed
    assert any(picked) and not all(picked), picked
    with pytest.raises(ValueError, match="'light'"):
        PhotoSceneOptions.from_mapping({"light": None})
    with pytest.raises(ValueError, match="photo must be"):
        synthetic_scene(0, photo=3)


def test_bad_options():
    with pytest.raises(ValueError, match="style"):
        synthetic_scene(0, style="painting")
    with pytest.raises(ValueError, match="rig"):
        PhotoSceneOptions(rig="drone")
    with pytest.raises(ValueError, match="planes"):
        PhotoSceneOptions(planes="gt")
    with pytest.raises(ValueError, match="blur"):
        SensorEffects(blur=-1.0)
    with pytest.raises(ValueError, match="jpeg"):
        SensorEffects(jpeg=(90, 10))


def test_shadow_rays_against_an_independent_sampling():
    """``occluded`` agrees with marching each segment in small steps and testing inside-ness."""
    from mvsgeom.synthetic.render import Box, Sphere, occluded

    f64 = torch.float64
    g = torch.Generator().manual_seed(0)
    R = torch.linalg.qr(torch.randn(3, 3, generator=g, dtype=f64))[0]
    prims = [
        Sphere(torch.tensor([0.0, 0, 4], dtype=f64), 1.0, torch.eye(3, dtype=f64)),
        Box(torch.tensor([1.5, 0.5, 6], dtype=f64), R, torch.tensor([0.8, 0.3, 0.5], dtype=f64)),
    ]
    N = 400
    pts = torch.randn(N, 3, generator=g, dtype=f64) * torch.tensor([1.0, 1.0, 0.5], dtype=f64)
    d = torch.randn(N, 3, generator=g, dtype=f64) * 0.4 + torch.tensor([0.0, 0.0, 1.0], dtype=f64)
    d = d / d.norm(dim=-1, keepdim=True)
    tmax = torch.rand(N, generator=g, dtype=f64) * 10
    got = occluded(prims, pts, d, tmax)
    t = torch.linspace(1e-3, 1, 4000, dtype=f64)[None, :] * tmax[:, None]  # (N, S)
    X = pts[:, None, :] + t[..., None] * d[:, None, :]
    inside = ((X - prims[0].center).norm(dim=-1) < 1.0) | (
        ((X - prims[1].center) @ R).abs() < prims[1].half
    ).all(-1)
    ref = inside.any(1)
    start_inside = ((pts - prims[0].center).norm(dim=-1) < 1.0) | (
        ((pts - prims[1].center) @ R).abs() < prims[1].half
    ).all(-1)
    keep = ~start_inside
    assert 0.1 < ref[keep].float().mean() < 0.9
    assert (
        got[keep] == ref[keep]
    ).float().mean() > 0.99  # grazing hits shorter than a step may differ


def test_shading_with_shadows_is_a_function_of_the_point():
    """The same surface points reached through two cameras get the same shading (lights, point
    lights, soft shadows), exactly; and the shadows do darken some of them."""
    from mvsgeom.core.camera import look_at
    from mvsgeom.synthetic.photo_style import lambert_shading
    from mvsgeom.synthetic.render import Box, Hits, Sphere, cast_rays

    f64 = torch.float64
    eye = torch.eye(3, dtype=f64)
    prims = [
        Box(
            torch.tensor([0.0, 0, 4], dtype=f64),
            eye,
            torch.tensor([4.0, 2.0, 6.0], dtype=f64),
            inside=True,
        ),
        Sphere(torch.tensor([0.3, 0.6, 5], dtype=f64), 0.8, eye),
        Box(torch.tensor([-1.2, 1.0, 6], dtype=f64), eye, torch.tensor([0.5, 1.0, 0.5], dtype=f64)),
    ]
    cams = torch.stack(
        [
            look_at(torch.zeros(3, dtype=f64), torch.tensor([0.0, 0.5, 5], dtype=f64)),
            look_at(
                torch.tensor([1.0, -0.3, 0.5], dtype=f64), torch.tensor([0.0, 0.5, 5], dtype=f64)
            ),
        ]
    )
    K = torch.tensor([[40.0, 0, 31.5], [0, 40, 23.5], [0, 0, 1]], dtype=f64).expand(2, 3, 3)
    h = cast_rays(prims, K, cams, 48, 64)
    room = dict(centre=np.array([0.0, 0, 4]), rotation=np.eye(3), half=np.array([4.0, 2.0, 6.0]))
    opts = dataclasses.replace(PhotoSceneOptions(), lights=(3, 3), point_lights=0.5, shadows=True)
    # camera 1 looking at camera 0's points exactly
    C = -(cams[:, :3, :3].transpose(1, 2) @ cams[:, :3, 3:])[..., 0]
    X0 = C[0] + h.depth[0][..., None] * h.ray[0]
    z1 = (X0 @ cams[1, 2, :3]) + cams[1, 2, 3]
    ray1 = (X0 - C[1]) / z1[..., None]
    two = Hits(
        torch.stack([h.depth[0], z1]),
        h.obj[[0, 0]],
        h.face[[0, 0]],
        h.local[[0, 0]],
        h.normal[[0, 0]],
        h.cosine[[0, 0]],
        torch.stack([h.ray[0], ray1]),
    )
    for seed in range(3):
        shade = lambert_shading(np.random.default_rng(seed), two, cams, opts, room, 1.0, prims)
        torch.testing.assert_close(shade[1], shade[0], atol=1e-12, rtol=0)
        lit = lambert_shading(
            np.random.default_rng(seed),
            two,
            cams,
            dataclasses.replace(opts, shadows=False),
            room,
            1.0,
            prims,
        )
        assert (shade <= lit + 1e-12).all() and (
            (lit - shade).amax(-1) > 0.05
        ).float().mean() > 0.01
