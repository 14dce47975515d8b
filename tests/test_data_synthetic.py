"""Synthetic scenes: determinism, options, and exact ground truth.

Exactness is checked twice: with an independent float64 projection written here (numpy; no
mvsgeom, no atvsnet geometry) and through mvsgeom's own consistency functions.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

import mvsgeom
from mvsgeom import collate_scenes
from mvsgeom.synthetic import TextureBank, synthetic_scene

SEEDS = (0, 1, 2, 5)


@pytest.fixture(scope="module")
def bank():
    b = TextureBank()
    if not b.available:
        pytest.skip("scikit-image sample images not installed (pip install mvsgeom-atvsnet[data])")
    return b


@pytest.fixture(scope="module")
def scenes(bank):
    return {
        s: synthetic_scene(s, views=3, height=96, width=128, textures=bank, dtype=torch.float64)
        for s in SEEDS
    }


# ----------------------------------------------------------------------------------------------
# an independent reference projection (float64 numpy)


def project_reference(depth_ref, K_ref, T_ref, K_src, T_src):
    """Reference pixels with depth -> source pixel (u, v) and source depth z, float64 numpy."""
    H, W = depth_ref.shape
    ys, xs = np.mgrid[0:H, 0:W].astype(np.float64)
    pix = np.stack([xs, ys, np.ones_like(xs)], 0).reshape(3, -1)
    X_ref = np.linalg.inv(K_ref) @ pix * depth_ref.reshape(1, -1)  # z along the optical axis
    X_world = np.linalg.inv(T_ref) @ np.vstack([X_ref, np.ones((1, X_ref.shape[1]))])
    X_src = (T_src @ X_world)[:3]
    z = X_src[2]
    uv = (K_src @ X_src)[:2] / z
    return uv[0].reshape(H, W), uv[1].reshape(H, W), z.reshape(H, W)


def bilinear(img, u, v):
    """Bilinear sample of ``img (H, W)`` at float coordinates (integer pixel centres) + corners."""
    H, W = img.shape
    x0 = np.floor(u).astype(int)
    y0 = np.floor(v).astype(int)
    ok = (x0 >= 0) & (y0 >= 0) & (x0 + 1 < W) & (y0 + 1 < H)
    x0c, y0c = np.clip(x0, 0, W - 2), np.clip(y0, 0, H - 2)
    fx, fy = u - x0c, v - y0c
    c = [img[y0c, x0c], img[y0c, x0c + 1], img[y0c + 1, x0c], img[y0c + 1, x0c + 1]]
    val = (1 - fy) * ((1 - fx) * c[0] + fx * c[1]) + fy * ((1 - fx) * c[2] + fx * c[3])
    return val, ok, (y0c, x0c)


def _np(t):
    return t.detach().cpu().numpy().astype(np.float64)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("src", [1, 2])
def test_gt_exact_under_independent_projection(scenes, seed, src):
    """Reference GT depth projected into a source view lands on that view's GT depth, exactly."""
    s = scenes[seed]
    d_ref = _np(s.depth[0, 0])
    u, v, z = project_reference(
        d_ref, _np(s.K[0]), _np(s.cam_T_world[0]), _np(s.K[src]), _np(s.cam_T_world[src])
    )
    disp_src = 1.0 / _np(s.depth[src, 0])
    sampled, ok, (y0, x0) = bilinear(disp_src, u, v)
    sid_ref = s.extras["surface_id"][0, 0].numpy()
    sid_src = s.extras["surface_id"][src, 0].numpy()
    same = np.ones_like(ok)
    for dy in (0, 1):
        for dx in (0, 1):
            same &= sid_src[y0 + dy, x0 + dx] == sid_ref
    covis = ok & same & (z > 0)
    assert covis.mean() > 0.2, f"too few co-visible pixels ({covis.mean():.2f})"
    rel = np.abs(sampled - 1.0 / z) * z  # relative disparity error
    planar = s.extras["planar"][0, 0].numpy() & covis
    curved = ~s.extras["planar"][0, 0].numpy() & covis
    # disparity is affine in the pixel on a plane: bilinear interpolation is exact there
    assert planar.sum() > 100
    assert rel[planar].max() < 1e-9, f"planar max rel error {rel[planar].max():.2e}"
    # on spheres only the interpolation error of a smooth surface remains: bilinear error on a
    # unit cell is at most (max|f_xx| + max|f_yy|) / 8; bound it by the second differences around
    # the cell (where the 4x4 neighbourhood is on the same surface)
    H, W = disp_src.shape
    yc, xc = np.clip(y0, 1, H - 3), np.clip(x0, 1, W - 3)
    ring = np.ones_like(ok)
    for dy in (-1, 0, 1, 2):
        for dx in (-1, 0, 1, 2):
            ring &= sid_src[yc + dy, xc + dx] == sid_ref
    bound = np.zeros_like(rel)
    for dy in (0, 1):
        for dx in (0, 1):
            y, x = yc + dy, xc + dx
            fxx = np.abs(disp_src[y, x - 1] - 2 * disp_src[y, x] + disp_src[y, x + 1])
            fyy = np.abs(disp_src[y - 1, x] - 2 * disp_src[y, x] + disp_src[y + 1, x])
            bound = np.maximum(bound, (fxx + fyy) / 8)
    curved &= ring & (y0 == yc) & (x0 == xc)
    if curved.sum() > 20:
        err = np.abs(sampled - 1.0 / z)[curved]
        assert np.all(err <= 2.0 * bound[curved] + 1e-12), (
            "sphere GT off by more than interpolation error"
        )


