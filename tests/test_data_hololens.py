"""The HoloLens-style RGB-D reader (``mvsgeom.io.hololens``) and depth-based view selection.

Real-data checks on ``shared/data/hololens-000`` (skipped where it is absent): an independent
float64 reprojection of the sensor depth between frames, read with the camera-to-world
convention of its README; the plane ranges; the view-selection scores against a slow per-point
reference. Format errors on small folders written here.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

import mvsgeom
from conftest import SHARED
from mvsgeom.synthetic import synthetic_scene
from mvsgeom.io import (
    SceneFormatError,
    detect_format,
    parse_frames,
    read_hololens,
    read_hololens_cameras,
    read_scene,
)

ROOT = SHARED / "data" / "hololens-000"
needs_data = pytest.mark.skipif(
    not ROOT.is_dir(), reason=f"real data not present ({ROOT} is absent)"
)


def reproject(scene, a: int, b: int):
    """Relative depth differences of frame a's depth projected into frame b (float64 numpy, no mvsgeom)."""
    d = scene.depth.double().numpy()[:, 0]
    K = [scene.K[i].double().numpy() for i in (a, b)]
    T = [scene.cam_T_world[i].double().numpy() for i in (a, b)]
    H, W = d.shape[1:]
    ys, xs = np.mgrid[0:H, 0:W].astype(np.float64)
    X = (
        np.linalg.inv(K[0])
        @ np.stack([xs, ys, np.ones_like(xs)]).reshape(3, -1)
        * d[a].reshape(1, -1)
    )
    Xb = (T[1] @ np.linalg.inv(T[0]) @ np.vstack([X, np.ones((1, X.shape[1]))]))[:3]
    z = Xb[2]
    u, v = (K[1] @ Xb)[:2] / np.where(z > 0, z, 1)
    xi, yi = np.rint(u).astype(int), np.rint(v).astype(int)
    ok = (d[a].reshape(-1) > 0) & (z > 0) & (xi >= 0) & (yi >= 0) & (xi < W) & (yi < H)
    db = d[b][np.clip(yi, 0, H - 1), np.clip(xi, 0, W - 1)]
    ok &= db > 0
    return np.abs(z[ok] / db[ok] - 1.0)


@needs_data
def test_real_walk_reprojects_with_camera_to_world_poses():
    scene = read_scene(ROOT, views=["00100", "00108", "00200", "00207"])
    assert detect_format(ROOT) == "hololens"
    assert tuple(scene.images.shape) == (4, 3, 360, 540) and scene.depth.shape == (4, 1, 360, 540)
    for a, b in ((0, 1), (2, 3)):  # 7-8 frames apart, as the README measured
        rel = reproject(scene, a, b)
        assert rel.size > 10_000
        assert np.median(rel) < 0.01 and (rel < 0.02).mean() > 0.8, (
            np.median(rel),
            (rel < 0.02).mean(),
        )


@needs_data
def test_real_walk_depth_is_metres_and_ranges_cover_it():
    scene = read_hololens(ROOT, views=[0, 50])
    z = scene.depth[scene.depth > 0]
    assert 0.3 < float(z.median()) < 8.0  # millimetres read as metres
    d_min, d_max = scene.disparity_range[0].tolist()
    inside = (1 / scene.depth[0][scene.depth[0] > 0] >= d_min) & (
        1 / scene.depth[0][scene.depth[0] > 0] <= d_max
    )
    assert 0 < d_min < d_max and float(inside.float().mean()) > 0.98


@needs_data
def test_frames_split_the_sequence_and_sources_stay_inside():
    train = read_hololens_cameras(ROOT, frames="0:40")
    dev = read_hololens_cameras(ROOT, frames="260:300")
    assert train.num_views == dev.num_views == 40 and not set(train.names) & set(dev.names)
    assert dev.names[0] == sorted(p.stem for p in (ROOT / "images").iterdir())[260]
    gaps = []
    for cams in (train, dev):
        for ref in range(0, 40, 3):
            best = mvsgeom.select_by_scores(cams.pair_scores, ref, 2)
            assert len(best) == 2 and ref not in best
            assert all(
                0 < abs(j - ref) < 25 for j in best
            )  # a frame of the same stretch of the walk
            gaps.append(abs(best[0] - ref))
    # ~8 cm a frame: the ~5 degree baseline MVSNet's score prefers is several frames away, not the next one
    assert np.mean(np.array(gaps) >= 2) > 0.8, gaps


