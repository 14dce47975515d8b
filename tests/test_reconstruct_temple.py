"""Real photographs with exact cameras: the Middlebury templeRing (shared/data/middlebury-templering).

The shared copy's PNGs are 480 x 640 (portrait), while its README says 640 x 480 and the
calibration's principal point (302.3, 246.9) is that of a 640 x 480 image: the files are the
calibrated images turned by 90 degrees, so that the temple stands upright: counter-clockwise for
the views of latitude -82 in ``templeR_ang.txt`` (views 1-31), clockwise for latitude +82 (views
32-47; the original README: those were taken upside-down). ``reconstruct --cameras`` refuses the
files as they are (by the principal point), and the tests turn copies back by that rule; the
temple's bright pixels then lie in the projected bounding box (checked below, against the other
turn).

* the ``*_par.txt`` reader, checked by an independent reprojection: the README's bounding-box
  corners project inside every (turned-back) image, at depths 0.486-0.649 (the README says 0.52-0.62);
* ``reconstruct --cameras templeR_par.txt``: the share of fused points inside the published
  bounding box (>= 95 %);
* ``reconstruct`` by structure from motion: the recovered camera centres match the calibration
  within 1 % of the ring's radius after a similarity alignment.
"""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import pytest
import torch
from kornia.geometry.linalg import inverse_transformation

import mvsgeom
from mvsgeom.io import detect_format, read_middlebury_par_cameras, read_ply, read_scene

ROOT = Path(__file__).resolve().parents[2] / "shared" / "data" / "middlebury-templering"
if not ROOT.is_dir():
    ROOT = Path("/work/shared/data/middlebury-templering")
pytestmark = pytest.mark.skipif(
    not (ROOT / "templeR_par.txt").is_file(), reason="templeRing data not present"
)
BOX = torch.tensor(
    [[-0.023121, -0.038009, -0.091940], [0.078626, 0.121636, -0.017395]], dtype=torch.float64
)
try:
    import pycolmap  # noqa: F401

    HAVE_PYCOLMAP = True
except ImportError:
    HAVE_PYCOLMAP = False


def _corners() -> torch.Tensor:
    return torch.tensor(list(itertools.product(*BOX.T.tolist())), dtype=torch.float64)  # (8, 3)


def _latitudes() -> dict[str, float]:
    rows = [ln.split() for ln in (ROOT / "templeR_ang.txt").read_text().splitlines() if ln.strip()]
    return {r[2]: float(r[0]) for r in rows}


def _turned_back(name: str, *, wrong: bool = False):
    """The photo as calibrated: turned back clockwise (latitude < 0) or counter-clockwise."""
    from PIL import Image

    angle = -90 if _latitudes()[name] < 0 else 90
    return Image.open(ROOT / name).rotate(-angle if wrong else angle, expand=True)


def test_par_reader_projects_the_bounding_box_into_every_image():
    import numpy as np

    cams = read_middlebury_par_cameras(ROOT, dtype=torch.float64)
    assert len(cams.names) == 47 and cams.names[0] == "templeR0001.png"
    X = torch.cat([_corners(), torch.ones(8, 1, dtype=torch.float64)], 1)  # (8, 4)
    for i, (K, T) in enumerate(zip(cams.K, cams.cam_T_world)):
        cam = (T @ X.T)[:3]  # (3, 8) in the camera: K (R X + t)
        z = cam[2]
        uv = (K @ cam)[:2] / z
        assert bool(((z > 0.48) & (z < 0.66)).all()), z  # measured 0.486 .. 0.649 over the 47 views
        assert bool(((uv[0] >= 0) & (uv[0] < 640) & (uv[1] >= 0) & (uv[1] < 480)).all()), uv
        if (
            i % 4 == 0
        ):  # the temple's bright pixels lie in the projected box (turned back; not turned the other way)
            lo, hi = uv.min(1).values.numpy(), uv.max(1).values.numpy()
            share = []
            for wrong in (False, True):
                grey = np.asarray(_turned_back(cams.names[i], wrong=wrong).convert("L"))
                assert grey.shape == (480, 640)
                ys, xs = np.nonzero(grey > 60)
                share.append(((xs >= lo[0]) & (xs <= hi[0]) & (ys >= lo[1]) & (ys <= hi[1])).mean())
            assert share[0] >= 0.99 and share[1] < share[0] - 0.05, (cams.names[i], share)
    assert detect_format(ROOT) == "middlebury_par"
    scene = read_scene(ROOT, views=[0, 5])
    assert scene.size == (640, 480) and scene.names == (
        "templeR0001.png",
        "templeR0006.png",
    )  # the files: portrait


def test_par_reader_names_a_bad_line(tmp_path):
    lines = (ROOT / "templeR_par.txt").read_text().splitlines()
    (tmp_path / "cut_par.txt").write_text("\n".join(["3"] + lines[1:3] + [lines[3][:60]]) + "\n")
    with pytest.raises(ValueError, match=r"cut_par\.txt.*line 4.*expected 21 numbers"):
        read_middlebury_par_cameras(tmp_path)


def _subset_par(folder: Path, views: list[int]) -> Path:
    lines = (ROOT / "templeR_par.txt").read_text().splitlines()
    par = folder / "templeR_par.txt"
    folder.mkdir(parents=True, exist_ok=True)
    par.write_text(f"{len(views)}\n" + "\n".join(lines[1 + v] for v in views) + "\n")
    return par


