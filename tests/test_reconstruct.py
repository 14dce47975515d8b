"""atvsnet reconstruct: plain photos of a rendered scene -> cameras -> dense cloud, scored against
the renderer's exact geometry; --cameras from an MVSNet scene and a COLMAP model; resume; sample.

The acceptance test (issue: photos to a dense point cloud on a CPU): 12 photo-textured views at
180x240 as plain JPEGs, no cameras. Structure from motion must register >= 90 % of them, the
camera centres must match the renderer's after a similarity alignment (Umeyama) within 1 % of
the scene's extent (the diagonal of the bounding box of the exact surface points), and the fused
cloud, brought into the renderer's frame by the same similarity, must have accuracy >= 0.9 and
completeness >= 0.5 at 1 % of the extent (mvsgeom.pointcloud_metrics).
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import pytest
import torch
from kornia.geometry.linalg import inverse_transformation

import mvsgeom
import atvsnet.pipelines.sfm
import mvsgeom.io
from atvsnet.cli import main
from mvsgeom.io import read_mvsnet_cameras
from mvsgeom.synthetic import TextureBank

needs_textures = pytest.mark.skipif(
    not TextureBank().available,
    reason="photo textures need scikit-image (pip install mvsgeom-atvsnet[data])",
)
try:
    import pycolmap  # noqa: F401

    HAVE_PYCOLMAP = True
except ImportError:
    HAVE_PYCOLMAP = False
needs_pycolmap = pytest.mark.skipif(
    not HAVE_PYCOLMAP,
    reason="structure from motion needs pycolmap (pip install mvsgeom-atvsnet[sfm])",
)

VIEWS, H, W = 12, 180, 240
FAST = ["--num-planes", "64", "--scale", "1.0", "--no-progress"]


def _centres(cam_T_world: torch.Tensor) -> torch.Tensor:
    return inverse_transformation(cam_T_world.double())[:, :3, 3]


@pytest.fixture(scope="module")
def sample(tmp_path_factory):
    if not TextureBank().available:
        pytest.skip("photo textures need scikit-image (pip install mvsgeom-atvsnet[data])")
    root = tmp_path_factory.mktemp("sample")
    assert main(["sample", "--out", str(root), "--views", str(VIEWS), "--size", f"{H}x{W}"]) == 0
    gt, _ = mvsgeom.io.read_ply(root / "gt_points.ply")
    gt = torch.as_tensor(gt, dtype=torch.float64)
    extent = float((gt.max(0).values - gt.min(0).values).norm())
    return root, gt, extent


@pytest.fixture(scope="module")
def sfm_run(sample):
    if not HAVE_PYCOLMAP:
        pytest.skip("structure from motion needs pycolmap (pip install mvsgeom-atvsnet[sfm])")
    root, _, _ = sample
    out = root / "recon"
    assert main(["reconstruct", str(root / "photos"), "--out", str(out), *FAST]) == 0
    return out


def _registered_centres(sample, out):
    """(reconstructed, renderer's) camera centres of the registered views, matched by photo name."""
    root, _, _ = sample
    rec = read_mvsnet_cameras(out / "scene", dtype=torch.float64)
    names = json.loads((out / "scene" / "names.json").read_text())
    gt_cams = read_mvsnet_cameras(root / "scene", dtype=torch.float64)
    idx = [int(Path(names[n]).stem.split("_")[1]) for n in rec.names]  # view_003.jpg -> 3
    return _centres(rec.cam_T_world), _centres(gt_cams.cam_T_world[idx])


@needs_pycolmap
@needs_textures
def test_photos_to_dense_cloud_acceptance(sample, sfm_run):
    root, gt, extent = sample
    summary = json.loads((sfm_run / "reconstruct.json").read_text())
    assert summary["photos"] == VIEWS
    assert summary["registered"] >= 0.9 * VIEWS
    c_rec, c_gt = _registered_centres(sample, sfm_run)
    sim = mvsgeom.similarity_align(c_rec, c_gt)
    err = (sim.apply(c_rec) - c_gt).norm(dim=1)
    assert float(err.max()) <= 0.01 * extent, (float(err.max()), extent)
    pts, _ = mvsgeom.io.read_ply(sfm_run / "fused.ply")
    pts = sim.apply(torch.as_tensor(pts, dtype=torch.float64))
    tau = 0.01 * extent
    m = mvsgeom.pointcloud_metrics(pts, gt, (tau,))[tau]
    print(
        f"registered {summary['registered']}/{VIEWS}, centre error {float(err.max()) / extent:.4%} of the extent, "
        f"accuracy {m['accuracy']:.3f}, completeness {m['completeness']:.3f} at 1 %"
    )  # pytest -rP shows it
    assert m["accuracy"] >= 0.9 and m["completeness"] >= 0.5, m
    # the outputs the other subcommands take
    assert (sfm_run / "preview.png").is_file() and (sfm_run / "scene" / "pair.txt").is_file()
    assert len(list((sfm_run / "depth").glob("*.pfm"))) == summary["registered"]


@needs_pycolmap
@needs_textures
def test_structure_from_motion_is_deterministic(small, tmp_path):
    """Same photos, default seed and one thread: a second run writes a byte-identical model (on
    the 6 photos of ``small``, every one registered)."""
    for run in ("first", "second"):
        atvsnet.pipelines.sfm.sfm_cameras(small / "photos", tmp_path / run, progress=False)
    import pycolmap

    assert len(pycolmap.Reconstruction(tmp_path / "first" / "best").images) == 6
    for f in ("cameras.bin", "images.bin", "points3D.bin"):
        assert (tmp_path / "first" / "best" / f).read_bytes() == (
            tmp_path / "second" / "best" / f
        ).read_bytes(), f
    with pytest.raises(ValueError, match="num_threads"):
        atvsnet.pipelines.sfm.sfm_cameras(small / "photos", tmp_path / "other", num_threads=0)


@needs_pycolmap
@needs_textures
def test_rerun_resumes_and_recomputes_only_what_is_missing(sample, sfm_run):
    (sfm_run / "depth" / "00000003.pfm").unlink()
    assert main(["reconstruct", str(sample[0] / "photos"), "--out", str(sfm_run), *FAST]) == 0
    s = json.loads((sfm_run / "reconstruct.json").read_text())
    assert s["depth_maps"]["computed"] == 1 and s["depth_maps"]["skipped"] == s["registered"] - 1


@needs_pycolmap
@needs_textures
def test_cameras_from_an_existing_colmap_text_model(sample, sfm_run, tmp_path):
    import pycolmap

    text = tmp_path / "model_txt"
    text.mkdir()
    pycolmap.Reconstruction(sfm_run / "sfm" / "best").write_text(text)
    assert (text / "cameras.txt").is_file()
    out = tmp_path / "out"
    assert (
        main(
            [
                "reconstruct",
                str(sample[0] / "photos"),
                "--out",
                str(out),
                "--cameras",
                str(text),
                "--max-size",
                "120",
                "--num-planes",
                "16",
                "--no-progress",
            ]
        )
        == 0
    )
    a = read_mvsnet_cameras(out / "scene", dtype=torch.float64)
    b = read_mvsnet_cameras(sfm_run / "scene", dtype=torch.float64)
    torch.testing.assert_close(a.cam_T_world, b.cam_T_world, atol=1e-5, rtol=0)
    from PIL import (
        Image,
    )  # at --max-size 120 the undistorted photos (about 240 x 180) come to about half the size

    (wa, ha), (wb, hb) = (
        Image.open(d / "scene" / "images" / "00000000.png").size for d in (out, sfm_run)
    )
    assert max(wa, ha) == 120 and abs(wa / wb - 0.5) < 0.02
    torch.testing.assert_close(
        a.K, mvsgeom.scale_intrinsics(b.K, wa / wb, ha / hb), atol=1e-3, rtol=0
    )  # area rule


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    if not TextureBank().available:
        pytest.skip("photo textures need scikit-image (pip install mvsgeom-atvsnet[data])")
    root = tmp_path_factory.mktemp("small")
    assert main(["sample", "--out", str(root), "--views", "6", "--size", "120x160"]) == 0
    return root


@needs_textures
def test_method_atvsnet_writes_maps_in_the_scene_range(small, tmp_path):
    out = tmp_path / "out"
    assert (
        main(
            [
                "reconstruct",
                str(small / "scene" / "images"),
                "--out",
                str(out),
                "--cameras",
                str(small / "scene"),
                "--method",
                "atvsnet",
                "--checkpoint",
                "tiny-synthetic",
                "--num-planes",
                "16",
                "--no-progress",
            ]
        )
        == 0
    )
    cams = read_mvsnet_cameras(out / "scene", dtype=torch.float64)
    from mvsgeom.io import read_pfm

    for i, n in enumerate(cams.names):
        d = read_pfm(out / "depth" / f"{n}.pfm")
        assert d.shape == (120, 160)
        lo, hi = 1 / float(cams.disparity_range[i, 1]), 1 / float(cams.disparity_range[i, 0])
        assert (
            (d > 0).mean() > 0.9 and d[d > 0].min() >= lo * 0.999 and d[d > 0].max() <= hi * 1.001
        )
    assert json.loads((out / "reconstruct.json").read_text())["method"] == "atvsnet"


@needs_textures
def test_cameras_from_an_mvsnet_scene_give_a_cloud_in_the_world_frame(small, tmp_path):
    """Exact cameras (no pycolmap needed): the cloud lands on the renderer's surfaces unaligned."""
    root = small
    gt = torch.as_tensor(mvsgeom.io.read_ply(root / "gt_points.ply")[0], dtype=torch.float64)
    tau = 0.01 * float((gt.max(0).values - gt.min(0).values).norm())
    out = tmp_path / "out"
    assert (
        main(
            [
                "reconstruct",
                str(root / "scene" / "images"),
                "--out",
                str(out),
                "--cameras",
                str(root / "scene"),
                *FAST,
            ]
        )
        == 0
    )
    pts = torch.as_tensor(mvsgeom.io.read_ply(out / "fused.ply")[0], dtype=torch.float64)
    m = mvsgeom.pointcloud_metrics(pts, gt, (tau,))[tau]
    assert m["accuracy"] >= 0.9 and m["completeness"] >= 0.4, (
        m
    )  # 6 views: parts are seen by one view only
    torch.testing.assert_close(
        read_mvsnet_cameras(out / "scene", dtype=torch.float64).cam_T_world,
        read_mvsnet_cameras(root / "scene", dtype=torch.float64).cam_T_world,
        atol=1e-6,
        rtol=0,
    )


@needs_textures
def test_torchrun_ranks_split_the_reference_views(small, tmp_path, monkeypatch):
    """WORLD_SIZE=2 without a process group (two sequential calls, rank 1 then rank 0): rank r
    computes views r, r + 2, ...; rank 0 fuses; every map is written once and none twice."""
    from atvsnet.pipelines.reconstruct import reconstruct

    out = tmp_path / "out"
    opts = dict(cameras=str(small / "scene"), num_planes=16, max_size=80, progress=False)
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("RANK", "1")
    s1 = reconstruct(small / "scene" / "images", out, **opts)
    ids = list(read_mvsnet_cameras(out / "scene").names)
    assert len(ids) == 6 and sorted(p.stem for p in (out / "depth").glob("*.pfm")) == ids[1::2]
    assert (
        s1["depth_maps"]["computed"] == 3 and "fused" not in s1 and not (out / "fused.ply").exists()
    )
    stamps = {p.name: p.stat().st_mtime_ns for p in (out / "depth").glob("*.pfm")}
    monkeypatch.setenv("RANK", "0")
    s0 = reconstruct(small / "scene" / "images", out, **opts)
    assert s0["depth_maps"]["computed"] == 3 and s0["depth_maps"]["skipped"] == 0
    assert sorted(p.stem for p in (out / "depth").glob("*.pfm")) == ids
    assert sorted(p.stem for p in (out / "confidence").glob("*.pfm")) == ids
    assert {
        n: (out / "depth" / n).stat().st_mtime_ns for n in stamps
    } == stamps  # rank 1's maps kept
    assert s0["fused"]["points"] > 0 and (out / "fused.ply").is_file()


def test_missing_pycolmap_names_the_extra(tmp_path, monkeypatch):
    photos = tmp_path / "photos"
    photos.mkdir()
    from PIL import Image

    for i in range(2):
        Image.new("RGB", (32, 24)).save(photos / f"{i}.jpg")
    monkeypatch.setitem(sys.modules, "pycolmap", None)
    with pytest.raises(ImportError, match=r"mvsgeom-atvsnet\[sfm\]"):
        from atvsnet.pipelines.reconstruct import reconstruct

        reconstruct(photos, tmp_path / "out")


def test_bad_input_is_reported_before_any_work(tmp_path, capsys):
    assert main(["reconstruct", str(tmp_path / "nope"), "--out", str(tmp_path / "o")]) == 2
    assert "PHOTOS" in capsys.readouterr().err
    assert (
        main(["reconstruct", str(tmp_path), "--out", str(tmp_path / "o"), "--num-sources", "0"])
        == 2
    )
    assert "--num-sources" in capsys.readouterr().err
    assert main(["sample", "--out", str(tmp_path / "s"), "--size", "big"]) == 2
    assert "--size" in capsys.readouterr().err and not (tmp_path / "s").exists()


def test_cli_defaults_are_the_options_defaults():
    from atvsnet.cli import build_parser
    from atvsnet.pipelines.reconstruct import ReconstructOptions

    args = vars(build_parser().parse_args(["reconstruct", "photos", "--out", "out"]))
    d = {
        f.name: f.default
        for f in dataclasses.fields(ReconstructOptions)
        if f.name not in ("photos", "out")
    }
    assert {k: args[k] for k in d} == d


@needs_textures
def test_adapt_fine_tunes_on_the_whole_scene_before_the_depth_maps(small, tmp_path, monkeypatch):
    """``--adapt STEPS`` adapts once on every view of the scene, and the maps come from the adapted copy."""
    import atvsnet.pipelines.adapt
    from mvsgeom.io import read_pfm

    seen = []
    original = atvsnet.pipelines.adapt.adapt_scene

    def spy(model, scene, **kw):
        seen.append((scene.num_views, kw["steps"]))
        return original(model, scene, **kw)

    monkeypatch.setattr(atvsnet.pipelines.adapt, "adapt_scene", spy)
    args = [
        "--cameras",
        str(small / "scene"),
        "--method",
        "atvsnet",
        "--checkpoint",
        "tiny-synthetic",
        "--num-planes",
        "16",
        "--max-size",
        "80",
        "--no-progress",
    ]  # at a quarter of the scene's pixels: what is checked does not depend on the size
    plain, adapted = tmp_path / "plain", tmp_path / "adapted"
    assert main(["reconstruct", str(small / "scene" / "images"), "--out", str(plain), *args]) == 0
    assert seen == []
    assert (
        main(
            [
                "reconstruct",
                str(small / "scene" / "images"),
                "--out",
                str(adapted),
                *args,
                "--adapt",
                "2",
            ]
        )
        == 0
    )
    views = len(read_mvsnet_cameras(small / "scene").names)
    assert seen == [(views, 2)]
    name = read_mvsnet_cameras(small / "scene").names[0]
    assert not (
        read_pfm(plain / "depth" / f"{name}.pfm") == read_pfm(adapted / "depth" / f"{name}.pfm")
    ).all()
    assert (
        main(
            [
                "reconstruct",
                str(small / "scene" / "images"),
                "--out",
                str(tmp_path / "c"),
                "--cameras",
                str(small / "scene"),
                "--adapt",
                "2",
                "--no-progress",
            ]
        )
        == 2
    )  # classical: refused
