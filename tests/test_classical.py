"""classical_mvs and its building blocks: exact synthetic scenes, the real DeMoN pairs, references."""

from __future__ import annotations

import itertools
import math
import os

import numpy as np
import pytest
import torch

import mvsgeom
from mvsgeom.core import _costs
from mvsgeom.synthetic import patches
from mvsgeom.core.classical import NAIVE_ZNCC, _winner, classical_mvs

DEMON = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data", "demon-pairs")


# ----------------------------------------------------------------------------------------------
# building blocks against obviously correct references


@pytest.mark.parametrize(
    "shape, r", [((5, 7), 2), ((3, 4), 2), ((5, 2), 3), ((1, 1), 1), ((6, 9), 0)]
)
def test_box_sum_equals_loops(shape, r):
    x = torch.rand(2, *shape, dtype=torch.float64)
    want = torch.zeros_like(x)
    for i, j in itertools.product(range(shape[0]), range(shape[1])):
        want[:, i, j] = x[:, max(0, i - r) : i + r + 1, max(0, j - r) : j + r + 1].sum((-1, -2))
    assert torch.allclose(_costs.box_sum(x, r), want, atol=1e-12)


def test_zncc_equals_direct_formula():
    g = torch.Generator().manual_seed(0)
    ref = torch.randn(9, 11, generator=g, dtype=torch.float64)
    warped = torch.randn(3, 9, 11, generator=g, dtype=torch.float64)
    z = _costs.ZNCC(ref, 1, floor=0.0)
    got = z(warped)
    i, j = 4, 5
    a = ref[i - 1 : i + 2, j - 1 : j + 2].flatten()
    b = warped[2, i - 1 : i + 2, j - 1 : j + 2].flatten()
    a, b = a - a.mean(), b - b.mean()
    assert got[2, i, j].item() == pytest.approx(1 - float(a @ b / (a.norm() * b.norm())), abs=1e-10)
    assert float(z(ref[None])[0, 3:-3, 3:-3].max()) < 1e-10  # identical windows cost 0


def _sgm_reference(C, p1, p2, paths=8, guide=None, gamma=None):
    """Hirschmueller's recursion, pixel by pixel, for every path direction."""
    D, H, W = C.shape
    dirs = [(0, 1), (0, -1), (1, 0), (-1, 0)] + (
        [(1, 1), (1, -1), (-1, 1), (-1, -1)] if paths == 8 else []
    )
    total = torch.zeros_like(C)
    for dy, dx in dirs:
        L = torch.zeros_like(C)
        ys = range(H) if dy >= 0 else range(H - 1, -1, -1)
        xs = range(W) if dx >= 0 else range(W - 1, -1, -1)
        order = [(y, x) for y in ys for x in xs] if dx == 0 else [(y, x) for x in xs for y in ys]
        for y, x in order:
            py, px = y - dy, x - dx
            if not (0 <= py < H and 0 <= px < W):
                L[:, y, x] = C[:, y, x]
                continue
            prev = L[:, py, px]
            m = prev.min()
            pen = (
                p2
                if gamma is None
                else max(p1, p2 / (1 + abs(float(guide[y, x] - guide[py, px])) / gamma))
            )
            up = torch.full_like(prev, math.inf)
            up[1:] = prev[:-1] + p1
            down = torch.full_like(prev, math.inf)
            down[:-1] = prev[1:] + p1
            L[:, y, x] = (
                C[:, y, x]
                + torch.stack([prev, up, down, (m + pen).expand_as(prev)]).min(0).values
                - m
            )
        total += L
    return total


