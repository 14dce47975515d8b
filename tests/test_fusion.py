"""fuse_depth_maps: exact scenes, outlier removal, real GT pairs, degenerate inputs."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
import torch
from kornia.geometry.linalg import inverse_transformation, transform_points

import mvsgeom
from mvsgeom.synthetic import patches
from mvsgeom.core.fusion import FUSION_PRESETS, FusedCloud, fuse_depth_maps
from mvsgeom.core.pointcloud import pointcloud_metrics

DEMON = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data", "demon-pairs")
SCENES = ("mvs_test_00000", "sun3d_train_00000")


@pytest.fixture(scope="module")
def scene():
    return patches.default_scene(4, 48, 64, dtype=torch.float64)


def _unproject_all(depth, K, cam_T_world):
    """Every valid pixel of every view as a world point (N, 3), by Kornia."""
    from kornia.geometry.depth import depth_to_3d_v2

    pts = []
    for v in range(depth.shape[0]):
        cam = depth_to_3d_v2(depth[v], K[v : v + 1])[0]  # (H, W, 3)
        ok = depth[v, 0] > 0
        pts.append(
            transform_points(inverse_transformation(cam_T_world[v : v + 1]), cam[ok][None])[0]
        )
    return torch.cat(pts)


def test_scene_is_exact(scene):
    # every rendered depth lies on one of the patch planes: the scene is exact
    pts = _unproject_all(scene["depth"], scene["K"], scene["cam_T_world"])
    assert pts.shape[0] == (scene["depth"] > 0).sum()
    assert patches.plane_distance(pts, scene["patches"]).max() < 1e-9


def test_exact_depths_reproduce_the_surface(scene):
    d, K, T = scene["depth"], scene["K"], scene["cam_T_world"]
    cloud = fuse_depth_maps(d, K, T, images=scene["images"])
    assert isinstance(cloud, FusedCloud)
    n_valid = int((d > 0).sum())
    assert len(cloud) > 0.85 * n_valid  # only occlusion borders and frustum edges drop out
    # every fused point is on the surface, to a small fraction of a pixel's footprint
    # (about 4.5 / 58 = 0.08 at the background): the residual is nearest sampling of
    # the sources on the tilted planes
    dist = patches.plane_distance(cloud.points, scene["patches"])
    assert dist.max() < 0.02 and (dist < 0.01).double().mean() > 0.999
    gt = _unproject_all(d, K, T)
    m = pointcloud_metrics(cloud.points, gt, (0.02, 0.05))
    assert m[0.02]["accuracy"] == 1.0
    assert m[0.05]["completeness"] > 0.9
    assert cloud.points.dtype == torch.float64 and torch.isfinite(cloud.points).all()
    assert cloud.colors.shape == (len(cloud), 3)


def test_bilinear_sampling_is_nearly_exact(scene):
    cloud = fuse_depth_maps(scene["depth"], scene["K"], scene["cam_T_world"], mode="bilinear")
    assert len(cloud) > 0.8 * int((scene["depth"] > 0).sum())
    assert (
        patches.plane_distance(cloud.points, scene["patches"]).quantile(0.99) < 1e-9
    )  # exact off edges


def test_indices_colours_and_counts_describe_each_point(scene):
    d, K, T, img = scene["depth"], scene["K"], scene["cam_T_world"], scene["images"]
    cloud = fuse_depth_maps(d, K, T, images=img)
    x, y = cloud.pixel.unbind(-1)
    assert torch.equal(cloud.colors, img[cloud.view, :, y, x])
    assert (cloud.num_consistent >= 2).all() and (cloud.num_consistent <= 3).all()
    # each point projects back onto its own pixel of its own view
    for v in range(d.shape[0]):
        sel = cloud.view == v
        cam = transform_points(T[v : v + 1], cloud.points[sel][None])[0]
        uv = (K[v] @ cam.T).T
        uv = uv[:, :2] / uv[:, 2:]
        assert torch.allclose(uv, cloud.pixel[sel].to(uv.dtype), atol=1e-6)


def test_min_consistent_zero_is_plain_backprojection(scene):
    d, K, T = scene["depth"], scene["K"], scene["cam_T_world"]
    cloud = fuse_depth_maps(d[:1], K[:1], T[:1], min_consistent=0)
    expected = _unproject_all(d[:1], K[:1], T[:1])
    assert torch.allclose(cloud.points, expected, atol=1e-9)
    assert (cloud.num_consistent == 0).all()


def _with_outliers(
    depth: torch.Tensor, fraction: float, seed: int = 0
) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    bad = (torch.rand(depth.shape, generator=g) < fraction) & (depth > 0)
    # off the surface by 5 % to 40 %, either way: far beyond the 1 % test
    factor = 1 + (0.05 + 0.35 * torch.rand(depth.shape, generator=g)) * torch.where(
        torch.rand(depth.shape, generator=g) < 0.5, -1.0, 1.0
    )
    return torch.where(bad, depth * factor.to(depth.dtype), depth), bad


def test_injected_outliers_are_removed(scene):
    d, K, T = scene["depth"], scene["K"], scene["cam_T_world"]
    noisy, bad = _with_outliers(d, 0.15)
    cloud = fuse_depth_maps(noisy, K, T)
    x, y = cloud.pixel.unbind(-1)
    kept_bad = bad[cloud.view, 0, y, x]
    assert not kept_bad.any()
    assert patches.plane_distance(cloud.points, scene["patches"]).max() < 0.02
    clean = fuse_depth_maps(d, K, T)
    assert len(cloud) > 0.75 * len(clean)  # most of the surface stays


def _load_demon(name: str):
    from PIL import Image

    folder = os.path.join(DEMON, name)
    depth = np.stack([np.load(os.path.join(folder, f"{v}.npy")) for v in ("0000", "0001")])[:, None]
    depth = np.where(np.isfinite(depth) & (depth > 0), depth, 0.0)
    K = np.loadtxt(os.path.join(folder, "cam.txt")).reshape(3, 3)
    T = np.tile(np.eye(4), (2, 1, 1))
    T[:, :3] = np.loadtxt(os.path.join(folder, "poses.txt")).reshape(-1, 3, 4)[:2]
    img = np.stack(
        [
            np.asarray(Image.open(os.path.join(folder, f"{v}.jpg")).convert("RGB"))
            for v in ("0000", "0001")
        ]
    )
    return (
        torch.from_numpy(depth).float(),
        torch.from_numpy(np.stack([K, K])).float(),
        torch.from_numpy(T).float(),
        torch.from_numpy(img).permute(0, 3, 1, 2).contiguous(),
    )


@pytest.mark.skipif(
    not os.path.isdir(DEMON), reason="../shared/data/demon-pairs not present (real GT pairs)"
)
@pytest.mark.parametrize("name", SCENES)
def test_real_gt_depth_outliers_gone_surface_kept(name):
    from mvsgeom.core.pointcloud import nearest_distances

    depth, K, T, img = _load_demon(name)
    clean = fuse_depth_maps(depth, K, T, images=img, min_consistent=1)
    # GT of the two views agrees within 1 % on most co-visible pixels (the pairs' README)
    assert len(clean) > 0.5 * int((depth > 0).sum())
    noisy, bad = _with_outliers(depth, 0.1, seed=1)
    cloud = fuse_depth_maps(noisy, K, T, images=img, min_consistent=1)
    x, y = cloud.pixel.unbind(-1)
    survived = bad[cloud.view, 0, y, x]
    # outliers gone: with two views a corrupted pixel survives only by coincidence (the other
    # view corrupted to a matching depth, or the wrong depth still on a surface the other view
    # sees): measured 0.22 % (mvs) and 0.31 % (sun3d) of the injected outliers
    assert int(survived.sum()) < 0.01 * int(bad.sum())
    # surface kept: most clean points whose pixel was not corrupted survive (measured 81 %)
    assert len(cloud) > 0.75 * len(clean)
    # and the cloud is on the GT surface: 99.5 % of the points within 1 % of their range
    gt = _unproject_all(depth.double(), K.double(), T.double())
    dist = nearest_distances(cloud.points.double(), gt)
    rng = cloud.points.double().norm(dim=1)  # the world origin is near the cameras in both pairs
    assert (dist < 0.01 * rng).double().mean() > 0.995
    assert cloud.colors.dtype == torch.uint8


def test_single_view_gives_an_empty_cloud(scene):
    cloud = fuse_depth_maps(
        scene["depth"][:1], scene["K"][:1], scene["cam_T_world"][:1], images=scene["images"][:1]
    )
    assert len(cloud) == 0
    assert cloud.points.shape == (0, 3) and cloud.colors.shape == (0, 3)
    assert (
        cloud.view.shape == (0,)
        and cloud.pixel.shape == (0, 2)
        and cloud.num_consistent.shape == (0,)
    )


@pytest.mark.parametrize("fill", [0.0, -1.0, math.nan, math.inf])
def test_no_estimate_anywhere_gives_an_empty_cloud(scene, fill):
    d = torch.full_like(scene["depth"], fill)
    cloud = fuse_depth_maps(d, scene["K"], scene["cam_T_world"], min_consistent=1)
    assert len(cloud) == 0 and cloud.points.dtype == torch.float64


def test_inconsistent_views_give_an_empty_cloud(scene):
    # each view's depth off by its own factor: no two views agree anywhere
    d = (
        scene["depth"]
        * torch.tensor([1.0, 1.1, 1.25, 1.4], dtype=torch.float64)[:, None, None, None]
    )
    cloud = fuse_depth_maps(d, scene["K"], scene["cam_T_world"], min_consistent=1)
    assert len(cloud) == 0
    # and more consistent views than there are sources: empty too
    assert (
        len(fuse_depth_maps(scene["depth"], scene["K"], scene["cam_T_world"], min_consistent=4))
        == 0
    )


def test_nan_and_inf_depths_are_ignored(scene):
    d = scene["depth"].clone()
    d[:, :, :5] = math.nan
    d[:, :, -5:] = math.inf
    cloud = fuse_depth_maps(d, scene["K"], scene["cam_T_world"])
    assert len(cloud) > 0 and torch.isfinite(cloud.points).all()
    assert (cloud.pixel[:, 1] >= 5).all() and (cloud.pixel[:, 1] < 48 - 5).all()


def test_confidence_threshold(scene):
    d, K, T = scene["depth"], scene["K"], scene["cam_T_world"]
    conf = torch.full_like(d, 0.9)
    conf[0, :, :, :32] = 0.5  # low confidence: the left half of view 0
    cloud = fuse_depth_maps(d, K, T, confidence=conf)
    assert (cloud.pixel[cloud.view == 0, 0] >= 32).all()
    assert len(fuse_depth_maps(d, K, T, confidence=torch.zeros_like(d))) == 0


def test_presets(scene):
    d, K, T = scene["depth"], scene["K"], scene["cam_T_world"]
    conf = torch.ones_like(d)
    sizes = {
        name: len(fuse_depth_maps(d, K, T, confidence=conf, **kw))
        for name, kw in FUSION_PRESETS.items()
    }
    assert (
        sizes["mvsnet"] < sizes["default"] <= sizes["release"]
    )  # >= 3 views is stricter than >= 2
    assert FUSION_PRESETS["release"]["reproj_px"] == math.inf
    with pytest.raises(TypeError):
        FUSION_PRESETS["default"]["min_consistent"] = 1  # read-only


def test_float32_matches_float64(scene):
    a = fuse_depth_maps(scene["depth"], scene["K"], scene["cam_T_world"])
    b = fuse_depth_maps(scene["depth"].float(), scene["K"].float(), scene["cam_T_world"].float())
    assert b.points.dtype == torch.float32
    assert abs(len(a) - len(b)) <= 0.01 * len(a)


def test_errors(scene):
    d, K, T = scene["depth"], scene["K"], scene["cam_T_world"]
    with pytest.raises(mvsgeom.ShapeError, match="depths"):
        fuse_depth_maps(d[:, 0], K, T)
    with pytest.raises(mvsgeom.ShapeError, match="cam_T_world"):
        fuse_depth_maps(d, K, T[:2])
    with pytest.raises(mvsgeom.ShapeError, match="confidence"):
        fuse_depth_maps(d, K, T, confidence=d[:, :, :3])
    with pytest.raises(mvsgeom.ShapeError, match="images"):
        fuse_depth_maps(d, K, T, images=scene["images"][:2])
    with pytest.raises(mvsgeom.DTypeError, match="dtype") as err:  # a TypeError, not a ShapeError
        fuse_depth_maps(d.float(), K, T)
    assert isinstance(err.value, TypeError) and not isinstance(err.value, mvsgeom.ShapeError)
    with pytest.raises(ValueError, match="rel_depth"):
        fuse_depth_maps(d, K, T, rel_depth=0)
    with pytest.raises(ValueError, match="reproj_px"):
        fuse_depth_maps(d, K, T, reproj_px=-1.0)
    with pytest.raises(ValueError, match="min_consistent"):
        fuse_depth_maps(d, K, T, min_consistent=1.5)
    with pytest.raises(ValueError, match="mode"):
        fuse_depth_maps(d, K, T, mode="cubic")


def test_nearest_mode_agrees_with_the_public_nearest_warp():
    """``mode="nearest"``: a reference pixel is compared with the source pixel nearest to its
    projection (its own point, i.e. the source map rescaled into the reference camera): the
    pixel, rounding and bounds of ``warp_by_disparity(mode="nearest")`` of ``rescale_disparity``.
    Checked on the counts and fused depths of view 0 (two views, no pixel test)."""
    g = torch.Generator().manual_seed(0)
    H, W, rel = 11, 13, 0.03
    K = torch.tensor([[12.0, 0.3, 6.2], [0, 11.5, 4.9], [0, 0, 1]], dtype=torch.float64)
    K = torch.stack([K, K * torch.tensor([[1.05], [0.97], [1.0]], dtype=torch.float64)])
    T = torch.eye(4, dtype=torch.float64).repeat(2, 1, 1)
    T[1, :3, :3] = mvsgeom.look_at(
        torch.tensor([0.0, 0, 0], dtype=torch.float64),
        torch.tensor([0.1, -0.05, 1.0], dtype=torch.float64),
    )[:3, :3]
    T[1, :3, 3] = torch.tensor([-0.25, 0.05, 0.02], dtype=torch.float64)
    depth = 2 + torch.rand(2, 1, H, W, generator=g, dtype=torch.float64)
    depth[torch.rand(2, 1, H, W, generator=g) < 0.15] = 0.0  # holes
    cloud = fuse_depth_maps(depth, K, T, reproj_px=math.inf, rel_depth=rel, min_consistent=0)

    d, _ = mvsgeom.depth_to_disparity(depth)
    src_T_ref = mvsgeom.relative_pose(T[:1], T[1:])
    d_star, ok_star = mvsgeom.rescale_disparity(d[1:], K[:1], K[1:], src_T_ref)
    both = torch.cat([d_star, ok_star.double()], 1)  # the rescaled map and its mask, warped alike
    warped, seen = mvsgeom.warp_by_disparity(both, d[:1], K[:1], K[1:], src_T_ref, mode="nearest")
    d_back = warped[0, 0]
    ok_back = seen[0, 0] & (warped[0, 1] > 0.5) & (d_back > 0)
    agree = ok_back & ((d[0, 0] - d_back).abs() < rel * d_back)  # (H, W)
    z_back = torch.where(agree, 1 / torch.where(agree, d_back, 1.0), 0.0)
    fused = (depth[0, 0] + z_back) / (1 + agree.double())

    mine = cloud.view == 0
    x, y = cloud.pixel[mine, 0], cloud.pixel[mine, 1]
    assert int(mine.sum()) == int((depth[0] > 0).sum())  # min_consistent=0 keeps every estimate
    assert 0 < int(agree.sum()) < int(mine.sum())  # both outcomes occur
    assert torch.equal(cloud.num_consistent[mine], agree[y, x].long())
    z = cloud.points[mine] @ T[0, 2, :3] + T[0, 2, 3]  # depth in view 0
    assert torch.allclose(z, fused[y, x], rtol=1e-12, atol=0)


# ----------------------------------------------------------------------------------------------
# property tests on the drawn exact scenes of mvsgeom.testing

mt = pytest.importorskip("mvsgeom.testing")
from hypothesis import given, settings  # noqa: E402


def _scene_tensors(scene):
    disp = scene.stacked_disparity()[0]  # (V, 1, H, W)
    depth = torch.where(disp > 0, 1 / disp.clamp_min(1e-300), torch.zeros_like(disp))
    return depth, scene.rig.K[0], scene.rig.cam_T_world[0]


def _on_a_plane(points, scene, rel):
    """Every point on one of the scene's planes, within ``rel`` of its distance to the origin."""
    dist = torch.stack([(points @ p.normal[0] - p.offset[0]).abs() for p in scene.planes]).amin(0)
    return bool((dist <= rel * (1 + points.norm(dim=1))).all())