def inside_box_share(points: torch.Tensor, grow: float = 0.0) -> float:
    """The share of points inside the box, grown by ``grow`` x its diagonal on every side."""
    margin = grow * float((BOX[1] - BOX[0]).norm())
    inside = ((points >= BOX[0] - margin) & (points <= BOX[1] + margin)).all(1)
    return float(inside.double().mean())


def _photos(folder: Path, views: list[int]) -> Path:
    cams = read_middlebury_par_cameras(ROOT)
    folder.mkdir(parents=True, exist_ok=True)
    for v in views:
        _turned_back(cams.names[v]).save(folder / cams.names[v])
    return folder


def test_turned_photos_are_refused_naming_the_photo(tmp_path, capsys):
    from atvsnet.cli import main

    par = _subset_par(tmp_path / "cams", [0, 1, 2])
    assert (
        main(
            [
                "reconstruct",
                str(ROOT),
                "--out",
                str(tmp_path / "out"),
                "--cameras",
                str(par),
                "--depth-range",
                "0.45,0.7",
                "--no-progress",
            ]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert "templeR0001.png is 480x640" in err and "turned by 90 degrees" in err


def _temple_with_cameras(tmp: Path, views: list[int], max_size: int) -> dict:
    """Classical maps, fused with a floor on their photometric (peak-ratio) confidence and 3
    agreeing views. The floor, 0.3 (the best matching cost at most 0.7 of the runner-up more than
    a plane away), masks the background by its matching confidence: on the black backdrop the
    sweep's textureless pixels, and at 320 px the dark cloth the temple stands on, a real surface
    outside the object's box that is matched with low contrast (median 5x5 grey std 0.021 against
    0.077 on the temple, confidence 0.40 against 0.75). Measured (docs/reconstruct.md): inside the
    box 96.4 / 96.0 % at 160 px and 93.5 / 96.3 % at 320 px with a floor of 0.2 / 0.3."""
    from atvsnet.pipelines.reconstruct import reconstruct

    par = _subset_par(tmp / "cams", views)
    out = tmp / "out"
    opts = dict(
        cameras=str(par),
        depth_range="0.45,0.7",
        max_size=max_size,
        num_planes=64,
        scale=1.0,
        conf_threshold=0.3,
        min_consistent=3,
        progress=False,
    )
    s = reconstruct(_photos(tmp / "photos", views), out, **opts)
    pts = torch.as_tensor(read_ply(out / "fused.ply")[0], dtype=torch.float64)
    share, share_2pct = inside_box_share(pts), inside_box_share(pts, 0.02)
    print(
        f"temple --cameras, {len(views)} views at {max_size}: {len(pts)} points, {share:.4f} inside the box, "
        f"{share_2pct:.4f} inside it grown by 2 % of its diagonal, {s['seconds']}"
    )
    return {"share": share, "share_2pct": share_2pct, "points": len(pts), "summary": s}


def test_temple_with_calibrated_cameras_lands_in_the_bounding_box(tmp_path):
    r = _temple_with_cameras(tmp_path, list(range(0, 47, 4)), 160)
    assert r["points"] > 3000 and r["share"] >= 0.95, r


@pytest.mark.slow
def test_temple_with_calibrated_cameras_more_views(tmp_path):
    """At 320 px the dark cloth the temple stands on is matched too: a real surface outside the
    object's box (with a confidence floor of 0.2: 93.5 % inside, the rest dark points 13-24 % of
    the box's diagonal away); the floor of 0.3 leaves 96.3 % inside (measured)."""
    r = _temple_with_cameras(tmp_path, list(range(0, 47, 2)), 320)
    assert r["points"] > 100_000 and r["share"] >= 0.95 and r["share_2pct"] >= 0.97, r


@pytest.mark.slow
@pytest.mark.skipif(not HAVE_PYCOLMAP, reason="structure from motion needs pycolmap")
def test_temple_structure_from_motion_matches_the_calibration(tmp_path):
    from atvsnet.pipelines.sfm import photo_cameras

    views = list(range(0, 47, 2))
    cal = read_middlebury_par_cameras(ROOT, dtype=torch.float64)
    cams = photo_cameras(_photos(tmp_path / "photos", views), tmp_path / "sfm", progress=False)
    centres = inverse_transformation(cal.cam_T_world)[:, :3, 3]
    radius = float((centres - centres.mean(0)).norm(dim=1).mean())  # the ring of all 47 views
    idx = [cal.names.index(n) for n in cams.names]
    c_rec = inverse_transformation(cams.cam_T_world.double())[:, :3, 3]
    sim = mvsgeom.similarity_align(c_rec, centres[idx])
    err = (sim.apply(c_rec) - centres[idx]).norm(dim=1)
    report = json.loads((tmp_path / "sfm" / "sfm.json").read_text())["report"]["cameras"]
    print(
        f"temple SfM: {len(cams.names)}/{len(views)} registered, centre error max {float(err.max()) / radius:.4%} "
        f"mean {float(err.mean()) / radius:.4%} of the ring radius {radius:.4f}; focal {report[0]['fx']:.1f} "
        f"(calibration 1520.4 / 1525.9)"
    )
    assert len(cams.names) >= 0.9 * len(views)
    assert float(err.max()) <= 0.01 * radius