@pytest.mark.parametrize("paths", [4, 8])
@pytest.mark.parametrize("gamma", [None, 0.3])
def test_sgm_equals_reference(paths, gamma):
    g = torch.Generator().manual_seed(1)
    C = torch.rand(5, 6, 7, generator=g, dtype=torch.float64)
    guide = torch.rand(6, 7, generator=g, dtype=torch.float64)
    got = _costs.sgm(C, 0.1, 0.5, paths=paths, guide=guide, gamma=gamma)
    assert torch.allclose(got, _sgm_reference(C, 0.1, 0.5, paths, guide, gamma), atol=1e-12)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_grey_sweep_equals_plane_sweep(dtype):
    g = torch.Generator().manual_seed(2)
    src = torch.rand(1, 2, 30, 40, generator=g).to(dtype)
    K = torch.tensor([[[35.0, 0, 19.5], [0, 35, 14.5], [0, 0, 1]]], dtype=dtype)
    K_src = mvsgeom.scale_intrinsics(K, 0.9, 1.1)
    T = mvsgeom.relative_pose(
        patches.look_at((0, 0, 0), (0, 0, 3), dtype)[None],
        patches.look_at((0.5, 0.1, -0.2), (0, 0, 3), dtype)[None],
    )
    planes = torch.linspace(0.0, 1.0, 16, dtype=dtype)
    want, want_mask = mvsgeom.plane_sweep(src, planes[None], K, K_src, T, ref_size=(20, 25))
    got, mask = _costs.GreySweep(src[0], K, K_src, T, (20, 25))(planes)
    assert torch.equal(mask, want_mask[0]) and 0.5 < mask.double().mean() < 1
    assert torch.allclose(got, want[0], atol=1e-6 if dtype == torch.float32 else 1e-12)


def test_best_k_buffers():
    g = torch.Generator().manual_seed(3)
    costs = torch.rand(5, 4, 3, 2, generator=g, dtype=torch.float64)
    best = torch.full((2, 4, 3, 2), math.inf, dtype=torch.float64)
    for c in costs:
        _costs.insert_best_k(best, c)
    assert torch.equal(best, costs.sort(0).values[:2])


def test_winner_parabola_is_exact_on_a_parabola():
    planes = torch.linspace(0.1, 1.0, 10, dtype=torch.float64)
    true = torch.tensor([[0.43, 0.5], [0.77, 0.1]], dtype=torch.float64)  # 0.1 = the first plane
    volume = (planes[:, None, None] - true) ** 2  # (D, 2, 2): a parabola in disparity
    disp, conf = _winner(volume, planes, True)
    assert torch.allclose(disp, true, atol=1e-12)
    assert (conf >= 0).all() and (conf <= 1).all()
    disp, _ = _winner(volume, planes, False)
    assert torch.allclose(disp, planes[(volume.argmin(0))])


# ----------------------------------------------------------------------------------------------
# the pipeline


@pytest.fixture(scope="module")
def scene():
    return patches.default_scene(4, 96, 128, dtype=torch.float32)


@pytest.fixture(scope="module")
def big_scene():
    return patches.default_scene(4, 192, 256, dtype=torch.float32)


def _plane_errors(disp, scene, planes):
    return (disp - 1 / scene["depth"][:1]).abs() / (planes[1] - planes[0]), disp > 0


def test_exact_plane_is_recovered_almost_everywhere():
    s = patches.default_scene(3, 96, 128, card=False, dtype=torch.float32)
    planes = torch.linspace(1 / 6, 1 / 3, 48)
    disp, conf = classical_mvs(s["images"], s["K"], s["cam_T_world"], planes, scale=1.0)
    err, ok = _plane_errors(disp, s, planes)
    assert ok.all()
    assert (err < 1).double().mean() > 0.95  # within one plane spacing (measured 0.968)
    assert (err < 0.5).double().mean() > 0.85  # sub-plane refinement (measured 0.887)
    assert disp.shape == conf.shape == (1, 1, 96, 128) and disp.dtype == torch.float32
    assert (conf >= 0).all() and (conf <= 1).all()


