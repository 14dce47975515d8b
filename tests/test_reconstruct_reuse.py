"""atvsnet reconstruct: maps that know how they were made (no stale reuse across methods, scenes or
PHOTOS = DIR), bad files named before structure from motion, clear errors on bad camera files,
quiet by default, leftovers of a killed run removed, and the network's plane rule checked first."""

from __future__ import annotations

import json
import shutil
import struct
import zlib
from pathlib import Path

import pytest
import torch

import atvsnet.pipelines.sfm
import mvsgeom.io
from atvsnet.cli import main
from atvsnet.pipelines.predictions import fuse_predictions
from mvsgeom.io import read_mvsnet, read_mvsnet_cameras, read_pfm
from atvsnet.pipelines.predictions import prediction_record
from atvsnet.pipelines.sample import write_sample
from mvsgeom.synthetic import TextureBank

try:
    import pycolmap

    HAVE_PYCOLMAP = True
except ImportError:
    HAVE_PYCOLMAP = False
needs_pycolmap = pytest.mark.skipif(
    not HAVE_PYCOLMAP, reason="structure from motion needs pycolmap"
)
needs_textures = pytest.mark.skipif(
    not TextureBank().available, reason="photo textures need scikit-image"
)
TINY = ["--max-size", "80", "--num-planes", "8", "--no-progress"]
SFM_VIEWS = 6


@pytest.fixture(scope="module")
def two_scenes(tmp_path_factory):
    if not TextureBank().available:
        pytest.skip("photo textures need scikit-image")
    root = tmp_path_factory.mktemp("scenes")
    write_sample(root / "a", seed=3, views=6, height=96, width=128)
    write_sample(root / "b", seed=4, views=5, height=96, width=128)
    return root / "a", root / "b"


@pytest.fixture(scope="module")
def sfm_photos(tmp_path_factory):
    if not TextureBank().available:
        pytest.skip("photo textures need scikit-image")
    root = tmp_path_factory.mktemp("sfm")  # 6 views each: structure from motion registers all
    write_sample(root / "a", seed=3, views=SFM_VIEWS, height=120, width=160)
    write_sample(root / "b", seed=4, views=SFM_VIEWS, height=120, width=160)
    return root / "a", root / "b"


def _run(photos, out, *args) -> dict:
    assert main(["reconstruct", str(photos), "--out", str(out), *args]) == 0
    return json.loads((Path(out) / "reconstruct.json").read_text())


# -- maps that know how they were made -------------------------------------------------------------


def test_other_method_into_the_same_out_recomputes_every_map(two_scenes, tmp_path):
    a, _ = two_scenes
    out = tmp_path / "out"
    cams = ["--cameras", str(a / "scene")]
    first = _run(a / "scene" / "images", out, *cams, *TINY)
    classical = {
        n: read_pfm(out / "depth" / f"{n}.pfm") for n in read_mvsnet_cameras(out / "scene").names
    }
    s = _run(
        a / "scene" / "images",
        out,
        *cams,
        *TINY[:2],
        "--num-planes",
        "16",
        "--no-progress",
        "--method",
        "atvsnet",
        "--checkpoint",
        "tiny-synthetic",
    )
    d = s["depth_maps"]
    assert (
        first["depth_maps"]["computed"] == 6
        and d["computed"] == 6
        and d["replaced"] == 6
        and d["skipped"] == 0
    )
    for n, old in classical.items():
        assert prediction_record(out, n)["method"] == "atvsnet"
        assert not (read_pfm(out / "depth" / f"{n}.pfm") == old).all()
    assert s["method"] == "atvsnet" and s["fused"]["thresholds"]["conf_threshold"] > 0
    # a rerun with the same settings keeps every map
    again = _run(
        a / "scene" / "images",
        out,
        *cams,
        *TINY[:2],
        "--num-planes",
        "16",
        "--no-progress",
        "--method",
        "atvsnet",
        "--checkpoint",
        "tiny-synthetic",
    )
    assert again["depth_maps"]["computed"] == 0 and again["depth_maps"]["skipped"] == 6


