"""The real Middlebury 2014 Motorcycle pair (scikit-image's copy): exact rectified cameras."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import torch

from mvsgeom.io import SceneFormatError, detect_format, read_scene
from mvsgeom.io.middlebury import (
    MOTORCYCLE_CALIBRATION,
    MOTORCYCLE_FILES,
    read_middlebury_motorcycle,
)
from mvsgeom import photometric_error, relative_pose

skimage_data = pytest.importorskip(
    "skimage.data", reason="scikit-image (the data extra) ships the pair"
)


@pytest.fixture(scope="module")
def scene():
    try:
        return read_middlebury_motorcycle(dtype=torch.float64)
    except SceneFormatError as exc:  # pragma: no cover - an old scikit-image without the files
        pytest.skip(f"motorcycle pair not available offline: {exc}")


def _warp_error(scene, sign: float):
    T = scene.cam_T_world.clone()
    T[1, :3, 3] *= sign
    d = torch.where(
        scene.depth[:1] > 0, 1 / scene.depth[:1].clamp_min(1e-12), torch.zeros_like(scene.depth[:1])
    )
    e, m = photometric_error(
        scene.images[:1],
        scene.images[1:],
        d,
        scene.K[:1],
        scene.K[1:2],
        relative_pose(T[:1], T[1:]),
    )
    return e.mean(1, keepdim=True)[m], m


def test_depth_follows_the_calibration_formula(scene):
    _, _, disp = skimage_data.stereo_motorcycle()
    c = MOTORCYCLE_CALIBRATION
    ok = np.isfinite(disp)
    want = c["focal"] * c["baseline_mm"] / 1000 / (disp[ok] + c["doffs"])
    got = scene.depth[0, 0].numpy()[ok]
    np.testing.assert_allclose(got, want, rtol=1e-6)
    assert bool((scene.depth[0, 0][torch.from_numpy(~ok)] == 0).all())
    assert bool((scene.depth[1] == 0).all())  # no ground truth for the right view
    assert 2.0 < float(np.percentile(got, 1)) and float(np.percentile(got, 99)) < 5.5  # metres


def test_right_camera_sign_by_warping_with_gt(scene):
    """Right image warped onto the left by the GT: small error; the mirrored baseline: large."""
    good, m = _warp_error(scene, 1.0)
    wrong, m_wrong = _warp_error(scene, -1.0)
    unwarped = (scene.images[0] - scene.images[1]).abs().mean(0)
    assert m.double().mean() > 0.85
    assert float(good.mean()) < 0.05
    assert float(good.mean()) < 0.35 * float(unwarped.mean())
    assert float(good.mean()) < 0.5 * float(wrong.mean())


def test_pixel_disparity_range_and_rectified_cameras(scene):
    c = MOTORCYCLE_CALIBRATION
    fB = c["focal"] * c["baseline_mm"] / 1000
    torch.testing.assert_close(
        scene.disparity_range[0],
        torch.tensor([c["doffs"] / fB, (64 + c["doffs"]) / fB], dtype=torch.float64),
    )
    assert float(scene.K[1, 0, 2] - scene.K[0, 0, 2]) == pytest.approx(c["doffs"])
    src_T_ref = relative_pose(scene.cam_T_world[:1], scene.cam_T_world[1:])[0]
    torch.testing.assert_close(src_T_ref[:3, :3], torch.eye(3, dtype=torch.float64))
    torch.testing.assert_close(
        src_T_ref[:3, 3], torch.tensor([-c["baseline_mm"] / 1000, 0, 0], dtype=torch.float64)
    )
    # the GT (finite) disparities lie in the default search range
    gt_px = scene.depth[0, 0][scene.depth[0, 0] > 0].reciprocal() * fB - c["doffs"]
    assert float(gt_px.min()) > 0 and float(gt_px.max()) < 64


def test_local_copy_views_and_errors(scene, tmp_path):
    src = skimage_data.__file__.rsplit("/", 1)[0]
    for f in MOTORCYCLE_FILES:
        shutil.copy(f"{src}/{f}", tmp_path / f)
    assert detect_format(tmp_path) == "middlebury_motorcycle"
    s = read_scene(tmp_path, views=["right", "left"], load_depth=False)
    assert s.names == ("right", "left") and s.depth is None
    torch.testing.assert_close(s.images[1].double(), scene.images[0], atol=1e-6, rtol=0)
    with pytest.raises(ValueError, match="views"):
        read_middlebury_motorcycle(tmp_path, views=["middle"])
    with pytest.raises(ValueError, match="pixel_disparity_range"):
        read_middlebury_motorcycle(tmp_path, pixel_disparity_range=(10, 5))
    (tmp_path / "motorcycle_disp.npz").unlink()
    with pytest.raises(SceneFormatError, match="motorcycle_disp.npz: missing disparity file"):
        read_middlebury_motorcycle(tmp_path)
    np.savez(tmp_path / "motorcycle_disp.npz", np.zeros((3, 4), np.float32))
    with pytest.raises(SceneFormatError, match="shape"):
        read_middlebury_motorcycle(tmp_path)