def test_occluding_card_and_half_resolution(big_scene):
    s = big_scene
    planes = torch.linspace(1 / 6, 1 / 2.5, 64)
    disp, _ = classical_mvs(s["images"], s["K"], s["cam_T_world"], planes)  # scale 0.5
    err, ok = _plane_errors(disp, s, planes)
    assert ok.all() and (err < 2).double().mean() > 0.9  # measured 0.936
    naive, _ = classical_mvs(s["images"], s["K"], s["cam_T_world"], planes, **NAIVE_ZNCC)
    err_naive, _ = _plane_errors(naive, s, planes)
    assert err.mean() < 0.8 * err_naive.mean()  # measured 0.73 vs 1.07 plane spacings


def test_consistency_check_removes_wrong_pixels(scene):
    planes = torch.linspace(1 / 6, 1 / 2.5, 64)
    dense, _ = classical_mvs(
        scene["images"][:2], scene["K"][:2], scene["cam_T_world"][:2], planes, scale=1.0
    )
    checked, conf = classical_mvs(
        scene["images"][:2],
        scene["K"][:2],
        scene["cam_T_world"][:2],
        planes,
        scale=1.0,
        consistency=True,
    )
    err_d, _ = _plane_errors(dense, scene, planes)
    err_c, ok = _plane_errors(checked, scene, planes)
    assert 0.7 < ok.double().mean() < 1.0
    # what is left is mostly foreground fattening at the card, which both views share
    assert (err_c[ok] > 3).double().mean() < 0.7 * (
        err_d > 3
    ).double().mean()  # measured 0.08 vs 0.134
    assert (conf[~ok] == 0).all()


def test_descending_planes_give_the_same_map(scene):
    planes = torch.linspace(1 / 6, 1 / 2.5, 32)
    a, ca = classical_mvs(scene["images"], scene["K"], scene["cam_T_world"], planes)
    b, cb = classical_mvs(scene["images"], scene["K"], scene["cam_T_world"], planes.flip(0))
    # the same up to SGM tie-breaking
    assert ((a - b).abs() < 1e-4).double().mean() > 0.95


def test_textureless_images_give_finite_output():
    s = patches.default_scene(3, 24, 32)
    flat = torch.full_like(s["images"], 0.5)
    for kw in ({}, dict(consistency=True), NAIVE_ZNCC, dict(aggregation="box")):
        disp, conf = classical_mvs(
            flat, s["K"], s["cam_T_world"], torch.linspace(0.1, 0.5, 8, dtype=torch.float64), **kw
        )
        assert torch.isfinite(disp).all() and torch.isfinite(conf).all() and (conf >= 0).all()


def test_grey_input_and_float64(scene):
    grey = scene["images"].mean(1, keepdim=True).double()
    disp, conf = classical_mvs(
        grey,
        scene["K"].double(),
        scene["cam_T_world"].double(),
        torch.linspace(0.2, 0.4, 16, dtype=torch.float64),
        scale=0.5,
    )
    assert disp.dtype == torch.float64 and disp.shape == (1, 1, 96, 128)


def test_float32_work_matches_the_inputs_dtype_and_chunks_do_not_matter(scene):
    args = (
        scene["images"].double(),
        scene["K"].double(),
        scene["cam_T_world"].double(),
        torch.linspace(1 / 6, 1 / 2.5, 24, dtype=torch.float64),
    )
    fast, conf = classical_mvs(*args)  # dtype=torch.float32: the default working dtype
    slow, _ = classical_mvs(*args, dtype=None)  # float64 throughout, as before dtype existed
    assert fast.dtype == conf.dtype == torch.float64
    step = float(args[3][1] - args[3][0])
    assert ((fast - slow).abs() < 1e-3 * step).double().mean() > 0.999
    for chunk in (1, 5, 24):
        assert torch.equal(classical_mvs(*args, chunk=chunk)[0], fast)


