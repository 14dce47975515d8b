"""Real cameras: the demon-pairs (GT depth for both views) from ../shared/data/demon-pairs."""

from __future__ import annotations

import numpy as np
import pytest
import reference as R
import torch
from conftest import DEMON_PAIRS, assert_close

from mvsgeom import (
    geometric_error,
    photometric_error,
    relative_pose,
    rescale_disparity,
    visual_hull,
    warp_by_disparity,
)

F64 = torch.float64
PAIRS = ["mvs_test_00000", "sun3d_train_00000"]

pytestmark = pytest.mark.skipif(
    not DEMON_PAIRS.is_dir(),
    reason=f"real-camera tests need the shared demon-pairs data at {DEMON_PAIRS} (../shared next to the repository)",
)


def _load(name: str) -> dict:
    from PIL import Image

    root = DEMON_PAIRS / name
    K = torch.from_numpy(np.loadtxt(root / "cam.txt")).reshape(1, 3, 3)
    poses = np.loadtxt(root / "poses.txt").reshape(-1, 3, 4)
    T = np.tile(np.eye(4), (len(poses), 1, 1))
    T[:, :3] = poses
    T = torch.from_numpy(T)
    out = {"K": K, "ref_T_world": T[:1], "src_T_world": T[1:2]}
    for key, stem in (("ref", "0000"), ("src", "0001")):
        img = np.asarray(Image.open(root / f"{stem}.jpg").convert("RGB"), dtype=np.float64) / 255.0
        depth = np.load(root / f"{stem}.npy").astype(np.float64)
        ok = np.isfinite(depth) & (depth > 0)
        out[key] = torch.from_numpy(img).permute(2, 0, 1)[None].contiguous()
        out["d_" + key] = torch.from_numpy(np.where(ok, 1.0 / np.where(ok, depth, 1.0), 0.0))[
            None, None
        ]
    out["src_T_ref"] = relative_pose(out["ref_T_world"], out["src_T_world"])
    return out


@pytest.fixture(scope="module", params=PAIRS)
def pair(request):
    return request.param, _load(request.param)


def test_gt_warp_beats_flat_scene_warp(pair):
    """Warping the source by the GT reference disparity explains the reference image better (by
    8 % or more in mean abs error) than warping it by a fronto-parallel plane at any of five GT
    disparity quantiles (on pixels both can warp)."""
    name, p = pair
    K, T = p["K"], p["src_T_ref"]
    e_gt, m_gt = photometric_error(p["ref"], p["src"], p["d_ref"], K, K, T)
    valid = p["d_ref"][p["d_ref"] > 0]
    for q in (0.1, 0.3, 0.5, 0.7, 0.9):  # GT beats every fronto-parallel plane through the scene
        flat = torch.full_like(p["d_ref"], float(valid.quantile(q)))
        e_flat, m_flat = photometric_error(p["ref"], p["src"], flat, K, K, T)
        both = (m_gt & m_flat)[:, 0]
        assert both.float().mean() > 0.3, f"{name}: too few co-visible pixels"
        gt_err, flat_err = e_gt.mean(1)[both].mean(), e_flat.mean(1)[both].mean()
        assert gt_err < 0.92 * flat_err, (
            f"{name}, plane at the {q:.0%} quantile: GT {gt_err:.4f} vs flat {flat_err:.4f}"
        )


def test_gt_geometric_error_is_small_where_views_agree(pair):
    """Median relative e_g of the GT pair < 1 %, and most co-visible pixels agree within 1 %."""
    name, p = pair
    K, T = p["K"], p["src_T_ref"]
    for mode in ("nearest", "bilinear"):
        e, m = geometric_error(p["d_ref"], p["d_src"], K, K, T, mode=mode)
        rel = (e / p["d_ref"].clamp_min(1e-12))[m]
        assert m.float().mean() > 0.3, f"{name}: too few co-visible pixels"
        assert rel.median() < 0.01, f"{name} {mode}: median relative e_g {float(rel.median()):.4%}"
        assert (rel < 0.01).float().mean() > 0.6, (
            f"{name} {mode}: {float((rel < 0.01).float().mean()):.1%} within 1 %"
        )


def test_gt_rescaled_source_matches_reference_depth(pair):
    """d*_src sampled where the reference GT lands equals the reference GT (the same as e_g,
    through rescale_disparity + warp_by_disparity instead)."""
    name, p = pair
    K, T = p["K"], p["src_T_ref"]
    d_star, ok = rescale_disparity(p["d_src"], K, K, T)
    holes = torch.where(ok, d_star, torch.zeros_like(d_star))
    warped, m = warp_by_disparity(holes, p["d_ref"], K, K, T, mode="nearest")
    good = m & (warped > 0)
    rel = ((warped - p["d_ref"]).abs() / p["d_ref"].clamp_min(1e-12))[good]
    assert rel.median() < 0.01, f"{name}: {float(rel.median()):.4%}"