def test_depth_is_z_not_ray_length(bank):
    s = synthetic_scene(3, views=1, height=64, width=80, textures=bank, dtype=torch.float64)
    # a pixel on the room's back wall seen head-on: z, not the (longer) ray length off-axis,
    # means the disparity is affine across any planar face (checked above); here check the
    # definition directly: K^-1 u * z has third coordinate z
    K = s.K[0]
    uv1 = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    ray = torch.linalg.solve(K, uv1)
    assert (
        ray[2] == 1.0 and ray.norm() > 1.01
    )  # corner rays are longer than z: a ray-length map would differ


@pytest.mark.parametrize("seed", SEEDS)
def test_geometric_error_through_mvsgeom(scenes, seed):
    s = scenes[seed]
    disp = s.disparity
    for src in (1, 2):
        T = mvsgeom.relative_pose(s.cam_T_world[:1], s.cam_T_world[src : src + 1])
        e, m = mvsgeom.geometric_error(
            disp[:1], disp[src : src + 1], s.K[:1], s.K[src : src + 1], T, mode="bilinear"
        )
        rel = (e / disp[:1])[m]
        assert m.float().mean() > 0.3
        # most in-bounds pixels are co-visible, and there the error is interpolation-level (d*_src,
        # the source map rescaled into the reference frame, is a ratio of affine functions of the
        # source pixel on a plane, so bilinear sampling of it is not exact: ~1e-5 relative here)
        assert rel.median() < 1e-4, rel.median()
        assert (rel < 1e-3).float().mean() > 0.6
        # nearest sampling: error bounded by the disparity change over half a source pixel
        e_n, m_n = mvsgeom.geometric_error(
            disp[:1], disp[src : src + 1], s.K[:1], s.K[src : src + 1], T
        )
        assert ((e_n / disp[:1])[m_n] < 0.05).float().mean() > 0.6


def _interior(surface_id):
    """(V, 1, H, W) bool: the 3x3 neighbourhood has one surface id."""
    s = surface_id.double()
    mx = torch.nn.functional.max_pool2d(s, 3, 1, 1)
    mn = -torch.nn.functional.max_pool2d(-s, 3, 1, 1)
    return mx == mn


@pytest.mark.parametrize("seed", SEEDS)
def test_gt_warp_reproduces_reference_image(scenes, seed):
    """Warping a source view by the GT disparity gives the reference image where co-visible."""
    s = scenes[seed]
    disp = s.disparity
    interior = _interior(s.extras["surface_id"]).double()
    sid = s.extras["surface_id"].double()
    errs = []
    for src in (1, 2):
        Kr, Ks = s.K[:1], s.K[src : src + 1]
        T = mvsgeom.relative_pose(s.cam_T_world[:1], s.cam_T_world[src : src + 1])
        e, m = mvsgeom.photometric_error(s.images[:1], s.images[src : src + 1], disp[:1], Kr, Ks, T)
        w_int, _ = mvsgeom.warp_by_disparity(interior[src : src + 1], disp[:1], Kr, Ks, T)
        w_sid, _ = mvsgeom.warp_by_disparity(
            sid[src : src + 1], disp[:1], Kr, Ks, T, mode="nearest"
        )
        covis = m & (w_int > 1 - 1e-9) & (w_sid == sid[:1]) & (interior[:1] > 0)
        assert covis.float().mean() > 0.15
        errs.append(e.mean(1, keepdim=True)[covis])
    err = torch.cat(errs)
    assert err.median() < 0.003, err.median()
    assert err.quantile(0.95) < 0.015, err.quantile(0.95)
    assert err.quantile(0.99) < 0.04, err.quantile(0.99)
    # a wrong disparity does not reproduce the image: the check has teeth
    e_bad, m_bad = mvsgeom.photometric_error(
        s.images[:1],
        s.images[1:2],
        disp[:1] * 1.15,
        s.K[:1],
        s.K[1:2],
        mvsgeom.relative_pose(s.cam_T_world[:1], s.cam_T_world[1:2]),
    )
    assert e_bad.mean(1, keepdim=True)[m_bad].median() > 2 * err.median()


def test_deterministic_and_seed_dependent(bank):
    a = synthetic_scene(7, height=32, width=40, textures=bank)
    b = synthetic_scene(7, height=32, width=40, textures=TextureBank())
    c = synthetic_scene(8, height=32, width=40, textures=bank)
    for f in ("images", "K", "cam_T_world", "depth", "disparity_range"):
        assert torch.equal(getattr(a, f), getattr(b, f)), f
    assert not torch.equal(a.depth, c.depth)


