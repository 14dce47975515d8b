"""Readers and writers: each against small files made here, round trips, and malformed files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

import mvsgeom
from mvsgeom import Scene
from mvsgeom.io import (
    SceneFormatError,
    detect_format,
    read_cameras,
    read_mvsnet,
    read_mvsnet_cam,
    read_pair,
    read_pfm,
    read_scene,
    write_mvsnet,
    write_mvsnet_cam,
    write_pair,
    write_pfm,
)
from mvsgeom.io import read_colmap, read_deepmvs, read_demon_h5, read_demon_pairs, read_release
from mvsgeom.io.colmap import quaternion_to_rotation
from mvsgeom.synthetic import synthetic_scene


def quantized(scene: Scene) -> Scene:
    """Images on the 8-bit grid (what a PNG stores), computed as the readers compute them."""
    q = (scene.images.double().clamp(0, 1) * 255).round() / 255
    return scene.replace(images=q.to(scene.images.dtype))


@pytest.fixture(scope="module")
def small_scene() -> Scene:
    return quantized(synthetic_scene(0, views=3, height=24, width=32, natural_textures=0))


def save_rgb(path: Path, array: np.ndarray) -> None:
    Image.fromarray(array.astype(np.uint8)).save(path)


def rand_rgb(h: int, w: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (h, w, 3))


def expect_error(fn, path_part: str, match: str):
    with pytest.raises(SceneFormatError, match=match) as info:
        fn()
    assert path_part in str(info.value), f"error does not name {path_part!r}: {info.value}"
    assert isinstance(info.value, ValueError)
    return info.value


# ----------------------------------------------------------------------------------------------
# PFM


@pytest.mark.parametrize("shape", [(5, 7), (4, 6, 3)])
def test_pfm_round_trip(tmp_path, shape):
    a = np.random.default_rng(1).normal(size=shape).astype(np.float32)
    write_pfm(tmp_path / "a.pfm", a)
    assert np.array_equal(read_pfm(tmp_path / "a.pfm"), a)


def test_pfm_big_endian_and_row_order(tmp_path):
    a = np.arange(6, dtype=np.float32).reshape(2, 3)
    body = np.flipud(a).astype(">f4").tobytes()  # rows bottom to top, scale > 0 = big endian
    (tmp_path / "b.pfm").write_bytes(b"Pf\n3 2\n1.0\n" + body)
    assert np.array_equal(read_pfm(tmp_path / "b.pfm"), a)


@pytest.mark.parametrize(
    "content, match",
    [
        (b"P6\n3 2\n-1\n" + bytes(24), "not a PFM"),
        (b"Pf\n3 x\n-1\n" + bytes(24), "bad PFM size"),
        (b"Pf\n0 2\n-1\n", "bad PFM size"),
        (b"Pf\n3 2\n0\n" + bytes(24), "bad PFM scale"),
        (b"Pf\n3 2\nnan\n" + bytes(24), "bad PFM scale"),
        (b"Pf\n3 2\n-1\n" + bytes(10), "truncated PFM data"),
        (b"Pf\n3", "truncated PFM header"),
        (b"", "truncated PFM header"),
    ],
)
def test_pfm_malformed(tmp_path, content, match):
    f = tmp_path / "bad.pfm"
    f.write_bytes(content)
    expect_error(lambda: read_pfm(f), "bad.pfm", match)


def test_pfm_missing(tmp_path):
    expect_error(lambda: read_pfm(tmp_path / "none.pfm"), "none.pfm", "missing")


# ----------------------------------------------------------------------------------------------
# MVSNet camera files and pair.txt

CAM_HEAD = """extrinsic
0.0 -1.0 0.0 1.5
1.0 0.0 0.0 -2.0
0.0 0.0 1.0 3.25
0.0 0.0 0.0 1.0

intrinsic
361.54125 0.0 82.900625
0.0 360.3975 66.383875
0.0 0.0 1.0