def _within_the_depth_test_of_a_plane(cloud, scene, T, rel_depth=0.01):
    """Every fused point within the depth test of a plane point on its own pixel's ray: a mean of
    depths each within ``rel_depth`` of the reference pixel's exact depth moves the point along
    that ray by at most ``rel_depth`` of its distance from the reference camera, so it is that
    close to the plane (2 % slack: the reach is measured from the shifted point, 1 / 0.99)."""
    centers = inverse_transformation(T)[:, :3, 3]  # (V, 3) camera centres in the world
    reach = (cloud.points - centers[cloud.view]).norm(dim=1)
    dist = torch.stack(
        [(cloud.points @ p.normal[0] - p.offset[0]).abs() for p in scene.planes]
    ).amin(0)
    return bool((dist <= 1.02 * rel_depth * reach + 1e-9).all())


@settings(max_examples=15, deadline=None)
@given(
    scene=mt.planar_scenes(
        mt.camera_rigs(num_views=3, min_side=6, max_side=12), fronto_parallel=True
    )
)
def test_property_fronto_parallel_plane_fuses_exactly(scene):
    """A plane parallel to view 0's image has constant depth in view 0: the averaged depth of
    view 0's pixels is exact."""
    depth, K, T = _scene_tensors(scene)
    cloud = fuse_depth_maps(depth, K, T, min_consistent=1)
    assert torch.isfinite(cloud.points).all()
    assert _on_a_plane(cloud.points[cloud.view == 0], scene, 1e-9)


