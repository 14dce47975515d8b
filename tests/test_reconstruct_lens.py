"""Structure from motion on photos with a known lens: rendered by the project's renderer, resampled
into a camera with a known focal length (fx = fy, principal point at the centre) and radial
distortion k1 = -0.1 (COLMAP's SIMPLE_RADIAL: a normalised point x_u appears at
x_u (1 + k1 |x_u|^2)), written as JPEGs with or without EXIF focal tags.

Known answers: the focal length SfM recovers is within 1 % of the one the photos were made with,
fx = fy, and the fused cloud (brought into the renderer's frame by the similarity of the camera
centres) has accuracy >= 0.9 and completeness >= 0.5 at 1 % of the extent against the renderer's
exact surface points seen in the distorted photos.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from kornia.geometry.linalg import inverse_transformation

import mvsgeom
import atvsnet.pipelines.sfm
import mvsgeom.io
from atvsnet.pipelines.reconstruct import reconstruct
from mvsgeom.synthetic import TextureBank, synthetic_scene
from atvsnet.pipelines.sample import SAMPLE_OPTIONS

try:
    import pycolmap  # noqa: F401

    HAVE_PYCOLMAP = True
except ImportError:
    HAVE_PYCOLMAP = False
pytestmark = [
    pytest.mark.skipif(not HAVE_PYCOLMAP, reason="structure from motion needs pycolmap"),
    pytest.mark.skipif(not TextureBank().available, reason="photo textures need scikit-image"),
]

K1 = -0.1
MARGIN = (
    1.3  # the render is this much larger than the photo, so the barrel's corners stay inside it
)
SENSOR_FOCAL_MM = 4.0


def _undistort_normalised(
    xd: torch.Tensor, yd: torch.Tensor, k1: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """x_u with x_u (1 + k1 r_u^2) = x_d, by fixed-point iteration (|k1| r^2 < 0.2 here)."""
    xu, yu = xd.clone(), yd.clone()
    for _ in range(50):
        s = 1 + k1 * (xu**2 + yu**2)
        xu, yu = xd / s, yd / s
    return xu, yu


def _exif(focal_px: float):
    from PIL import Image

    exif = Image.Exif()
    exif[0x010F], exif[0x0110] = "mvsgeom", "renderer"
    # FocalLength in mm, FocalPlaneXResolution in pixels per cm (unit 3): f_px = f_mm * px_per_mm
    exif.get_ifd(0x8769).update(
        {0x920A: SENSOR_FOCAL_MM, 0xA20E: focal_px / SENSOR_FOCAL_MM * 10.0, 0xA210: 3}
    )
    return exif


def distorted_sample(
    root: Path,
    *,
    seed: int,
    height: int,
    width: int,
    views: int = 12,
    k1: float = K1,
    exif: bool = True,
) -> dict:
    """Write ``root/photos/view_NNN.jpg``; return the truth: focal, cameras, exact surface points."""
    from PIL import Image

    big = synthetic_scene(
        seed,
        views=views,
        height=round(height * MARGIN),
        width=round(width * MARGIN),
        dtype=torch.float64,
        **SAMPLE_OPTIONS,
    )
    f = float(big.K[0, 0, 0])  # the photo camera: fx = fy = f, principal point at the centre
    cx, cy = (width - 1) / 2, (height - 1) / 2
    v, u = torch.meshgrid(
        torch.arange(height, dtype=torch.float64),
        torch.arange(width, dtype=torch.float64),
        indexing="ij",
    )
    xu, yu = _undistort_normalised((u - cx) / f, (v - cy) / f, k1)
    (root / "photos").mkdir(parents=True, exist_ok=True)
    points = []
    for i in range(views):
        Kb = big.K[i]
        U, V = (
            Kb[0, 0] * xu + Kb[0, 2],
            Kb[1, 1] * yu + Kb[1, 2],
        )  # where the photo's pixels are in the render
        H, W = big.size
        grid = torch.stack([2 * (U + 0.5) / W - 1, 2 * (V + 0.5) / H - 1], -1)[None]
        img = F.grid_sample(big.images[i : i + 1], grid, mode="bilinear", align_corners=False)[0]
        rgb = (img.permute(1, 2, 0).clamp(0, 1).numpy() * 255).round().astype(np.uint8)
        kw = {"exif": _exif(f)} if exif else {}
        Image.fromarray(rgb).save(root / "photos" / f"view_{i:03d}.jpg", quality=95, **kw)
        # the exact surface points this photo sees: render pixels whose distorted projection is inside it
        gv, gu = torch.meshgrid(
            torch.arange(H, dtype=torch.float64),
            torch.arange(W, dtype=torch.float64),
            indexing="ij",
        )
        x, y = (gu - Kb[0, 2]) / Kb[0, 0], (gv - Kb[1, 2]) / Kb[1, 1]
        s = 1 + k1 * (x**2 + y**2)
        pu, pv = f * x * s + cx, f * y * s + cy
        seen = (
            (pu >= -0.5)
            & (pu <= width - 0.5)
            & (pv >= -0.5)
            & (pv <= height - 0.5)
            & (big.depth[i, 0] > 0)
        )
        z = big.depth[i, 0][seen]
        cam = torch.stack([x[seen] * z, y[seen] * z, z, torch.ones_like(z)], -1)
        points.append((inverse_transformation(big.cam_T_world[i]) @ cam.T).T[:, :3])
    gt = torch.cat(points)
    return {
        "focal": f,
        "cam_T_world": big.cam_T_world,
        "gt": gt,
        "extent": float((gt.max(0).values - gt.min(0).values).norm()),
    }


def _centres(T: torch.Tensor) -> torch.Tensor:
    return inverse_transformation(T.double())[:, :3, 3]


def score(out: Path, truth: dict) -> dict:
    """Focal error, fx - fy, camera-centre error and accuracy / completeness at 1 % of the extent."""
    summary = json.loads((out / "reconstruct.json").read_text())
    cams = summary["cameras"]["cameras"]
    fx, fy = cams[0]["fx"], cams[0]["fy"]
    rec = mvsgeom.io.read_mvsnet_cameras(out / "scene", dtype=torch.float64)
    names = json.loads((out / "scene" / "names.json").read_text())
    idx = [int(Path(names[n]).stem.split("_")[1]) for n in rec.names]
    c_rec, c_gt = _centres(rec.cam_T_world), _centres(truth["cam_T_world"][idx])
    sim = mvsgeom.similarity_align(c_rec, c_gt)
    pts = sim.apply(torch.as_tensor(mvsgeom.io.read_ply(out / "fused.ply")[0], dtype=torch.float64))
    tau = 0.01 * truth["extent"]
    m = mvsgeom.pointcloud_metrics(pts, truth["gt"], (tau,))[tau]
    return {
        "focal_error": abs(fx / truth["focal"] - 1),
        "fx": fx,
        "fy": fy,
        "focal": truth["focal"],
        "k1": cams[0]["params"][3] if cams[0]["model"] == "SIMPLE_RADIAL" else None,
        "registered": summary["registered"],
        "cameras": len(cams),
        "centre_error": float((sim.apply(c_rec) - c_gt).norm(dim=1).max()) / truth["extent"],
        "accuracy": m["accuracy"],
        "completeness": m["completeness"],
        "seconds": summary["seconds"],
    }


def _case(
    tmp: Path, *, seed: int, size: tuple[int, int], exif: bool, known_focal: bool = False, **options
) -> dict:
    """Render, reconstruct (``known_focal``: ``--intrinsics`` the true focal in pixels), score."""
    truth = distorted_sample(tmp / "sample", seed=seed, height=size[0], width=size[1], exif=exif)
    if known_focal:
        options["intrinsics"] = f"{truth['focal']:.9f}"
    out = tmp / "out"
    opts = {"progress": False, "num_planes": 48, "scale": 1.0, **options}
    reconstruct(tmp / "sample" / "photos", out, **opts)
    m = score(out, truth)
    m["held"] = json.loads((out / "reconstruct.json").read_text())["cameras"]["cameras"][0][
        "intrinsics"
    ]
    print(
        f"seed {seed} {size[0]}x{size[1]} exif={exif} known_focal={known_focal}: {m}"
    )  # pytest -rP shows it
    return m


def _check(m: dict) -> None:
    assert m["registered"] == 12 and m["cameras"] == 1, m  # one physical camera: one COLMAP camera
    assert m["focal_error"] <= 0.01, m
    assert m["fx"] == m["fy"], m
    assert m["accuracy"] >= 0.9 and m["completeness"] >= 0.5, m


def test_distorted_photos_with_exif_focal_one_scene(tmp_path):
    """The default-suite variant: one seed, one size, 32 planes (the slow cases: 48; the focal comes
    from structure from motion, and at 32 planes the cloud still has accuracy 0.994, completeness
    0.69)."""
    _check(_case(tmp_path, seed=3, size=(240, 320), exif=True, num_planes=32))


# Seed 5 at 240x320 with a focal prior had camera rotations scattered by 0.11 degrees and accuracy 0.59, and
# seed 8 with --intrinsics F found k1 -0.1108, while SfM ran on the 320-px photos themselves; on copies
# enlarged to >= 640 px (sfm.SFM_MIN_SIDE) every case passes (docs/reconstruct.md)
_CASES = [
    (seed, size, exif)
    for seed in (3, 5, 8)
    for size in ((240, 320), (360, 480))
    for exif in (True, False)
]


@pytest.mark.slow
@pytest.mark.parametrize(("seed", "size", "exif"), _CASES)
def test_distorted_photos_recover_focal_and_cloud(tmp_path, seed, size, exif):
    _check(_case(tmp_path, seed=seed, size=size, exif=exif))


@pytest.mark.slow
@pytest.mark.parametrize(
    "seed",
    [3, 5, 8],
)
def test_distorted_photos_with_known_focal_held_fixed(tmp_path, seed):
    """``--intrinsics F``: the focal given in pixels is held fixed (and reported so); k1 is still estimated."""
    m = _case(tmp_path, seed=seed, size=(240, 320), exif=False, known_focal=True)
    assert m["held"] == "held fixed" and math.isclose(m["fx"], m["focal"], rel_tol=1e-6), m
    assert abs(m["k1"] - K1) < 0.01, m
    _check(m)


def test_one_camera_per_physical_camera_and_exif_priors(tmp_path):
    """Half the photos from another camera model (EXIF make/model): two COLMAP cameras, each with
    the EXIF focal as its prior, and both recover the focal."""
    from PIL import Image

    truth = distorted_sample(tmp_path, seed=5, height=240, width=320)
    for p in sorted((tmp_path / "photos").iterdir())[::2]:
        im = Image.open(p)
        exif = im.getexif()
        exif[0x0110] = "other"
        im.save(p, quality=95, exif=exif)
    atvsnet.pipelines.sfm.sfm_cameras(tmp_path / "photos", tmp_path / "sfm", progress=False)
    cams = json.loads((tmp_path / "sfm" / "sfm.json").read_text())["report"]["cameras"]
    assert sorted(c["model_name"] for c in cams) == ["other", "renderer"] and [
        c["photos"] for c in cams
    ] == [6, 6]
    for c in cams:
        assert (
            c["focal_from"] == "FocalLength+FocalPlaneXResolution" and c["intrinsics"] == "refined"
        )
        assert math.isclose(c["focal_prior"], truth["focal"], rel_tol=1e-6)
        assert abs(c["fx"] / truth["focal"] - 1) <= 0.01, (c, truth["focal"])


def test_exif_35mm_equivalent_focal(tmp_path):
    from PIL import Image

    from mvsgeom.io.photos import exif_camera

    exif = Image.Exif()
    exif.get_ifd(0x8769)[0xA405] = 28  # 28 mm equivalent: f = 28 / 43.27 x the diagonal
    Image.new("RGB", (400, 300)).save(tmp_path / "a.jpg", exif=exif)
    c = exif_camera(tmp_path / "a.jpg")
    assert c["focal_from"] == "FocalLengthIn35mmFilm"
    assert math.isclose(c["focal_px"], 28 / math.hypot(36, 24) * 500, rel_tol=1e-9)
    Image.new("RGB", (400, 300)).save(tmp_path / "b.jpg")
    assert exif_camera(tmp_path / "b.jpg")["focal_px"] is None
