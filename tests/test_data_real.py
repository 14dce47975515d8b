"""The real DeMoN pairs of ``shared/data/demon-pairs``: they load with the right cameras.

Checked by reprojecting their ground truth (an independent float64 projection and mvsgeom),
read directly and after conversion to the MVSNet and the release formats.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

import mvsgeom
from atvsnet.pipelines.data import SceneDataset
from mvsgeom.io import read_scene, write_mvsnet, write_release

ROOT = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "demon-pairs"
PAIRS = {
    "mvs_test_00000": (0.003, 0.85),
    "sun3d_train_00000": (0.01, 0.75),
}  # median rel, share within 1 %

pytestmark = pytest.mark.skipif(
    not ROOT.is_dir(), reason=f"real data not present ({ROOT} is absent)"
)


def reprojection(scene):
    """Relative disparity disagreement of view 0's GT projected into view 1, float64 numpy."""
    d = scene.depth.double().numpy()[:, 0]
    K0, K1 = scene.K[0].double().numpy(), scene.K[1].double().numpy()
    T0, T1 = scene.cam_T_world[0].double().numpy(), scene.cam_T_world[1].double().numpy()
    H, W = d.shape[1:]
    ys, xs = np.mgrid[0:H, 0:W].astype(np.float64)
    X = (
        np.linalg.inv(K0)
        @ np.stack([xs, ys, np.ones_like(xs)]).reshape(3, -1)
        * d[0].reshape(1, -1)
    )
    Xs = (T1 @ np.linalg.inv(T0) @ np.vstack([X, np.ones((1, X.shape[1]))]))[:3]
    u, v = ((K1 @ Xs)[:2] / Xs[2]).reshape(2, H, W)
    z = Xs[2].reshape(H, W)
    xi, yi = np.rint(u).astype(int), np.rint(v).astype(int)
    ok = (d[0] > 0) & (z > 0) & (xi >= 0) & (yi >= 0) & (xi < W) & (yi < H)
    d1 = d[1][np.clip(yi, 0, H - 1), np.clip(xi, 0, W - 1)]
    ok &= d1 > 0
    return np.abs(z[ok] / d1[ok] - 1.0), ok.mean()


@pytest.mark.parametrize("name", sorted(PAIRS))
def test_demon_pair_loads(name):
    s = read_scene(ROOT / name)
    assert s.images.shape == (2, 3, 480, 640) and s.depth.shape == (2, 1, 480, 640)
    assert s.names == ("0000", "0001")
    assert 0 <= float(s.images.min()) and float(s.images.max()) <= 1
    assert torch.allclose(s.K[:, 0, 2], torch.tensor(320.0)) and torch.allclose(
        s.K[:, 1, 2], torch.tensor(240.0)
    )
    R = s.cam_T_world[:, :3, :3].double()
    assert torch.allclose(
        R @ R.transpose(1, 2), torch.eye(3, dtype=torch.float64).expand(2, 3, 3), atol=1e-5
    )


@pytest.mark.parametrize("name", sorted(PAIRS))
def test_demon_pair_gt_reprojects(name):
    max_median, min_share = PAIRS[name]
    s = read_scene(ROOT / name, dtype=torch.float64)
    rel, covered = reprojection(s)
    assert covered > 0.5
    assert np.median(rel) < max_median and (rel < 0.01).mean() > min_share
    # through mvsgeom: the geometric error of the GT pair
    disp = s.disparity
    T = mvsgeom.relative_pose(s.cam_T_world[:1], s.cam_T_world[1:])
    e, m = mvsgeom.geometric_error(disp[:1], disp[1:], s.K[:1], s.K[1:], T)
    r = (e / disp[:1])[m]
    assert r.median() < max_median and (r < 0.01).float().mean() > min_share
    # ... and a wrong pose (inverted relative motion) fails the same check
    T_bad = mvsgeom.relative_pose(s.cam_T_world[1:], s.cam_T_world[:1])
    e_bad, m_bad = mvsgeom.geometric_error(disp[:1], disp[1:], s.K[:1], s.K[1:], T_bad)
    assert (e_bad / disp[:1])[m_bad].median() > 5 * r.median()
    # GT warps bring the source image onto the reference where the depths agree
    ep, mp = mvsgeom.photometric_error(s.images[:1], s.images[1:], disp[:1], s.K[:1], s.K[1:], T)
    good = mp & m & (e / disp[:1] < 0.01)
    assert ep.mean(1, keepdim=True)[good].median() < 0.5 * (s.images[0] - s.images[1]).abs().mean()


@pytest.mark.parametrize("fmt", ["mvsnet", "release"])
def test_demon_pair_through_other_formats(tmp_path, fmt):
    s = read_scene(ROOT / "mvs_test_00000", dtype=torch.float64)
    d = s.disparity.flatten(1)
    s = s.replace(disparity_range=torch.stack([d[d > 0].min().expand(2), d.max(1).values], -1))
    (write_mvsnet if fmt == "mvsnet" else write_release)(tmp_path / fmt, s)
    r = read_scene(tmp_path / fmt, dtype=torch.float64)
    assert torch.allclose(r.K, s.K, atol=1e-9) and torch.allclose(
        r.cam_T_world, s.cam_T_world, atol=1e-12
    )
    if fmt == "release":  # GT for every view with depth
        assert torch.equal(r.depth.float(), s.depth.float())
    rel, _ = reprojection(r)
    assert np.median(rel) < 0.003


def test_demon_pairs_dataset():
    ds = SceneDataset(
        [ROOT / n for n in sorted(PAIRS)],
        num_views=2,
        sources="baseline",
        plane_protocol="demon_gt",
    )
    assert len(ds) == 4  # both views of both pairs as references
    s = ds[0]
    lo, hi = s.disparity_range[0].tolist()
    disp = s.disparity[0][s.depth[0] > 0]
    assert lo < float(disp.quantile(0.1)) and hi > float(disp.quantile(0.9))