"""


@pytest.mark.parametrize(
    "line, form, dmin, dmax",
    [
        ("425.0 2.5 192 902.5", "interval", 425.0, 902.5),
        ("425.0 2.5 192", "interval", 425.0, 425.0 + 191 * 2.5),
        (
            "425.0 2.5",
            "interval",
            425.0,
            425.0 + 191 * 2.5,
        ),  # interval below min: the interval form
        ("425.0 935.0", "min_max", 425.0, 935.0),  # above min: the min-max form (PatchmatchNet)
    ],
)
def test_mvsnet_cam_depth_line_forms(tmp_path, line, form, dmin, dmax):
    f = tmp_path / "00000000_cam.txt"
    f.write_text(CAM_HEAD + line + "\n")
    cam = read_mvsnet_cam(f)
    assert (
        cam.form == form
        and cam.depth_min == dmin
        and cam.depth_max == pytest.approx(dmax, rel=1e-15)
    )
    assert cam.K[0, 0] == 361.54125 and cam.cam_T_world[2, 3] == 3.25


def test_mvsnet_cam_forced_and_count(tmp_path):
    f = tmp_path / "c_cam.txt"
    f.write_text(CAM_HEAD + "2.0 3.0\n")
    assert read_mvsnet_cam(f, depth_line="interval", num_planes=11).depth_max == 2.0 + 10 * 3.0
    assert read_mvsnet_cam(f).form == "min_max"
    f.write_text(CAM_HEAD + "2.0 2.0\n")
    expect_error(lambda: read_mvsnet_cam(f), "c_cam.txt", "ambiguous")
    f.write_text(CAM_HEAD)
    assert read_mvsnet_cam(f).depth_min is None


def test_mvsnet_cam_round_trip_exact(tmp_path):
    rng = np.random.default_rng(3)
    K = np.array(
        [
            [rng.uniform(100, 900), 0, rng.uniform(10, 300)],
            [0, rng.uniform(100, 900), rng.uniform(10, 300)],
            [0, 0, 1],
        ]
    )
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.linalg.det(q))
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = q, rng.normal(size=3) * 7
    for form in ("interval", "min_max"):
        write_mvsnet_cam(
            tmp_path / "x_cam.txt", K, T, depth_min=0.1234567891234, depth_max=98.7654321, form=form
        )
        cam = read_mvsnet_cam(tmp_path / "x_cam.txt")
        assert np.array_equal(cam.K, K) and np.array_equal(cam.cam_T_world, T)
        assert cam.depth_min == 0.1234567891234 and cam.depth_max == 98.7654321 and cam.form == form


GOOD_E = ["0 -1 0 1.5", "1 0 0 -2", "0 0 1 3.25", "0 0 0 1"]
GOOD_K = ["300 0 80", "0 300 60", "0 0 1"]


def _cam_text(e=GOOD_E, k=GOOD_K, depth="1.0 0.5 64 32.5"):
    return "\n".join(["extrinsic", *e, "", "intrinsic", *k, "", depth]) + "\n"


@pytest.mark.parametrize(
    "text, match",
    [
        (
            _cam_text(e=["0 -1 0 1.5", "1 0 0", "0 0 1 3.25", "0 0 0 1"]),
            "expected 4 numbers, got 3",
        ),
        (_cam_text(e=GOOD_E[:2]), "truncated extrinsic"),
        (_cam_text(k=["300 0 80 1", "0 300 60", "0 0 1"]), "expected 3 numbers, got 4"),
        (_cam_text(e=["0 -1 0 nan", *GOOD_E[1:]]), "non-finite extrinsic"),
        (_cam_text(e=["0 -1 0 inf", *GOOD_E[1:]]), "non-finite extrinsic"),
        (_cam_text(e=["2 0 0 0", "0 1 0 0", "0 0 1 0", "0 0 0 1"]), "not a rotation"),
        (_cam_text(e=["1 0 0 0", "0 1 0 0", "0 0 1 0", "0 0 1 1"]), "last row"),
        (_cam_text(k=["-300 0 80", "0 300 60", "0 0 1"]), "not a pinhole"),
        (
            _cam_text(k=["300 0 80", "0 300 60", "0 0 1"], depth="1 2 3 4 5"),
            "expected 2 or 3 or 4 numbers, got 5",
        ),
        (_cam_text(depth="1.0 abc"), "'abc' is not a number"),
        (_cam_text(depth="1.0 0.5 64 0.5"), "DEPTH_MAX"),
        (_cam_text(depth="-1.0 0.5"), "DEPTH_MIN"),
        (_cam_text(depth="1.0 0.5 6.5"), "DEPTH_NUM"),
        (_cam_text(depth="1.0 nan"), "non-finite"),
        ("extrinsic\n" + "\n".join(GOOD_E) + "\n", "missing 'intrinsic'"),
        ("", "empty camera file"),
        (_cam_text() + "garbage line\n", "unexpected content"),
    ],
)
def test_mvsnet_cam_malformed(tmp_path, text, match):
    f = tmp_path / "00000007_cam.txt"
    f.write_text(text)
    expect_error(lambda: read_mvsnet_cam(f), "00000007_cam.txt", match)


def test_mvsnet_cam_missing_and_binary(tmp_path):
    expect_error(lambda: read_mvsnet_cam(tmp_path / "nope_cam.txt"), "nope_cam.txt", "missing")
    (tmp_path / "bin_cam.txt").write_bytes(b"\xff\xfe\x00garbage")
    expect_error(lambda: read_mvsnet_cam(tmp_path / "bin_cam.txt"), "bin_cam.txt", "not UTF-8")


def test_pair_round_trip(tmp_path):
    pairs = {0: [(1, 2346.41), (2, 17.5)], 1: [(0, 1.0)], 2: []}
    write_pair(tmp_path / "pair.txt", pairs)
    assert read_pair(tmp_path / "pair.txt") == pairs


@pytest.mark.parametrize(
    "text, match",
    [
        ("2\n0\n1 1 5.0\n1\n", "truncated pair file"),
        ("2\n0\n1 1 5.0\n", "truncated pair file"),
        ("x\n", "not an integer"),
        ("1\n0\n1 1 abc\n", "score 'abc'"),
        ("1\n0\n1 1 5.0 3\n", "unexpected tokens"),
        ("2\n0\n0\n0\n0\n", "listed twice"),
        ("1\n0\n1 -3 1.0\n", "negative"),
        ("1\n0\n1 1 inf\n", "non-finite score"),
    ],
)
def test_pair_malformed(tmp_path, text, match):
    (tmp_path / "pair.txt").write_text(text)
    expect_error(lambda: read_pair(tmp_path / "pair.txt"), "pair.txt", match)


# ----------------------------------------------------------------------------------------------
# MVSNet scenes


def test_mvsnet_scene_round_trip_exact(tmp_path, small_scene):
    s = small_scene.replace(pair_scores=torch.tensor([[0, 2.0, 1.0], [3.0, 0, 0], [1.5, 2.5, 0]]))
    write_mvsnet(tmp_path, s)
    r = read_mvsnet(tmp_path)
    assert r.names == ("00000000", "00000001", "00000002")
    assert torch.equal(r.images, s.images)
    assert torch.equal(r.K, s.K) and torch.equal(r.cam_T_world, s.cam_T_world)
    assert torch.equal(r.depth, s.depth)
    assert torch.equal(r.pair_scores, s.pair_scores)
    # ranges go through depth = 1 / disparity and back: equal to float rounding
    assert torch.allclose(r.disparity_range.double(), s.disparity_range.double(), rtol=1e-6, atol=0)
    r64 = read_mvsnet(tmp_path, dtype=torch.float64)
    assert torch.equal(r64.K, s.K.double()) and r64.images.dtype == torch.float64
    assert detect_format(tmp_path) == "mvsnet" and read_scene(tmp_path).num_views == 3


def test_mvsnet_scene_views_and_cameras(tmp_path, small_scene):
    write_mvsnet(tmp_path, small_scene, form="min_max")
    r = read_mvsnet(tmp_path, views=["00000002", 0])
    assert r.names == ("00000002", "00000000")
    assert torch.equal(r.cam_T_world, small_scene.cam_T_world[[2, 0]])
    cams = read_cameras(tmp_path)
    assert cams.names == ("00000000", "00000001", "00000002") and cams.K.shape == (3, 3, 3)
    expect_error(lambda: read_mvsnet(tmp_path, views=["00000009"]), str(tmp_path), "no view named")
    expect_error(lambda: read_mvsnet(tmp_path, views=[5]), str(tmp_path), "out of range")


def test_mvsnet_scene_reprojects(tmp_path, small_scene):
    """Cameras read back are the right cameras: GT of view 0 lands on GT of view 1."""
    s64 = synthetic_scene(0, views=2, height=48, width=64, natural_textures=0, dtype=torch.float64)
    write_mvsnet(tmp_path, s64)
    r = read_mvsnet(tmp_path, dtype=torch.float64)
    d = r.disparity
    T = mvsgeom.relative_pose(r.cam_T_world[:1], r.cam_T_world[1:])
    e, m = mvsgeom.geometric_error(d[:1], d[1:], r.K[:1], r.K[1:], T, mode="bilinear")
    rel = (e / d[:1])[m]
    assert m.float().mean() > 0.3 and rel.median() < 1e-4


def test_mvsnet_scene_missing_parts(tmp_path, small_scene):
    write_mvsnet(tmp_path, small_scene)
    (tmp_path / "depths" / "00000001.pfm").unlink()
    r = read_mvsnet(tmp_path)
    assert (r.depth[1] == 0).all() and (r.depth[0] > 0).all()
    write_pfm(tmp_path / "depths" / "00000002.pfm", np.ones((12, 16), np.float32))
    expect_error(lambda: read_mvsnet(tmp_path), "00000002.pfm", "depth_resample")
    assert read_mvsnet(tmp_path, depth_resample="nearest").depth.shape == (3, 1, 24, 32)
    (tmp_path / "images" / "00000001.png").unlink()
    expect_error(lambda: read_mvsnet(tmp_path), "00000001", "missing image")
    (tmp_path / "images" / "00000001.png").write_bytes(b"\x89PNG\r\n\x1a\n truncated")
    expect_error(lambda: read_mvsnet(tmp_path), "00000001.png", "unreadable or truncated image")
    (tmp_path / "pair.txt").write_text("1\n0\n1 9 1.0\n")
    expect_error(lambda: read_mvsnet(tmp_path), "pair.txt", "source view 9")
    expect_error(lambda: read_mvsnet(tmp_path / "nothing"), "nothing", "missing")


def test_mvsnet_intrinsics_scale(tmp_path, small_scene):
    quarter = small_scene.K.clone()
    quarter[:, :2] /= 4
    write_mvsnet(tmp_path, small_scene.replace(K=quarter))
    naive = read_mvsnet(tmp_path, intrinsics_scale=4)
    assert torch.allclose(naive.K, small_scene.K)
    area = read_mvsnet(tmp_path, intrinsics_scale=4, intrinsics_rule="area")
    assert torch.allclose(area.K[:, 0, 2], small_scene.K[:, 0, 2] + 1.5)


# ----------------------------------------------------------------------------------------------
# the release's example folders


def _release_folder(root: Path, views: int = 2, h: int = 32, w: int = 40) -> dict:
    root.mkdir(exist_ok=True)
    out = {}
    for i in range(views):
        cam = np.zeros((2, 4, 4))
        cam[0] = np.eye(4)
        cam[0, 0, 3] = 0.1 * i
        cam[1, :3, :3] = [[12.5, 0, 5.0], [0, 12.5, 4.0], [0, 0, 1]]
        cam[1, 3, 0], cam[1, 3, 1] = 0.05, 0.002
        np.save(root / f"{i}_cam.npy", cam)
        save_rgb(root / f"{i}.jpg", rand_rgb(h, w, i))
        out[i] = cam
    gt = np.random.default_rng(0).uniform(1, 5, (h, w, 1)).astype(np.float32)
    gt[0, 0] = 0
    np.save(root / "0_gt.npy", gt)
    out["gt"] = gt
    return out


def test_release_folder(tmp_path):
    made = _release_folder(tmp_path / "ex")
    s = read_release(tmp_path / "ex")
    assert s.names == ("0", "1") and s.images.shape == (2, 3, 32, 40)
    assert torch.allclose(
        s.K[0], torch.tensor([[50.0, 0, 20.0], [0, 50.0, 16.0], [0, 0, 1]])
    )  # K x 4 (naive)
    assert torch.allclose(s.disparity_range[0], torch.tensor([0.05, 0.05 + 128 * 0.002]))
    assert torch.equal(s.depth[0, 0], torch.from_numpy(made["gt"][..., 0]))
    assert (s.depth[1] == 0).all()  # no GT for view 1: unknown
    assert detect_format(tmp_path / "ex") == "release"
    area = read_release(tmp_path / "ex", intrinsics_rule="area")
    assert torch.allclose(
        area.K[:1],
        mvsgeom.scale_intrinsics(torch.tensor(made[0][1, :3, :3][None], dtype=torch.float32), 4.0),
    )


@pytest.mark.parametrize(
    "break_it, name, match",
    [
        (
            lambda r: np.save(r / "1_cam.npy", np.zeros((2, 3, 3))),
            "1_cam.npy",
            r"shape \(2, 4, 4\)",
        ),
        (
            lambda r: (r / "1_cam.npy").write_bytes((r / "1_cam.npy").read_bytes()[:100]),
            "1_cam.npy",
            "truncated",
        ),
        (
            lambda r: np.save(r / "0_gt.npy", np.ones((5, 5, 1), np.float32)),
            "0_gt.npy",
            "depth must be",
        ),
        (lambda r: (r / "1.jpg").unlink(), "1.*", "missing image"),
    ],
)
def test_release_malformed(tmp_path, break_it, name, match):
    root = tmp_path / "ex"
    _release_folder(root)
    break_it(root)
    expect_error(lambda: read_release(root), name, match)


def test_release_non_finite_camera(tmp_path):
    root = tmp_path / "ex"
    made = _release_folder(root)
    cam = made[1].copy()
    cam[0, 1, 3] = np.nan
    np.save(root / "1_cam.npy", cam)
    expect_error(lambda: read_release(root), "1_cam.npy", "non-finite")


# ----------------------------------------------------------------------------------------------
# demon-pairs layout


def _demon_pairs(root: Path, scene: Scene) -> None:
    root.mkdir()
    for i in range(scene.num_views):
        a = (scene.images[i].permute(1, 2, 0).double().numpy() * 255).round()
        save_rgb(root / f"{i:04d}.png", a)
        np.save(root / f"{i:04d}.npy", scene.depth[i, 0].numpy().astype(np.float32))
    np.savetxt(root / "cam.txt", scene.K[0].double().numpy())
    np.savetxt(root / "poses.txt", scene.cam_T_world[:, :3].double().reshape(-1, 12).numpy())


def test_demon_pairs_folder(tmp_path, small_scene):
    same_k = small_scene.replace(K=small_scene.K[:1].expand(3, 3, 3).clone())
    _demon_pairs(tmp_path / "p", same_k)
    s = read_demon_pairs(tmp_path / "p")
    assert s.names == ("0000", "0001", "0002")
    assert torch.equal(s.images, same_k.images) and torch.equal(s.depth, same_k.depth)
    assert (
        torch.allclose(s.cam_T_world, same_k.cam_T_world)
        and detect_format(tmp_path / "p") == "demon_pairs"
    )


@pytest.mark.parametrize(
    "break_it, name, match",
    [
        (
            lambda r: (r / "poses.txt").write_text("1 0 0 0 0 1 0 0 0 0 1 0\n"),
            "poses.txt",
            "1 poses for 3 images",
        ),
        (
            lambda r: (r / "poses.txt").write_text("1 0 0 0 0 1 0 0 0 0 1\n" * 3),
            "poses.txt",
            "expected 12 numbers, got 11",
        ),
        (lambda r: (r / "cam.txt").write_text("1 0 0\n0 1 0\n"), "cam.txt", "expected 3 rows"),
        (lambda r: (r / "cam.txt").unlink(), "cam.txt", "missing"),
        (
            lambda r: np.save(r / "0001.npy", np.ones((3, 3), np.float32)),
            "0001.npy",
            "depth must be",
        ),
    ],
)
def test_demon_pairs_malformed(tmp_path, small_scene, break_it, name, match):
    _demon_pairs(tmp_path / "p", small_scene)
    break_it(tmp_path / "p")
    expect_error(lambda: read_demon_pairs(tmp_path / "p"), name, match)


# ----------------------------------------------------------------------------------------------
# DeepMVS folders


def _deepmvs(root: Path, scene: Scene, neighbors: bool = True) -> None:
    from mvsgeom.io import write_exr

    for sub in ("images", "depths", "poses", "neighbors"):
        (root / sub).mkdir(parents=True)
    for i in range(scene.num_views):
        save_rgb(
            root / "images" / f"{i:04d}.png",
            (scene.images[i].permute(1, 2, 0).double().numpy() * 255).round(),
        )
        write_exr(root / "depths" / f"{i:04d}.exr", scene.depth[i, 0].numpy())
        K = scene.K[i].double()
        pose = {
            "f_x": float(K[0, 0]),
            "f_y": float(K[1, 1]),
            "c_x": float(K[0, 2]),
            "c_y": float(K[1, 2]),
            "extrinsic": scene.cam_T_world[i].double().tolist(),
        }
        (root / "poses" / f"{i:04d}.json").write_text(json.dumps(pose))
        if neighbors:
            (root / "neighbors" / f"{i:04d}.json").write_text(
                json.dumps([j for j in range(scene.num_views) if j != i])
            )


def test_deepmvs_folder(tmp_path, small_scene):
    pytest.importorskip("OpenEXR")
    _deepmvs(tmp_path / "0000", small_scene)
    s = read_deepmvs(tmp_path / "0000")
    assert torch.equal(s.images, small_scene.images) and torch.equal(s.depth, small_scene.depth)
    assert torch.equal(s.K, small_scene.K) and torch.equal(s.cam_T_world, small_scene.cam_T_world)
    assert s.pair_scores[0].tolist() == [0.0, 2.0, 1.0]  # neighbour rank -> score
    assert detect_format(tmp_path / "0000") == "deepmvs"
    (tmp_path / "num_images.json").write_text("[3]")
    from mvsgeom.io import list_deepmvs_sequences

    assert list_deepmvs_sequences(tmp_path) == [tmp_path / "0000"]


@pytest.mark.parametrize(
    "break_it, name, match",
    [
        (
            lambda r: (r / "poses" / "0001.json").write_text('{"f_x": 1'),
            "0001.json",
            "invalid or truncated JSON",
        ),
        (
            lambda r: (r / "poses" / "0001.json").write_text('{"f_x": 1}'),
            "0001.json",
            "missing key",
        ),
        (
            lambda r: (r / "poses" / "0001.json").write_text(
                json.dumps({"f_x": 1, "f_y": 1, "c_x": 0, "c_y": 0, "extrinsic": [[1, 0], [0, 1]]})
            ),
            "0001.json",
            "extrinsic must be 4x4",
        ),
        (
            lambda r: (r / "poses" / "0001.json").write_text(
                json.dumps(
                    {
                        "f_x": 1,
                        "f_y": 1,
                        "c_x": 0,
                        "c_y": 0,
                        "extrinsic": [
                            [1, 0, 0, float("nan")],
                            [0, 1, 0, 0],
                            [0, 0, 1, 0],
                            [0, 0, 0, 1],
                        ],
                    }
                )
            ),
            "0001.json",
            "non-finite",
        ),
        (
            lambda r: (r / "depths" / "0002.exr").write_bytes(
                (r / "depths" / "0002.exr").read_bytes()[:60]
            ),
            "0002.exr",
            "unreadable or truncated EXR",
        ),
        (lambda r: (r / "neighbors" / "0000.json").write_text("[7]"), "0000.json", "out of range"),
        (
            lambda r: (r / "neighbors" / "0000.json").write_text('{"a": 1}'),
            "0000.json",
            "list of neighbour",
        ),
    ],
)
def test_deepmvs_malformed(tmp_path, small_scene, break_it, name, match):
    pytest.importorskip("OpenEXR")
    _deepmvs(tmp_path / "s", small_scene)
    break_it(tmp_path / "s")
    expect_error(lambda: read_deepmvs(tmp_path / "s"), name, match)


# ----------------------------------------------------------------------------------------------
# COLMAP text models

IMAGES_HEADER = (
    "# Image list with two lines of data per image:\n"
    "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n"
)


def _colmap(
    root: Path, cameras: str | None = None, images: str | None = None, points: str | None = None
) -> None:
    (root / "images").mkdir(parents=True)
    save_rgb(root / "images" / "a.png", rand_rgb(30, 40, 1))
    save_rgb(root / "images" / "b.png", rand_rgb(30, 40, 2))
    (root / "cameras.txt").write_text(
        cameras
        if cameras is not None
        else "# Camera list\n1 PINHOLE 40 30 50 52 20 15\n2 SIMPLE_RADIAL 40 30 48 19.5 14.5 0\n"
    )
    q = 0.5**0.5
    (root / "images.txt").write_text(
        images
        if images is not None
        else IMAGES_HEADER + f"2 {q} 0 {q} 0 1 2 3 2 b.png\n10 20 7 11 21 -1\n"
        "1 1 0 0 0 0 0 0 1 a.png\n\n"
    )
    (root / "points3D.txt").write_text(
        points
        if points is not None
        else "# 3D points\n7 0.5 0.2 4.0 255 0 0 0.5 2 0 1 3\n8 0 0 2 1 1 1 0.1 1 9\n"
    )


def test_colmap_model(tmp_path):
    _colmap(tmp_path)
    s = read_colmap(tmp_path)
    assert s.names == ("a.png", "b.png")  # sorted by name
    assert torch.allclose(
        s.K[0], torch.tensor([[50.0, 0, 19.5], [0, 52.0, 14.5], [0, 0, 1]])
    )  # centre at 0.5 -> 0
    assert torch.allclose(s.K[1], torch.tensor([[48.0, 0, 19.0], [0, 48.0, 14.0], [0, 0, 1]]))
    assert torch.equal(s.cam_T_world[0], torch.eye(4))
    R = torch.tensor(quaternion_to_rotation(0.5**0.5, 0, 0.5**0.5, 0), dtype=torch.float32)
    assert torch.allclose(s.cam_T_world[1, :3, :3], R) and torch.allclose(
        s.cam_T_world[1, :3, 3], torch.tensor([1.0, 2, 3])
    )
    assert torch.allclose(
        R, torch.tensor([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]]), atol=1e-6
    )  # 90 deg about y
    assert s.points.shape == (2, 3) and s.point_visibility.tolist() == [[True, True], [True, False]]
    assert s.depth is None and detect_format(tmp_path) == "colmap"
    assert read_cameras(tmp_path).names == ("a.png", "b.png")


def test_colmap_eth3d_layout(tmp_path):
    model = tmp_path / "dslr_calibration_undistorted"
    model.mkdir()
    _colmap(tmp_path / "tmp")
    for f in ("cameras.txt", "images.txt", "points3D.txt"):
        (tmp_path / "tmp" / f).rename(model / f)
    (tmp_path / "tmp" / "images").rename(tmp_path / "images")
    s = read_scene(tmp_path)
    assert s.num_views == 2 and s.source.endswith("dslr_calibration_undistorted")


@pytest.mark.parametrize(
    "kw, name, match",
    [
        (dict(cameras="1 PINHOLE 40 30 50 52 20\n"), "cameras.txt", "expected 4 numbers, got 3"),
        (dict(cameras="1 FANCY 40 30 50 52 20 1\n"), "cameras.txt", "unknown camera model"),
        (
            dict(cameras="1 PINHOLE 40 30 50 52 20 15\n2 OPENCV 40 30 48 48 20 15 0.1 0 0 0\n"),
            "cameras.txt",
            "distortion",
        ),
        (
            dict(cameras="1 PINHOLE 40 30 50 nan 20 15\n2 PINHOLE 40 30 50 52 20 15\n"),
            "cameras.txt",
            "non-finite",
        ),
        (dict(images=IMAGES_HEADER + "1 1 0 0 0 0 0 1 a.png\n\n"), "images.txt", "got 9 tokens"),
        (dict(images=IMAGES_HEADER + "1 1 0 0 0 0 0 0 5 a.png\n\n"), "images.txt", "camera 5"),
        (dict(images=IMAGES_HEADER + "1 1 0 0 0 0 0 0 1 a.png\n1 2\n"), "images.txt", "triples"),
        (
            dict(images=IMAGES_HEADER + "1 0 0 0 0 0 0 0 1 a.png\n\n"),
            "images.txt",
            "zero quaternion",
        ),
        (
            dict(images=IMAGES_HEADER + "1 1 0 0 0 nan 0 0 1 a.png\n\n"),
            "images.txt",
            "non-finite pose",
        ),
        (dict(points="7 0.5 0.2 4.0 255 0 0 0.5 2\n"), "points3D.txt", "got 9 tokens"),
        (dict(points="7 0.5 inf 4.0 255 0 0 0.5 2 0\n"), "points3D.txt", "non-finite point"),
    ],
)
def test_colmap_malformed(tmp_path, kw, name, match):
    _colmap(tmp_path, **kw)
    expect_error(lambda: read_colmap(tmp_path), name, match)


def test_colmap_image_size_mismatch(tmp_path):
    _colmap(tmp_path, cameras="1 PINHOLE 64 48 50 52 20 15\n2 PINHOLE 40 30 50 52 20 15\n")
    expect_error(lambda: read_colmap(tmp_path), "a.png", "40x30 but camera 1")


# ----------------------------------------------------------------------------------------------
# DeMoN h5


def _demon_h5(path: Path, scene: Scene, metric: str = "camera_z") -> None:
    h5py = pytest.importorskip("h5py")
    pytest.importorskip("lz4")
    from mvsgeom.io import write_demon_h5_view

    with h5py.File(path, "w") as f:
        for seq in ("seq_a", "seq_b"):
            for v in range(scene.num_views):
                g = f.create_group(f"{seq}/frames/t0/v{v}")
                write_demon_h5_view(
                    g,
                    scene.images[v],
                    scene.depth[v, 0],
                    scene.K[v],
                    scene.cam_T_world[v],
                    depth_metric=metric,
                )


def test_demon_h5(tmp_path, small_scene):
    _demon_h5(tmp_path / "t.h5", small_scene)
    from mvsgeom.io import list_demon_h5_sequences

    assert list_demon_h5_sequences(tmp_path / "t.h5") == ["seq_a", "seq_b"]
    s = read_demon_h5(tmp_path / "t.h5", sequence="seq_b")
    assert s.names == ("v0", "v1", "v2") and s.source.endswith(":seq_b")
    assert torch.equal(s.images, small_scene.images)  # lossless webp
    assert torch.allclose(s.depth, small_scene.depth, rtol=1e-3)  # float16 storage
    assert torch.allclose(s.K, small_scene.K) and torch.allclose(
        s.cam_T_world, small_scene.cam_T_world, atol=1e-6
    )
    assert read_scene(tmp_path / "t.h5", views=[1]).names == ("v1",)


def test_demon_h5_ray_length(tmp_path, small_scene):
    """A ray-length depth map is converted to z."""
    K = small_scene.K[0].double()
    H, W = small_scene.size
    ys, xs = torch.meshgrid(
        torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij"
    )
    norm = (
        torch.linalg.solve(K, torch.stack([xs, ys, torch.ones_like(xs)]).reshape(3, -1))
        .norm(dim=0)
        .reshape(H, W)
    )
    ray = small_scene.replace(depth=(small_scene.depth.double() * norm).float())
    _demon_h5(tmp_path / "r.h5", ray, metric="ray_length")
    s = read_demon_h5(tmp_path / "r.h5")
    assert torch.allclose(s.depth, small_scene.depth, rtol=2e-3)


def test_demon_h5_malformed(tmp_path, small_scene):
    h5py = pytest.importorskip("h5py")
    _demon_h5(tmp_path / "t.h5", small_scene)
    with h5py.File(tmp_path / "t.h5", "a") as f:
        del f["seq_a/frames/t0/v1/camera"]
        f["seq_a/frames/t0/v1/camera"] = np.zeros(12)
        del f["seq_b/frames/t0/v0/depth"]
    expect_error(
        lambda: read_demon_h5(tmp_path / "t.h5", sequence="seq_a"), "t.h5", "expected 17 numbers"
    )
    expect_error(
        lambda: read_demon_h5(tmp_path / "t.h5", sequence="seq_b"),
        "t.h5",
        "missing dataset 'depth'",
    )
    expect_error(lambda: read_demon_h5(tmp_path / "t.h5", sequence="nope"), "t.h5", "no group")
    with h5py.File(tmp_path / "c.h5", "w") as f:
        g = f.create_group("s/frames/t0/v0")
        from mvsgeom.io import write_demon_h5_view

        write_demon_h5_view(
            g,
            small_scene.images[0],
            small_scene.depth[0, 0],
            small_scene.K[0],
            small_scene.cam_T_world[0],
        )
        raw = g["depth"][()]
        attrs = dict(g["depth"].attrs)
        del g["depth"]
        ds = g.create_dataset("depth", data=raw[: len(raw) // 3])
        for k, v in attrs.items():
            ds.attrs[k] = v
    expect_error(lambda: read_demon_h5(tmp_path / "c.h5"), "c.h5", "corrupt lz4")
    (tmp_path / "x.h5").write_bytes(b"not an hdf5 file at all")
    expect_error(lambda: read_demon_h5(tmp_path / "x.h5"), "x.h5", "unreadable or truncated h5")


# ----------------------------------------------------------------------------------------------
# dispatch


def test_read_scene_dispatch_errors(tmp_path):
    expect_error(lambda: read_scene(tmp_path / "absent"), "absent", "missing scene path")
    (tmp_path / "empty").mkdir()
    expect_error(lambda: read_scene(tmp_path / "empty"), "empty", "unrecognised scene format")
    with pytest.raises(ValueError, match="unknown scene format"):
        read_scene(tmp_path, format="ply")


def test_error_type_is_value_error():
    assert issubclass(SceneFormatError, ValueError)
    e = SceneFormatError("/x/y.txt", "bad")
    assert e.path == "/x/y.txt" and e.reason == "bad" and str(e) == "/x/y.txt: bad"
