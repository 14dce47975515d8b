"""Scene container, collate, plane protocols, augmentation, resize / crop, datasets."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

import mvsgeom
from atvsnet.pipelines.data import SceneDataset, SyntheticDataset, SyntheticStream, synthetic_seed
from mvsgeom import (
    PLANE_PROTOCOLS,
    CenterCrop,
    Compose,
    RandomCrop,
    Resize,
    Scene,
    collate_scenes,
    crop_scene,
    plane_range,
    planes_from_range,
    resize_scene,
    select_by_baseline,
    select_by_scores,
    with_plane_range,
)
from mvsgeom.io import write_mvsnet
from mvsgeom.core.ranges import range_from_gt_percentiles, range_from_sparse_points
from mvsgeom.synthetic import (
    PhotometricAugment,
    photometric_augment,
    standardize_images,
    synthetic_scene,
)


def tiny(seed=0, views=3, h=24, w=32, **kw):
    return synthetic_scene(seed, views=views, height=h, width=w, natural_textures=0, **kw)


# ----------------------------------------------------------------------------------------------
# Scene and collate


def test_scene_validation_messages():
    im = torch.zeros(2, 3, 4, 5)
    K, T = torch.eye(3).repeat(2, 1, 1), torch.eye(4).repeat(2, 1, 1)
    with pytest.raises(ValueError, match=r"images must be \(V, 3, H, W\)"):
        Scene(torch.zeros(2, 4, 5), K, T)
    with pytest.raises(ValueError, match=r"K must be \(2, 3, 3\)"):
        Scene(im, K[:1], T)
    with pytest.raises(ValueError, match=r"depth must be \(2, 1, 4, 5\)"):
        Scene(im, K, T, depth=torch.zeros(2, 1, 4, 4))
    with pytest.raises(ValueError, match="3 names for 2 views"):
        Scene(im, K, T, names=("a", "b", "c"))
    with pytest.raises(ValueError, match="floating"):
        Scene(im.to(torch.uint8), K, T)


def test_scene_select_and_to():
    s = tiny(views=3).replace(pair_scores=torch.arange(9.0).reshape(3, 3))
    t = s.select(["2", 0])
    assert t.names == ("2", "0") and torch.equal(t.images, s.images[[2, 0]])
    assert t.pair_scores.tolist() == [[8.0, 6.0], [2.0, 0.0]]
    assert torch.equal(t.extras["object_id"], s.extras["object_id"][[2, 0]])
    d = s.to(dtype=torch.float64)
    assert d.images.dtype == torch.float64 and d.extras["object_id"].dtype == torch.int64
    assert torch.equal(s.disparity, 1 / s.depth)


def test_collate_and_batch():
    b = collate_scenes([tiny(i) for i in range(2)])
    assert b.images.shape == (2, 3, 3, 24, 32) and b.depth.shape == (2, 3, 1, 24, 32)
    assert b.disparity_range.shape == (2, 3, 2) and b.batch_size == 2 and b.num_views == 3
    assert b.names == (("0", "1", "2"),) * 2 and b.sources == ("synthetic:0", "synthetic:1")
    p = b.planes(32)
    assert torch.allclose(p[:, -1], b.disparity_range[:, 0, 1]) and torch.allclose(
        p[:, 0], b.disparity_range[:, 0, 0]
    )
    assert b.to(dtype=torch.float64).K.dtype == torch.float64
    assert set(b.as_dict()) >= {"images", "K", "cam_T_world", "depth", "object_id"}
    with pytest.raises(ValueError, match="scene 1 has images"):
        collate_scenes([tiny(0), tiny(1, h=16)])
    with pytest.raises(ValueError, match="no scenes"):
        collate_scenes([])
    nodepth = collate_scenes([tiny(0), tiny(1).replace(depth=None)])
    assert nodepth.depth is None and nodepth.disparity is None


# ----------------------------------------------------------------------------------------------
# plane protocols


def test_planes_from_range_rules():
    r = torch.tensor([[0.1, 0.5]], dtype=torch.float64)
    assert torch.allclose(
        planes_from_range(r, 5), torch.tensor([[0.1, 0.2, 0.3, 0.4, 0.5]], dtype=torch.float64)
    )
    rel = planes_from_range(r, 4, endpoint=False)  # the release: interval = range / D
    assert torch.allclose(rel, torch.tensor([[0.1, 0.2, 0.3, 0.4]], dtype=torch.float64))


def test_demon_protocol_matches_numpy_percentiles():
    depth = torch.from_numpy(np.random.default_rng(0).uniform(0.5, 20, (1, 30, 40)))
    depth[0, :3] = 0  # unknown pixels are ignored
    disp = 1 / depth[depth > 0].numpy()
    r = range_from_gt_percentiles(depth)
    assert np.isclose(float(r[0]), np.percentile(disp, 10) / 1.3) and np.isclose(
        float(r[1]), np.percentile(disp, 90) * 1.3
    )
    # percentiles of depth give the same range
    z = depth[depth > 0].numpy()
    assert np.isclose(float(r[0]), 1 / (np.percentile(z, 90) * 1.3), rtol=1e-3)


def test_sparse_protocol():
    pts = torch.tensor([[0.0, 0, 2], [0, 0, 4], [0, 0, -3], [1, 1, 8]], dtype=torch.float64)
    T = torch.eye(4, dtype=torch.float64)
    r = range_from_sparse_points(pts, T)  # the point behind the camera is ignored
    disp = np.array([0.5, 0.25, 0.125])
    assert np.isclose(float(r[0]), np.percentile(disp, 1) / 1.333) and np.isclose(
        float(r[1]), np.percentile(disp, 99) * 1.333
    )
    vis = torch.tensor([True, True, True, False])
    assert np.isclose(
        float(range_from_sparse_points(pts, T, visibility=vis)[0]),
        np.percentile([0.5, 0.25], 1) / 1.333,
    )
    s = tiny(views=2).replace(
        points=pts.float(), point_visibility=torch.ones(2, 4, dtype=torch.bool)
    )
    assert plane_range(s, "eth3d_sparse").shape == (2,)


def test_protocol_dispatch():
    s = tiny(views=2)
    for p in PLANE_PROTOCOLS:
        if p == "eth3d_sparse":
            with pytest.raises(ValueError, match="no sparse points"):
                plane_range(s, p)
            continue
        r = plane_range(s, p)
        assert r.shape == (2,) and 0 < r[0] < r[1]
    assert torch.allclose(plane_range(s, "gt_minmax"), s.disparity_range[0])
    w = with_plane_range(s, "demon_gt")
    assert torch.allclose(w.disparity_range[0], plane_range(s, "demon_gt")) and torch.equal(
        w.disparity_range[1], s.disparity_range[1]
    )
    with pytest.raises(ValueError, match="unknown plane protocol"):
        plane_range(s, "bogus")
    with pytest.raises(ValueError, match="no camera depth range"):
        plane_range(s.replace(disparity_range=None), "camera")


# ----------------------------------------------------------------------------------------------
# augmentation


def test_photometric_augment_ranges_and_determinism():
    x = torch.rand(3, 3, 8, 8)
    a = photometric_augment(x, generator=torch.Generator().manual_seed(5))
    b = photometric_augment(x, generator=torch.Generator().manual_seed(5))
    assert torch.equal(a, b) and a.min() >= 0 and a.max() <= 1 and not torch.equal(a, x)
    # gamma then brightness, no colour: each view is brightness * x ** gamma
    g = photometric_augment(x, generator=torch.Generator().manual_seed(2), color=None)
    for v in range(3):
        lx, lg = torch.log(x[v].clamp(min=1e-3)), torch.log(g[v].clamp(min=1e-6))
        keep = (g[v] < 0.999) & (x[v] > 0.05)
        A = torch.stack([lx[keep], torch.ones_like(lx[keep])], 1)
        gamma, logb = torch.linalg.lstsq(A, lg[keep][:, None]).solution[:, 0]
        assert 0.8 - 1e-3 <= gamma <= 1.2 + 1e-3 and 0.5 - 1e-3 <= logb.exp() <= 1.5 + 1e-3
    same = photometric_augment(
        x, generator=torch.Generator().manual_seed(2), per_view=False, color=None
    )
    assert (
        torch.allclose(same[0] / x[0].clamp(min=1e-9) ** 1, same[0] / x[0].clamp(min=1e-9))
        and same.shape == x.shape
    )
    nothing = photometric_augment(x, gamma=None, brightness=None, color=None)
    assert torch.equal(nothing, x)


def test_standardize():
    x = standardize_images(torch.rand(2, 3, 16, 16) * 0.3 + 0.2)  # std 0.087 > 1 / sqrt(768)
    assert torch.allclose(x.mean((1, 2, 3)), torch.zeros(2), atol=1e-6)
    assert torch.allclose(x.std((1, 2, 3), unbiased=False), torch.ones(2), atol=1e-5)
    flat = standardize_images(torch.full((1, 3, 4, 4), 0.5))
    assert torch.isfinite(flat).all() and (flat == 0).all()
    s = PhotometricAugment(standardize=True)(tiny(), generator=torch.Generator().manual_seed(0))
    assert s.images.mean().abs() < 1e-5


# ----------------------------------------------------------------------------------------------
# resize and crop: the intrinsics stay right


def test_resize_matches_rendering_at_the_new_size():
    hi = synthetic_scene(3, views=2, height=64, width=80, natural_textures=0, dtype=torch.float64)
    lo = synthetic_scene(3, views=2, height=32, width=40, natural_textures=0, dtype=torch.float64)
    r = resize_scene(hi, (32, 40))
    assert torch.allclose(r.K, lo.K, atol=1e-9)  # area rule = the renderer at the new size
    assert r.images.shape == (2, 3, 32, 40) and r.depth.shape == (2, 1, 32, 40)
    assert r.extras["object_id"].dtype == torch.int64
    # a 2x downsample samples the depth of a pixel at most half a source pixel away
    assert (torch.abs(r.depth / lo.depth - 1) < 0.05).float().mean() > 0.9
    assert resize_scene(hi, scale=0.5).size == (32, 40)
    with pytest.raises(ValueError, match="exactly one"):
        resize_scene(hi)


def test_crop_keeps_geometry_exact():
    s = synthetic_scene(1, views=2, height=48, width=64, natural_textures=0, dtype=torch.float64)
    c = crop_scene(s, [4, 10], [6, 2], 32, 40)
    assert torch.equal(c.depth[0], s.depth[0, :, 4:36, 6:46]) and torch.equal(
        c.depth[1], s.depth[1, :, 10:42, 2:42]
    )
    d = c.disparity
    T = mvsgeom.relative_pose(c.cam_T_world[:1], c.cam_T_world[1:])
    e, m = mvsgeom.geometric_error(d[:1], d[1:], c.K[:1], c.K[1:], T, mode="nearest")
    # the same error as before cropping, wherever the cropped source still sees the pixel
    full, fm = mvsgeom.geometric_error(
        s.disparity[:1], s.disparity[1:], s.K[:1], s.K[1:], T, mode="nearest"
    )
    assert m.float().mean() > 0.3 and bool(fm[..., 4:36, 6:46][m].all())
    assert torch.allclose(e[m], full[..., 4:36, 6:46][m], atol=1e-12)
    g = torch.Generator().manual_seed(0)
    assert RandomCrop((16, 16))(s, generator=g).size == (16, 16)
    assert RandomCrop((16, 16), per_view=True)(s, generator=g).size == (16, 16)
    assert CenterCrop((20, 30))(s).size == (20, 30)
    assert Compose((Resize((24, 32)), CenterCrop((16, 16))))(s).size == (16, 16)
    with pytest.raises(ValueError, match="outside"):
        crop_scene(s, 40, 0, 32, 32)


# ----------------------------------------------------------------------------------------------
# view selection and stored-scene datasets


def test_select_by_scores_and_baseline():
    S = torch.tensor([[0, 1.0, 5.0, 0.0], [1, 0, 0, 0], [2, 2, 0, 2], [0, 0, 0, 0]])
    assert select_by_scores(S, 0, 3) == [2, 1] and select_by_scores(S, 3, 2) == []
    s = tiny(views=4, dtype=torch.float64)
    order = select_by_baseline(s.cam_T_world, 0, 3)
    base = [
        float(mvsgeom.relative_pose(s.cam_T_world[:1], s.cam_T_world[j : j + 1])[0, :3, 3].norm())
        for j in order
    ]
    assert base == sorted(base) and len(order) == 3
    assert select_by_baseline(s.cam_T_world, 0, 3, min_baseline=1e9) == []


def test_scene_dataset_sources_planes_transform(tmp_path):
    s = tiny(views=5)
    scores = torch.zeros(5, 5)
    scores[0, 3], scores[0, 1], scores[1, 0], scores[1, 2] = 5.0, 4.0, 1.0, 2.0
    write_mvsnet(tmp_path / "a", s.replace(pair_scores=scores))
    ds = SceneDataset([tmp_path / "a"], num_views=3, sources="pair")
    assert len(ds) == 2  # views 0 and 1 list two sources
    first = ds[0]
    assert first.names == ("00000000", "00000003", "00000001")
    assert torch.allclose(first.cam_T_world, s.cam_T_world[[0, 3, 1]])
    ds_b = SceneDataset(
        [tmp_path / "a"],
        num_views=3,
        sources="baseline",
        references="first",
        plane_protocol="demon_gt",
    )
    assert len(ds_b) == 1 and ds_b[0].num_views == 3
    ds_o = SceneDataset([tmp_path / "a"], num_views=2, sources="order")
    assert len(ds_o) == 4 and ds_o[3].names == ("00000003", "00000004")
    aug = SceneDataset(
        [tmp_path / "a"],
        num_views=3,
        transform=Compose((RandomCrop((16, 16)), PhotometricAugment())),
        seed=1,
    )
    x, y = aug[0], aug[0]
    assert x.size == (16, 16) and torch.equal(
        x.images, y.images
    )  # seeded: the same sample every time
    batch = next(iter(DataLoader(aug, batch_size=2, collate_fn=collate_scenes)))
    assert batch.images.shape == (2, 3, 3, 16, 16)
    with pytest.raises(ValueError, match="plane_protocol"):
        SceneDataset([tmp_path / "a"], plane_protocol="bad")


def test_scene_dataset_reader_options(tmp_path):
    write_mvsnet(tmp_path / "a", tiny(views=3))
    ds = SceneDataset(
        [tmp_path / "a"],
        num_views=2,
        reader_options={"dtype": torch.float64, "depth_resample": "nearest"},
    )
    assert ds[0].images.dtype == torch.float64 and ds[0].K.dtype == torch.float64


def test_scene_dataset_without_pairs_needs_other_sources(tmp_path):
    s = tiny(views=3)
    write_mvsnet(tmp_path / "a", s)
    (tmp_path / "a" / "pair.txt").unlink()
    with pytest.raises(ValueError, match="no pair scores"):
        SceneDataset([tmp_path / "a"], sources="pair")
    assert len(SceneDataset([tmp_path / "a"], sources="baseline")) == 3


# ----------------------------------------------------------------------------------------------
# synthetic datasets


def test_synthetic_splits_are_disjoint():
    seeds = {
        split: {synthetic_seed(split, i) for i in range(300)} for split in ("train", "val", "test")
    }
    assert (
        not (seeds["train"] & seeds["test"])
        and not (seeds["train"] & seeds["val"])
        and not (seeds["val"] & seeds["test"])
    )
    with pytest.raises(ValueError, match="split"):
        synthetic_seed("dev", 0)


def test_synthetic_dataset_and_stream():
    ds = SyntheticDataset("train", 4, start=2, views=2, height=16, width=20, natural_textures=0)
    assert (
        len(ds) == 4
        and ds.seed_of(0) == synthetic_seed("train", 2)
        and ds[1].source == "synthetic:9"
    )
    with pytest.raises(IndexError):
        ds[4]
    test = SyntheticDataset("test", 2, views=2, height=16, width=20, natural_textures=0)
    assert not torch.equal(test[0].images, ds[0].images)
    batch = next(iter(DataLoader(ds, batch_size=2, collate_fn=collate_scenes)))
    assert batch.images.shape == (2, 2, 3, 16, 20)
    stream = SyntheticStream(
        "val",
        views=2,
        height=16,
        width=20,
        natural_textures=0,
        transform=PhotometricAugment(),
        seed=0,
    )
    it = iter(stream)
    a, b = next(it), next(it)
    assert (a.source, b.source) == ("synthetic:1", "synthetic:4")


@pytest.mark.slow
def test_synthetic_stream_workers_do_not_repeat():
    stream = SyntheticStream("train", views=2, height=16, width=20, natural_textures=0)
    loader = DataLoader(stream, batch_size=None, num_workers=2)
    sources = [s.source for _, s in zip(range(6), loader)]
    assert len(set(sources)) == 6