def test_a_setting_change_recomputes_and_fusion_refuses_mixed_maps(two_scenes, tmp_path):
    a, _ = two_scenes
    out = tmp_path / "out"
    cams = ["--cameras", str(a / "scene")]
    _run(a / "scene" / "images", out, *cams, *TINY)
    s = _run(a / "scene" / "images", out, *cams, *TINY, "--scale", "1.0")
    assert s["depth_maps"]["computed"] == 6 and s["depth_maps"]["replaced"] == 6
    names = read_mvsnet_cameras(out / "scene").names
    record = prediction_record(out, names[0])
    other = dict(record, scale=0.25)  # one map made otherwise: fusion names it and fuses nothing
    (out / "depth" / f"{names[2]}.json").write_text(json.dumps(other))
    scene = read_mvsnet(out / "scene", load_depth=False)
    with pytest.raises(ValueError, match=rf"{names[2]}\.pfm: made differently.*scale 0\.25"):
        fuse_predictions(scene, out, tmp_path / "mixed.ply", record=record)
    assert not (tmp_path / "mixed.ply").exists()


def test_a_different_scene_into_the_same_out_is_rebuilt(two_scenes, tmp_path):
    a, b = two_scenes
    out = tmp_path / "out"
    _run(a / "scene" / "images", out, "--cameras", str(a / "scene"), *TINY)
    ply_a = (out / "fused.ply").read_bytes()
    s = _run(b / "scene" / "images", out, "--cameras", str(b / "scene"), *TINY)
    assert (
        s["registered"] == 5
        and s["depth_maps"]["computed"] == 5
        and s["depth_maps"]["skipped"] == 0
    )
    got = read_mvsnet_cameras(out / "scene", dtype=torch.float64)
    want = read_mvsnet_cameras(b / "scene", dtype=torch.float64)
    torch.testing.assert_close(got.cam_T_world, want.cam_T_world, atol=1e-6, rtol=0)
    assert (out / "fused.ply").read_bytes() != ply_a


@needs_pycolmap
def test_same_names_other_photos_redo_structure_from_motion(sfm_photos, tmp_path):
    """Scene B's photos have scene A's names: the record of the photos' content, not their names, decides."""
    a, b = sfm_photos
    photos, out = tmp_path / "photos", tmp_path / "out"
    shutil.copytree(a / "photos", photos)
    sa = _run(photos, out, *TINY)
    cams_a = read_mvsnet_cameras(out / "scene", dtype=torch.float64)
    shutil.rmtree(photos)
    shutil.copytree(b / "photos", photos)
    sb = _run(photos, out, *TINY)
    cams_b = read_mvsnet_cameras(out / "scene", dtype=torch.float64)
    assert sa["registered"] >= SFM_VIEWS - 1 and sb["registered"] >= SFM_VIEWS - 1
    assert sb["depth_maps"]["computed"] == sb["registered"] and sb["depth_maps"]["skipped"] == 0
    assert not torch.allclose(cams_a.K[0], cams_b.K[0]) or not torch.allclose(
        cams_a.cam_T_world, cams_b.cam_T_world
    )
    record = json.loads((out / "sfm" / "sfm.json").read_text())["inputs"]["photos"]
    assert record == {n: mvsgeom.io.photos.file_digest(photos / n) for n in sorted(record)}


@needs_pycolmap
def test_photos_folder_as_out_twice_counts_only_the_photos_and_is_quiet(
    sfm_photos, tmp_path, capfd
):
    a, _ = sfm_photos
    p = tmp_path / "p"
    shutil.copytree(a / "photos", p)
    capfd.readouterr()
    assert (
        main(["reconstruct", str(p), "--out", str(p), "--max-size", "80", "--num-planes", "8"]) == 0
    )  # progress on
    err = capfd.readouterr().err
    assert len(err.splitlines()) < 30, err
    log = (p / "sfm" / "colmap.log").read_text()
    assert (
        "feature_extraction" in log and len(log.splitlines()) > 30
    )  # COLMAP's lines went to the log
    s = _run(p, p, *TINY)
    assert s["photos"] == SFM_VIEWS and s["skipped_files"] == {} and (p / "preview.png").is_file()
    assert s["depth_maps"]["computed"] == 0 and s["depth_maps"]["skipped"] == s["registered"]
    assert "preview.png" not in json.loads((p / "sfm" / "sfm.json").read_text())["report"]["tried"]