def test_gt_visual_hull_is_consistent_around_the_surface(pair):
    """Two views, GT maps: voxels 3 % behind the reference surface are inside both views' cones
    far more often than voxels 3 % in front of it (which the reference view carves)."""
    name, p = pair
    d = p["d_ref"][:, :, ::8, ::8].contiguous()  # sub-sample the reference grid (K accordingly)
    d_src = p["d_src"][:, :, ::8, ::8].contiguous()
    K8 = p["K"].clone()
    K8[:, :2] /= 8  # pixel x -> x / 8 (sub-sampling keeps pixel 0 at pixel 0)
    med = float(d[d > 0].median())
    planes = torch.tensor([[0.97 * med, 1.03 * med]], dtype=F64)
    Ks = torch.stack([K8, K8], 1)
    Ts = torch.stack([p["ref_T_world"], p["src_T_world"]], 1)
    hull = visual_hull(planes, torch.stack([d, d_src], 1), Ks, Ts, invalid="ignore")[0, 0]
    near_surface = ((d[0, 0] - med).abs() < 0.01 * med) & (d[0, 0] > 0)
    if near_surface.sum() < 10:
        pytest.skip(f"{name}: too few pixels near the median depth")
    behind, front = hull[0][near_surface], hull[1][near_surface]
    assert behind.mean() > 0.8 and front.mean() < 0.2, (
        name,
        float(behind.mean()),
        float(front.mean()),
    )


def _orthonormal(T: torch.Tensor) -> torch.Tensor:
    """The pose with its rotation projected onto SO(3) (the files hold 7 digits: R R^T = I to ~1e-6,
    where a rigid and a general inverse differ by as much)."""
    U, _, Vh = torch.linalg.svd(T[:, :3, :3])
    out = T.clone()
    out[:, :3, :3] = U @ Vh
    return out


def _crop(p: dict, size=(6, 8)):
    """A small fully-valid crop of the reference and the source window its GT projects into,
    with the principal points shifted accordingly (another size than the reference crop)."""
    d = p["d_ref"][0, 0]
    H, W = d.shape
    K = p["K"]
    T = _orthonormal(p["src_T_ref"])
    A = K[0] @ T[0, :3, :3] @ torch.linalg.inv(K[0])
    b = K[0] @ T[0, :3, 3]
    for y0 in range(H // 3, H - size[0], 17):
        for x0 in range(W // 3, W - size[1], 23):
            crop = d[y0 : y0 + size[0], x0 : x0 + size[1]]
            if not (crop > 0).all():
                continue
            ys, xs = torch.meshgrid(
                torch.arange(y0, y0 + size[0], dtype=F64),
                torch.arange(x0, x0 + size[1], dtype=F64),
                indexing="ij",
            )
            h = (
                torch.einsum("ij,jhw->ihw", A, torch.stack([xs, ys, torch.ones_like(xs)]))
                + crop * b[:, None, None]
            )
            px, py = h[0] / h[2], h[1] / h[2]
            xa, xb, ya, yb = (
                int(px.min()) - 2,
                int(px.max()) + 3,
                int(py.min()) - 2,
                int(py.max()) + 3,
            )
            if (
                xa < 0
                or ya < 0
                or xb > W
                or yb > H
                or not (p["d_src"][0, 0, ya:yb, xa:xb] > 0).all()
            ):
                continue
            K_ref, K_src = K.clone(), K.clone()
            K_ref[0, 0, 2] -= x0
            K_ref[0, 1, 2] -= y0
            K_src[0, 0, 2] -= xa
            K_src[0, 1, 2] -= ya
            sl_r = (slice(None), slice(None), slice(y0, y0 + size[0]), slice(x0, x0 + size[1]))
            sl_s = (slice(None), slice(None), slice(ya, yb), slice(xa, xb))
            return {
                "ref": p["ref"][sl_r].contiguous(), "d_ref": p["d_ref"][sl_r].contiguous(),
                "src": p["src"][sl_s].contiguous(), "d_src": p["d_src"][sl_s].contiguous(),
                "K_ref": K_ref, "K_src": K_src, "src_T_ref": T,
            }  # fmt: skip
    raise AssertionError("no fully valid crop found")


def test_real_camera_crops_match_the_reference(pair):
    """Real intrinsics and poses (crops with shifted principal points, source window of another
    size): photometric and geometric error equal the loop reference to 1e-9."""
    name, p = pair
    c = _crop(p)
    cams = (c["K_ref"], c["K_src"], c["src_T_ref"])
    (e, m), (er, mr) = (
        photometric_error(c["ref"], c["src"], c["d_ref"], *cams),
        R.photometric_error(c["ref"], c["src"], c["d_ref"], *cams),
    )
    assert torch.equal(m, mr) and m.any(), name
    assert_close(e, er, 1e-9, "e_p")
    for mode in ("nearest", "bilinear"):
        (g, gm), (gr, gmr) = (
            geometric_error(c["d_ref"], c["d_src"], *cams, mode=mode),
            R.geometric_error(c["d_ref"], c["d_src"], *cams, mode=mode),
        )
        assert torch.equal(gm, gmr), (name, mode)
        assert_close(g, gr, 1e-9, f"e_g {mode}")