def test_layout_independent_of_view_count(bank):
    a = synthetic_scene(4, views=2, height=32, width=40, textures=bank)
    b = synthetic_scene(4, views=4, height=32, width=40, textures=bank)
    assert torch.equal(a.depth[0], b.depth[0])
    assert torch.equal(a.cam_T_world[:2], b.cam_T_world[:2])


def test_resolution_changes_only_sampling(bank):
    lo = synthetic_scene(9, views=2, height=32, width=40, textures=bank, dtype=torch.float64)
    hi = synthetic_scene(9, views=2, height=64, width=80, textures=bank, dtype=torch.float64)
    assert torch.allclose(lo.cam_T_world, hi.cam_T_world)
    # K of the 2x render is K of the 1x one under the area pixel-centre rule
    assert torch.allclose(mvsgeom.scale_intrinsics(lo.K, 2.0), hi.K, atol=1e-9)


def test_shapes_dtype_and_options(bank):
    s = synthetic_scene(1, views=4, height=24, width=36, textures=bank, noise=0.02, photometric=1.0)
    assert s.images.shape == (4, 3, 24, 36) and s.depth.shape == (4, 1, 24, 36)
    assert (
        s.K.shape == (4, 3, 3)
        and s.cam_T_world.shape == (4, 4, 4)
        and s.disparity_range.shape == (4, 2)
    )
    assert s.images.dtype == torch.float32 and s.images.min() >= 0 and s.images.max() <= 1
    assert bool((s.depth > 0).all()) and bool(torch.isfinite(s.depth).all())
    assert not torch.allclose(s.images, s.extras["images_clean"])
    clean = synthetic_scene(1, views=4, height=24, width=36, textures=bank)
    assert torch.equal(
        clean.images, s.extras["images_clean"]
    )  # noise and variation only touch images
    assert torch.equal(clean.depth, s.depth)
    d = 1 / s.depth.flatten(1)
    assert torch.allclose(s.disparity_range[:, 0], d.min(1).values) and torch.allclose(
        s.disparity_range[:, 1], d.max(1).values
    )
    assert not torch.equal(
        s.cam_T_world[0], torch.eye(4)
    )  # the world frame is not the reference camera


def test_procedural_only_and_float64():
    s = synthetic_scene(2, views=2, height=16, width=20, natural_textures=0.0, dtype=torch.float64)
    assert s.images.dtype == torch.float64 and s.source == "synthetic:2"


def test_views_overlap_and_baselines(bank):
    for seed in range(6):
        s = synthetic_scene(seed, views=3, height=32, width=40, textures=bank, dtype=torch.float64)
        T = mvsgeom.relative_pose(s.cam_T_world[:1].expand(2, 4, 4), s.cam_T_world[1:])
        base = T[:, :3, 3].norm(dim=-1)
        median_depth = s.depth[0].median()
        assert ((base > 0.01 * median_depth) & (base < 0.6 * median_depth)).all()
        _, m = mvsgeom.warp_by_disparity(
            s.images[1:], s.disparity[:1].expand(2, -1, -1, -1), s.K[:1].expand(2, 3, 3), s.K[1:], T
        )
        assert m.float().mean() > 0.3  # sources see much of the reference


def test_bad_arguments():
    with pytest.raises(ValueError, match="seed"):
        synthetic_scene(-1)
    with pytest.raises(ValueError, match="views"):
        synthetic_scene(0, views=0)


def test_collate_synthetic(bank):
    b = collate_scenes(
        [synthetic_scene(i, views=2, height=16, width=20, textures=bank) for i in range(3)]
    )
    assert b.images.shape == (3, 2, 3, 16, 20) and b.extras["object_id"].shape == (3, 2, 1, 16, 20)
    p = b.planes(16)
    assert p.shape == (3, 16) and torch.allclose(p[:, 0], b.disparity_range[:, 0, 0])


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(10, 40))
def test_gt_exact_many_seeds(bank, seed):
    """The independent projection over many layouts, rigs and view counts."""
    s = synthetic_scene(seed, views=2, height=48, width=64, textures=bank, dtype=torch.float64)
    u, v, z = project_reference(
        _np(s.depth[0, 0]), _np(s.K[0]), _np(s.cam_T_world[0]), _np(s.K[1]), _np(s.cam_T_world[1])
    )
    sampled, ok, (y0, x0) = bilinear(1.0 / _np(s.depth[1, 0]), u, v)
    sid_ref, sid_src = s.extras["surface_id"][0, 0].numpy(), s.extras["surface_id"][1, 0].numpy()
    same = ok & (z > 0) & s.extras["planar"][0, 0].numpy()
    for dy in (0, 1):
        for dx in (0, 1):
            same &= sid_src[y0 + dy, x0 + dx] == sid_ref
    assert same.sum() > 50
    assert (np.abs(sampled - 1.0 / z) * z)[same].max() < 1e-9