@needs_pycolmap
def test_verbose_prints_colmaps_log(sfm_photos, tmp_path, capfd):
    a, _ = sfm_photos
    capfd.readouterr()
    _run(a / "photos", tmp_path / "out", *TINY, "--verbose")
    captured = capfd.readouterr()
    assert "feature_extraction" in captured.err + captured.out


# -- bad files named before structure from motion --------------------------------------------------


def _png_header(width: int, height: int) -> bytes:
    """A PNG whose IHDR declares width x height (with one tiny IDAT): COLMAP aborts on it."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (
            struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
        )

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", ihdr)
        + chunk(b"IDAT", zlib.compress(b"\0" * 16))
        + chunk(b"IEND", b"")
    )


def _bad_files(folder: Path, good: Path) -> dict[str, str]:
    (folder / "notes.jpg").write_text("a text file named .jpg\n")
    data = good.read_bytes()
    (folder / "cut.png").write_bytes(data[: len(data) // 2])
    (folder / "huge.png").write_bytes(_png_header(30000, 30000))
    return {"notes.jpg": "not an image", "cut.png": "truncated", "huge.png": "30000x30000"}


def test_bad_files_are_named_before_structure_from_motion(
    two_scenes, tmp_path, monkeypatch, capsys
):
    a, _ = two_scenes
    photos = tmp_path / "photos"
    shutil.copytree(a / "photos", photos)
    from PIL import Image

    Image.open(photos / "view_000.jpg").save(tmp_path / "good.png")
    bad = _bad_files(photos, tmp_path / "good.png")
    calls = []

    def no_sfm(*args, **kwargs):
        calls.append(kwargs.get("names"))
        raise RuntimeError("stop before structure from motion")

    import atvsnet.pipelines.reconstruct

    monkeypatch.setattr(atvsnet.pipelines.reconstruct, "photo_cameras", no_sfm)
    with pytest.raises(RuntimeError, match="stop before"):
        atvsnet.pipelines.reconstruct.reconstruct(photos, tmp_path / "out")
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "skipped 3 file(s)" in err
    for name, why in bad.items():
        assert name in err and why in err
    assert calls == [
        sorted(p.name for p in (a / "photos").iterdir())
    ]  # SfM would get only the good photos


def test_fewer_than_two_usable_photos_is_an_error_naming_the_rest(tmp_path):
    from PIL import Image

    Image.new("RGB", (32, 24)).save(tmp_path / "only.png")
    _bad_files(tmp_path, tmp_path / "only.png")
    with pytest.raises(ValueError, match=r"found 1 usable photo.*cut\.png.*huge\.png.*notes\.jpg"):
        mvsgeom.io.photos.scan_photos(tmp_path)


@needs_pycolmap
def test_registered_none_says_what_was_tried(tmp_path):
    from PIL import Image

    for i in range(3):  # flat grey: no features at all
        Image.new("RGB", (64, 48), (90, 90, 90)).save(tmp_path / f"flat{i}.png")
    with pytest.raises(
        ValueError,
        match=r"registered no images of the 3 photos tried \(flat0\.png, flat1\.png, "
        r"flat2\.png; SIMPLE_RADIAL.*features per photo: min 0.*colmap\.log",
    ):
        atvsnet.pipelines.sfm.sfm_cameras(tmp_path, tmp_path / "work", progress=False)


def test_cameras_with_bad_photos_skip_those_views(two_scenes, tmp_path):
    a, _ = two_scenes
    photos = tmp_path / "photos"
    shutil.copytree(a / "scene" / "images", photos)
    names = sorted(photos.iterdir())
    data = names[1].read_bytes()
    names[1].write_bytes(data[: len(data) // 3])
    names[4].write_text("text named .png")
    s = _run(photos, tmp_path / "out", "--cameras", str(a / "scene"), *TINY)
    assert s["registered"] == 4 and set(s["skipped_files"]) == {str(names[1]), str(names[4])}
    assert any(names[1].name in w and names[4].name in w for w in s["warnings"])


def test_cameras_for_photos_at_twice_the_size_rescale_K_and_say_so(two_scenes, tmp_path):
    from PIL import Image

    a, _ = two_scenes
    photos = tmp_path / "photos"
    photos.mkdir()
    for p in sorted((a / "scene" / "images").iterdir()):
        im = Image.open(p)
        im.resize((im.width * 2, im.height * 2), Image.Resampling.BICUBIC).save(photos / p.name)
    s = _run(
        photos,
        tmp_path / "out",
        "--cameras",
        str(a / "scene"),
        "--max-size",
        "640",
        "--num-planes",
        "8",
        "--no-progress",
    )
    assert len([w for w in s["warnings"] if "K rescaled by 2" in w]) == 6
    K = read_mvsnet_cameras(tmp_path / "out" / "scene", dtype=torch.float64).K
    K0 = read_mvsnet_cameras(a / "scene", dtype=torch.float64).K
    torch.testing.assert_close(K[:, :2, :2], 2 * K0[:, :2, :2], atol=1e-4, rtol=0)  # f doubles
    torch.testing.assert_close(
        K[:, :2, 2], 2 * (K0[:, :2, 2] + 0.5) - 0.5, atol=1e-4, rtol=0
    )  # area rule


def _colmap_text_model(scene: Path, folder: Path, *, scale: float = 1.0) -> None:
    """A PINHOLE COLMAP text model of an MVSNet scene (COLMAP's pixel centres at 0.5)."""
    from kornia.geometry.conversions import rotation_matrix_to_quaternion
    from PIL import Image

    cams = read_mvsnet_cameras(scene, dtype=torch.float64)
    w, h = Image.open(next((scene / "images").iterdir())).size
    folder.mkdir(parents=True)
    lines, images = [], []
    for i, n in enumerate(cams.names, start=1):
        K, T = cams.K[i - 1], cams.cam_T_world[i - 1]
        lines.append(f"{i} PINHOLE {w} {h} {K[0, 0]} {K[1, 1]} {K[0, 2] + 0.5} {K[1, 2] + 0.5}")
        q = rotation_matrix_to_quaternion(T[:3, :3].contiguous()).tolist()
        images.append(
            f"{i} {' '.join(map(str, q))} {' '.join(map(str, T[:3, 3].tolist()))} {i} {n}.png\n\n"
        )
    (folder / "cameras.txt").write_text("\n".join(lines) + "\n")
    (folder / "images.txt").write_text("".join(images))
    (folder / "points3D.txt").write_text("")


@needs_pycolmap
def test_truncated_colmap_models_are_named(two_scenes, tmp_path, capsys):
    a, _ = two_scenes
    text = tmp_path / "text"
    _colmap_text_model(a / "scene", text)
    binary = tmp_path / "binary"
    binary.mkdir()
    pycolmap.Reconstruction(text).write_binary(binary)
    photos = a / "scene" / "images"
    intact = _run(
        photos, tmp_path / "o0", "--cameras", str(binary), "--depth-range", "0.5,20", *TINY
    )
    assert intact["registered"] == 6  # the walk of an intact binary model passes
    data = (binary / "images.bin").read_bytes()
    (binary / "images.bin").write_bytes(data[: len(data) // 2])
    assert (
        main(
            [
                "reconstruct",
                str(photos),
                "--out",
                str(tmp_path / "o1"),
                "--cameras",
                str(binary),
                *TINY,
            ]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert "images.bin" in err and "truncated" in err and len(err.strip().splitlines()) == 1
    lines = (text / "images.txt").read_text().splitlines(keepends=True)
    (text / "images.txt").write_text(
        "".join(lines[:2]) + lines[2][:20]
    )  # one image, the next cut mid-line
    assert (
        main(
            [
                "reconstruct",
                str(photos),
                "--out",
                str(tmp_path / "o2"),
                "--cameras",
                str(text),
                *TINY,
            ]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert "images.txt" in err and "line 3" in err


@needs_pycolmap
def test_colmap_model_with_photos_of_another_size_is_refused(two_scenes, tmp_path, capsys):
    from PIL import Image

    a, _ = two_scenes
    model = tmp_path / "model"
    _colmap_text_model(a / "scene", model)
    photos = tmp_path / "photos"
    shutil.copytree(a / "scene" / "images", photos)
    p = sorted(photos.iterdir())[2]
    im = Image.open(p)
    im.resize((im.width * 2, im.height * 2)).save(p)
    assert (
        main(
            [
                "reconstruct",
                str(photos),
                "--out",
                str(tmp_path / "o"),
                "--cameras",
                str(model),
                *TINY,
            ]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert p.name in err and "256x192" in err and "128x96" in err


# -- the rest ----------------------------------------------------------------------------------------


def test_leftover_temporaries_of_a_killed_run_are_removed(two_scenes, tmp_path):
    a, _ = two_scenes
    out = tmp_path / "out"
    args = ["--cameras", str(a / "scene"), *TINY]
    _run(a / "scene" / "images", out, *args)
    left = [
        out / "depth" / ".00000001.pfm.k9x.tmp",
        out / "confidence" / ".00000001.pfm.a1.tmp",
        out / ".fused.ply.zz.tmp",
    ]
    for p in left:
        p.write_bytes(b"half a file")
    _run(a / "scene" / "images", out, *args)
    assert not any(p.exists() for p in left)


def test_network_plane_rule_is_checked_before_any_work(tmp_path, monkeypatch, capsys):
    import atvsnet.pipelines.reconstruct

    def fail(*a, **k):
        raise AssertionError("structure from motion started")

    monkeypatch.setattr(atvsnet.pipelines.reconstruct, "photo_cameras", fail)
    assert (
        main(
            [
                "reconstruct",
                str(tmp_path),
                "--out",
                str(tmp_path / "o"),
                "--method",
                "atvsnet",
                "--num-planes",
                "20",
            ]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert "--num-planes" in err and "multiple of 8" in err and not (tmp_path / "o").exists()


def test_intrinsics_values_are_checked_before_any_work(tmp_path, capsys):
    from atvsnet.pipelines.sfm import _colmap_params, _lens_model, parse_intrinsics

    k = tmp_path / "K.txt"
    k.write_text("1500 0 319.5\n0 1490 239.5\n0 0 1\n")
    intr = parse_intrinsics(str(k))
    assert (
        intr["kind"] == "K" and _lens_model("auto", intr) == "OPENCV"
    )  # fx != fy needs two focal lengths
    assert (
        _colmap_params("OPENCV", 640, 480, None, intr["K"]) == "1500,1490,320,240,0,0,0,0"
    )  # COLMAP's centres
    assert _lens_model("auto", parse_intrinsics("1200")) == "SIMPLE_RADIAL"
    with pytest.raises(ValueError, match="one focal length"):
        _lens_model("SIMPLE_RADIAL", intr)
    for bad, words in (
        ("-3", "finite and > 0"),
        (str(tmp_path / "nope.txt"), "not 'auto', 'exif'"),
        (str(tmp_path / "photo"), "not 'auto'"),
    ):
        assert (
            main(["reconstruct", str(tmp_path), "--out", str(tmp_path / "o"), "--intrinsics", bad])
            == 2
        )
        err = capsys.readouterr().err
        assert "--intrinsics" in err and words in err, err
    k.write_text("1 2\n3 4\n")
    assert (
        main(["reconstruct", str(tmp_path), "--out", str(tmp_path / "o"), "--intrinsics", str(k)])
        == 2
    )
    assert "3 x 3" in capsys.readouterr().err and not (tmp_path / "o").exists()
