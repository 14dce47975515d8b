"""``read_middlebury_par``'s ``bounds`` (a world box -> each view's camera depth range) and
``turn_back`` (the shared templeRing copy's photos turned back as calibrated).

* ``box_disparity_range`` against sampled points: every point of the box has its disparity in
  the range, and the range is tight (corners reach both ends), over random rigs;
* ``turn_back`` against PIL's own rotation of the files, and against the calibration: the bright
  temple pixels of the turned-back photo lie in the projected bounding box.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from mvsgeom.io import read_middlebury_par
from mvsgeom.io.middlebury import box_disparity_range

ROOT = Path(__file__).resolve().parents[2] / "shared" / "data" / "middlebury-templering"
if not ROOT.is_dir():
    ROOT = Path("/work/shared/data/middlebury-templering")
HAVE_TEMPLE = (ROOT / "templeR_par.txt").is_file()
BOX = (-0.023121, -0.038009, -0.091940, 0.078626, 0.121636, -0.017395)  # the README's tight box


def _rig(seed: int, views: int) -> np.ndarray:
    """Cameras 3..6 units from the origin looking roughly at it (world to camera)."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(views):
        c = rng.normal(size=3)
        c *= rng.uniform(3, 6) / np.linalg.norm(c)
        z = -c / np.linalg.norm(c)
        x = np.cross(rng.normal(size=3), z)
        x /= np.linalg.norm(x)
        R = np.stack([x, np.cross(z, x), z])
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, -R @ c
        out.append(T)
    return np.stack(out)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 4))
def test_box_range_holds_every_point_and_is_tight(seed, views):
    T = _rig(seed, views)
    bounds = (-1.0, -0.5, -0.8, 0.7, 1.0, 0.6)
    rng = box_disparity_range(T, bounds)
    assert rng.shape == (views, 2) and (rng[:, 0] < rng[:, 1]).all()
    lo, hi = np.array(bounds[:3]), np.array(bounds[3:])
    pts = lo + np.random.default_rng(seed).uniform(size=(2000, 3)) * (hi - lo)
    corners = np.array(list(itertools.product(*zip(lo, hi))))
    for v in range(views):
        disp = 1 / (pts @ T[v, 2, :3] + T[v, 2, 3])
        assert (disp >= rng[v, 0] - 1e-12).all() and (disp <= rng[v, 1] + 1e-12).all()
        dc = 1 / (corners @ T[v, 2, :3] + T[v, 2, 3])
        np.testing.assert_allclose([dc.min(), dc.max()], rng[v], rtol=1e-12)


def test_box_range_refuses_bad_boxes_naming_them():
    T = np.eye(4)[None]
    with pytest.raises(ValueError, match="bounds: expected"):
        box_disparity_range(T, (0, 0, 1, 1, 1))
    with pytest.raises(ValueError, match="x0 < x1"):
        box_disparity_range(T, (1, 0, 1, 0, 1, 2))
    with pytest.raises(ValueError, match="not wholly in front of camera"):
        box_disparity_range(T, (-1, -1, -1, 1, 1, 2))  # the camera is inside the box


@pytest.mark.skipif(
    not HAVE_TEMPLE, reason="templeRing data not present (../shared/data/middlebury-templering)"
)
def test_turn_back_matches_pil_and_puts_the_temple_in_its_box():
    from PIL import Image

    views = [0, 12, 33, 46]  # both latitudes (views 1-31 are at -82 degrees, 32-47 at +82)
    s = read_middlebury_par(ROOT, views=views, bounds=BOX, turn_back=True)
    plain = read_middlebury_par(ROOT, views=views)
    assert s.images.shape == (4, 3, 480, 640) and plain.images.shape == (4, 3, 640, 480)
    assert plain.disparity_range is None and s.disparity_range.shape == (4, 2)
    lat = {
        ln.split()[2]: float(ln.split()[0])
        for ln in (ROOT / "templeR_ang.txt").read_text().splitlines()
        if ln
    }
    corners = torch.tensor(list(itertools.product(*zip(BOX[:3], BOX[3:]))), dtype=torch.float64)
    for i, name in enumerate(s.names):
        pil = (
            Image.open(ROOT / name).convert("RGB").rotate(-90 if lat[name] < 0 else 90, expand=True)
        )
        ref = torch.from_numpy(np.asarray(pil).copy()).permute(2, 0, 1).float() / 255
        assert torch.allclose(s.images[i], ref, atol=1e-6), name
        cam = corners @ s.cam_T_world[i, :3, :3].double().T + s.cam_T_world[i, :3, 3].double()
        uv = cam @ s.K[i].double().T
        uv = uv[:, :2] / uv[:, 2:]
        z = cam[:, 2]
        assert torch.allclose(
            s.disparity_range[i].double(), torch.stack([1 / z.max(), 1 / z.min()]), rtol=1e-5
        )
        grey = s.images[i].mean(0)
        ys, xs = torch.nonzero(grey > 60 / 255, as_tuple=True)
        inside = (
            (xs >= uv[:, 0].min())
            & (xs <= uv[:, 0].max())
            & (ys >= uv[:, 1].min())
            & (ys <= uv[:, 1].max())
        )
        assert inside.float().mean() >= 0.99, (name, inside.float().mean())


@pytest.mark.skipif(
    not HAVE_TEMPLE, reason="templeRing data not present (../shared/data/middlebury-templering)"
)
def test_turn_back_needs_the_angle_file(tmp_path):
    from mvsgeom.io import SceneFormatError

    (tmp_path / "templeR_par.txt").write_text((ROOT / "templeR_par.txt").read_text())
    (tmp_path / "templeR0001.png").write_bytes((ROOT / "templeR0001.png").read_bytes())
    with pytest.raises(SceneFormatError, match=r"\*_ang.txt"):
        read_middlebury_par(tmp_path, views=["templeR0001.png"], turn_back=True)