def test_errors(scene):
    img, K, T = scene["images"], scene["K"], scene["cam_T_world"]
    planes = torch.linspace(0.2, 0.4, 8)
    with pytest.raises(mvsgeom.ShapeError, match="images"):
        classical_mvs(img[:1], K[:1], T[:1], planes)
    with pytest.raises(mvsgeom.ShapeError, match="K"):
        classical_mvs(img, K[:2], T, planes)
    with pytest.raises(mvsgeom.ShapeError, match="planes"):
        classical_mvs(img, K, T, planes[None])
    with pytest.raises(ValueError, match="planes"):
        classical_mvs(img, K, T, torch.tensor([0.2, 0.1, 0.3]))
    with pytest.raises(ValueError, match="planes"):
        classical_mvs(img, K, T, torch.tensor([0.2, math.nan]))
    for kw, name in [
        (dict(window=4), "window"),
        (dict(scale=0.0), "scale"),
        (dict(best_k=0), "best_k"),
        (dict(aggregation="bp"), "aggregation"),
        (dict(paths=2), "paths"),
        (dict(median=2), "median"),
        (dict(p1=1.0, p2=0.5), "p1"),
        (dict(chunk=0), "chunk"),
        (dict(dtype=torch.bfloat16), "dtype"),
    ]:
        with pytest.raises(ValueError, match=name):
            classical_mvs(img, K, T, planes, **kw)


# ----------------------------------------------------------------------------------------------
# real scenes: DeMoN pairs with GT depth


def _load_pair(name):
    from PIL import Image

    folder = os.path.join(DEMON, name)
    img = np.stack(
        [
            np.asarray(
                Image.open(os.path.join(folder, f"{v}.jpg")).convert("RGB"), dtype=np.float32
            )
            / 255
            for v in ("0000", "0001")
        ]
    )
    gt = np.load(os.path.join(folder, "0000.npy"))
    K = np.loadtxt(os.path.join(folder, "cam.txt")).reshape(3, 3)
    T = np.tile(np.eye(4), (2, 1, 1))
    T[:, :3] = np.loadtxt(os.path.join(folder, "poses.txt")).reshape(-1, 3, 4)[:2]
    gt = torch.from_numpy(np.where(np.isfinite(gt) & (gt > 0), gt, 0)).float()[None, None]
    return (
        torch.from_numpy(img).permute(0, 3, 1, 2),
        torch.from_numpy(np.stack([K, K])).float(),
        torch.from_numpy(T).float(),
        gt,
    )


@pytest.mark.skipif(
    not os.path.isdir(DEMON), reason="../shared/data/demon-pairs not present (real GT pairs)"
)
@pytest.mark.parametrize("name", ["mvs_test_00000", "sun3d_train_00000"])
def test_real_pairs_classical_beats_naive_zncc(name):
    img, K, T, gt = _load_pair(name)
    # planes by the release's DeMoN protocol: GT inverse depth, 10th pct / 1.3 .. 90th pct * 1.3
    inv = 1 / gt[gt > 0].double()
    planes = torch.linspace(float(inv.quantile(0.1) / 1.3), float(inv.quantile(0.9) * 1.3), 128)
    scores = {}
    for label, kw in (("classical", {}), ("naive", NAIVE_ZNCC)):
        disp, _ = classical_mvs(img, K, T, planes, **kw)
        depth = torch.where(disp > 0, 1 / disp.clamp_min(1e-12), torch.zeros_like(disp))
        scores[label] = {k: float(v[0]) for k, v in mvsgeom.depth_metrics(depth, gt).items()}
    c, n = scores["classical"], scores["naive"]
    assert c["valid_pixels"] == n["valid_pixels"]  # both dense: the same pixels are scored
    assert c["L1_rel"] < 0.6 * n["L1_rel"]  # measured 0.11 vs 0.24 (mvs), 0.17 vs 0.36 (sun3d)
    assert c["sc_inv"] < 0.85 * n["sc_inv"]
    assert c["L1_inv"] < 0.8 * n["L1_inv"]
    assert c["inlier_10"] > n["inlier_10"] + 5