@settings(max_examples=15, deadline=None)
@given(
    scene=mt.piecewise_planar_scenes(
        mt.camera_rigs(num_views=3, min_side=6, max_side=12), fronto_parallel=True
    )
)
def test_property_piecewise_planar_scenes_fuse_onto_their_planes(scene):
    depth, K, T = _scene_tensors(scene)
    cloud = fuse_depth_maps(depth, K, T, min_consistent=1)
    assert torch.isfinite(cloud.points).all()
    assert (cloud.num_consistent >= 1).all() and (cloud.pixel >= 0).all()
    # near a patch edge a source pixel may see another patch whose depth is within the 1 %
    # test (two patches that do not overlap may lie at almost the same depth): it is then
    # averaged in, so points are on a plane only within the depth test's tolerance (1 % of the
    # distance from the camera, not of the distance from the world origin: a scene near the
    # origin seen from 5 units away once failed that bound)
    assert _within_the_depth_test_of_a_plane(cloud, scene, T)
    everything = fuse_depth_maps(
        depth, K, T, min_consistent=0
    )  # every estimate, averaged where views agree
    assert len(everything) == int((depth > 0).sum()) >= len(cloud)
    assert _within_the_depth_test_of_a_plane(everything, scene, T)


@settings(max_examples=15, deadline=None)
@given(scene=mt.planar_scenes(mt.camera_rigs(num_views=3, min_side=6, max_side=12)))
def test_property_tilted_planes_stay_within_the_tolerance(scene):
    depth, K, T = _scene_tensors(scene)
    cloud = fuse_depth_maps(depth, K, T, min_consistent=1, mode="bilinear")
    # bilinear sampling of an exact planar map is exact in disparity, and the fused depth is
    # a mean of depths each within rel_depth of the reference's
    assert torch.isfinite(cloud.points).all()
    assert _within_the_depth_test_of_a_plane(cloud, scene, T)