def slow_scores(depth, K, cam_T_world, stride, rel_tol=0.05, theta0=5.0, s1=1.0, s2=10.0):
    """Per point, per view: the module docstring's rule in plain Python (float64)."""
    V, _, H, W = depth.shape
    d, K, T = depth.double().numpy(), K.double().numpy(), cam_T_world.double().numpy()
    C = [np.linalg.inv(t)[:3, 3] for t in T]
    out = np.zeros((V, V))
    for i in range(V):
        for y in range(stride // 2, H, stride):
            for x in range(stride // 2, W, stride):
                z = d[i, 0, y, x]
                if not z > 0:
                    continue
                P = np.linalg.inv(T[i]) @ np.append(np.linalg.inv(K[i]) @ [x * z, y * z, z], 1)
                for j in range(V):
                    if j == i:
                        continue
                    q = T[j] @ P
                    if q[2] <= 1e-6:
                        continue
                    u, v = (K[j] @ q[:3])[:2] / q[2]
                    xi, yi = round(u), round(v)
                    if not (0 <= xi <= W - 1 and 0 <= yi <= H - 1):
                        continue
                    dj = d[j, 0, yi, xi]
                    if dj > 0 and abs(q[2] - dj) > rel_tol * dj:
                        continue
                    a, b = C[j] - P[:3], C[i] - P[:3]
                    th = math.degrees(
                        math.acos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))
                    )
                    s = s1 if th <= theta0 else s2
                    out[i, j] += math.exp(-((th - theta0) ** 2) / (2 * s * s))
    return out


@pytest.mark.parametrize("seed", [0, 1])
def test_depth_scores_match_a_slow_reference(seed):
    scene = synthetic_scene(seed, views=4, height=24, width=32, natural_textures=0)
    depth = scene.depth.clone()
    depth[1, :, :5] = 0  # holes in one view: points there do not count, its other points still do
    got = mvsgeom.view_selection_scores_from_depth(
        depth.double(), scene.K.double(), scene.cam_T_world.double(), stride=4
    )
    want = slow_scores(depth, scene.K, scene.cam_T_world, 4)
    assert want.max() > 0
    np.testing.assert_allclose(got.numpy(), want, rtol=1e-6, atol=1e-9)


def test_occluded_points_do_not_count():
    T = torch.eye(4, dtype=torch.float64).repeat(2, 1, 1)
    T[1, 0, 3] = -0.1
    K = torch.tensor([[20.0, 0, 16], [0, 20, 16], [0, 0, 1]], dtype=torch.float64).repeat(2, 1, 1)
    depth = torch.ones(2, 1, 32, 32, dtype=torch.float64)
    free = mvsgeom.view_selection_scores_from_depth(depth, K, T, stride=4)
    depth[1] = 0.5  # view 1 sees a nearer surface everywhere: view 0's points are hidden from it
    hidden = mvsgeom.view_selection_scores_from_depth(depth, K, T, stride=4)
    assert free[0, 1] > 0 and hidden[0, 1] == 0


def test_parse_frames():
    assert parse_frames("10:", 20, "x").indices(20) == (10, 20, 1)
    assert parse_frames(None, 5, "x") == slice(None)
    for bad in ("3", "5:5", "a:b", "0:10:2"):
        with pytest.raises(SceneFormatError, match="frames"):
            parse_frames(bad, 20, "seq")


def write_sequence(root: Path, n: int = 3, *, pose_line: str | None = None) -> Path:
    (root / "images").mkdir(parents=True)
    (root / "depth").mkdir()
    for i in range(n):
        Image.fromarray(np.full((8, 10, 3), 100 + i, np.uint8)).save(
            root / "images" / f"{i:05d}.jpg"
        )
        Image.fromarray(np.full((8, 10), 2000, np.uint16)).save(root / "depth" / f"{i:05d}.png")
    (root / "K.txt").write_text("10 0 5\n0 10 4\n0 0 1\n")
    lines = []
    for i in range(n):
        T = np.eye(4)
        T[0, 3] = 0.1 * i  # camera-to-world: camera i sits at x = 0.1 i
        lines.append(" ".join(map(str, T.reshape(-1))))
    if pose_line is not None:
        lines[1] = pose_line
    (root / "poses.txt").write_text("\n".join(lines) + "\n")
    return root


def test_small_sequence_reads_world_to_camera(tmp_path):
    s = read_scene(write_sequence(tmp_path / "seq"), format="hololens")
    assert s.names == ("00000", "00001", "00002")
    assert torch.allclose(
        s.cam_T_world[2, 0, 3], torch.tensor(-0.2)
    )  # the inverse of the file's pose
    assert torch.allclose(s.depth, torch.full_like(s.depth, 2.0))


@pytest.mark.parametrize(
    "pose_line, match",
    [
        ("1 2 3", "16"),
        (" ".join(["2"] * 16), "last row"),
        (" ".join(["2"] * 12 + ["0", "0", "0", "1"]), "rotation"),
        (" ".join(["nan"] * 16), "pose line 2"),
    ],
)
def test_bad_pose_names_the_file(tmp_path, pose_line, match):
    with pytest.raises(SceneFormatError, match=match) as e:
        read_hololens(write_sequence(tmp_path / "seq", pose_line=pose_line))
    assert "poses.txt" in str(e.value)


def test_pose_count_and_depth_size_are_checked(tmp_path):
    root = write_sequence(tmp_path / "seq")
    (root / "poses.txt").write_text((root / "poses.txt").read_text().splitlines()[0] + "\n")
    with pytest.raises(SceneFormatError, match="1 poses for 3 frames"):
        read_hololens(root)
    root = write_sequence(tmp_path / "seq2")
    Image.fromarray(np.full((4, 4), 10, np.uint16)).save(root / "depth" / "00001.png")
    with pytest.raises(SceneFormatError, match="00001.png"):
        read_hololens(root)