@settings(max_examples=15, deadline=None)
@given(rig=mt.degenerate_rigs(min_side=6, max_side=10))
def test_property_degenerate_rigs_never_fail(rig):
    K, T = rig.K[0], rig.cam_T_world[0]
    H, W = rig.sizes[0]
    if rig.sizes[1] != rig.sizes[0]:
        return
    depth = torch.full((2, 1, H, W), float(rig.near[0]) * 1.5, dtype=torch.float64)
    cloud = fuse_depth_maps(depth, K, T, min_consistent=1)
    assert torch.isfinite(cloud.points).all() and cloud.points.shape[1] == 3


def test_report_counts_every_pixel_and_pair_once(scene):
    d = scene["depth"].clone()
    d[0, :, :4] = 0  # no estimate
    conf = torch.ones_like(d)
    conf[1, :, :6] = 0.5  # low confidence
    d[2] = d[2] * 1.2  # view 2 disagrees with everyone
    cloud = fuse_depth_maps(
        d, scene["K"], scene["cam_T_world"], confidence=conf, conf_threshold=0.8, min_consistent=1
    )
    r = cloud.report
    V, _, H, W = d.shape
    assert r["no_estimate"] == 4 * W and r["low_confidence"] == 6 * W
    assert r["no_estimate"] + r["low_confidence"] + r["too_few_views"] + r["kept"] == V * H * W
    assert r["kept"] == len(cloud)
    valid = V * H * W - r["no_estimate"] - r["low_confidence"]
    assert r["pair_unseen"] + r["pair_reprojection"] + r["pair_depth"] + r[
        "pair_agree"
    ] == valid * (V - 1)
    assert (
        int(cloud.num_consistent.sum()) == r["pair_agree"]
    )  # min_consistent=1: every agreeing pixel is kept
    # view 2 (20 % off) is rejected by the depth test, not the pixel test, for most pairs
    only2 = fuse_depth_maps(
        d[[0, 2]], scene["K"][[0, 2]], scene["cam_T_world"][[0, 2]], min_consistent=1
    ).report
    assert only2["pair_depth"] > only2["pair_reprojection"] + only2["pair_agree"]


def test_two_views_lower_min_consistent_with_a_warning(scene):
    idx = [0, 1]
    with pytest.warns(UserWarning, match="min_consistent=1"):
        cloud = fuse_depth_maps(
            scene["depth"][idx], scene["K"][idx], scene["cam_T_world"][idx], min_consistent=2
        )
    assert len(cloud) > 0 and cloud.report["min_consistent"] == 1
    with pytest.warns(UserWarning, match="empty"):
        assert (
            len(fuse_depth_maps(scene["depth"], scene["K"], scene["cam_T_world"], min_consistent=4))
            == 0
        )
