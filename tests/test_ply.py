"""PLY write / read: both encodings, colours, atomic replacement, foreign files."""

from __future__ import annotations

import os

import numpy as np
import pytest
import torch

import mvsgeom
from mvsgeom.io import ply
from mvsgeom.io import PLYError, read_ply, write_ply


@pytest.mark.parametrize("binary", [True, False])
@pytest.mark.parametrize("with_colors", [True, False])
def test_round_trip(tmp_path, binary, with_colors):
    g = torch.Generator().manual_seed(0)
    pts = (torch.rand(500, 3, generator=g) - 0.5) * 1e3
    rgb = torch.randint(0, 256, (500, 3), generator=g, dtype=torch.uint8) if with_colors else None
    path = tmp_path / "cloud.ply"
    write_ply(path, pts, rgb, binary=binary)
    got, got_rgb = read_ply(path)
    assert got.dtype == torch.float32 and torch.equal(got, pts)  # float32 is exact both ways
    if with_colors:
        assert torch.equal(got_rgb, rgb)
    else:
        assert got_rgb is None


def test_standard_header_and_size(tmp_path):
    path = tmp_path / "c.ply"
    write_ply(path, np.zeros((7, 3)), np.full((7, 3), 0.5))
    data = path.read_bytes()
    head, body = data.split(b"end_header\n")
    assert head.decode().splitlines() == [
        "ply",
        "format binary_little_endian 1.0",
        "comment written by mvsgeom",
        "element vertex 7",
        "property float x",
        "property float y",
        "property float z",
        "property uchar red",
        "property uchar green",
        "property uchar blue",
    ]
    assert len(body) == 7 * 15  # packed: 3 floats + 3 bytes


def test_float_colours_are_scaled_clipped_and_rounded(tmp_path):
    path = tmp_path / "c.ply"
    write_ply(
        path,
        torch.zeros(4, 3),
        torch.tensor(
            [[0.0, 0.5, 1.0], [-1.0, 2.0, 0.2], [0.999, 0.001, 0.5], [float("nan"), 0, 0]]
        ),
    )
    _, rgb = read_ply(path)
    assert rgb.tolist() == [[0, 128, 255], [0, 255, 51], [255, 0, 128], [0, 0, 0]]


def test_empty_cloud(tmp_path):
    for binary in (True, False):
        path = tmp_path / f"e{binary}.ply"
        write_ply(path, torch.zeros(0, 3), torch.zeros(0, 3, dtype=torch.uint8), binary=binary)
        pts, rgb = read_ply(path)
        assert pts.shape == (0, 3) and rgb.shape == (0, 3)


def test_atomic_replace(tmp_path, monkeypatch):
    path = tmp_path / "c.ply"
    write_ply(path, torch.ones(3, 3))
    before = path.read_bytes()

    def boom(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(ply.os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        write_ply(path, torch.zeros(5, 3))
    assert path.read_bytes() == before  # the old file is untouched
    assert os.listdir(tmp_path) == ["c.ply"]  # and no temporary is left behind
    monkeypatch.undo()
    write_ply(path, torch.zeros(5, 3))
    assert read_ply(path)[0].shape == (5, 3)
    assert oct(os.stat(path).st_mode & 0o777) != oct(0o600)  # not mkstemp's private mode


def test_reads_foreign_files(tmp_path):
    # big endian, double coordinates, extra vertex properties, a face element after the vertices
    v = np.array(
        [(1.5, -2.0, 3.25, 7, 8, 9, 0.1)],
        dtype=[
            ("x", ">f8"),
            ("y", ">f8"),
            ("z", ">f8"),
            ("red", "u1"),
            ("green", "u1"),
            ("blue", "u1"),
            ("nx", ">f4"),
        ],
    )
    head = (
        "ply\nformat binary_big_endian 1.0\nobj_info x\nelement vertex 1\nproperty double x\nproperty double y\n"
        "property double z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nproperty float nx\n"
        "element face 1\nproperty list uchar int vertex_indices\nend_header\n"
    )
    path = tmp_path / "f.ply"
    path.write_bytes(
        head.encode() + v.tobytes() + bytes([3]) + np.array([0, 0, 0], ">i4").tobytes()
    )
    pts, rgb = read_ply(path)
    assert pts.tolist() == [[1.5, -2.0, 3.25]] and rgb.tolist() == [[7, 8, 9]]
    # ASCII with a scalar element before the vertices
    path.write_text(
        "ply\nformat ascii 1.0\nelement camera 1\nproperty float f\nelement vertex 2\nproperty "
        "float x\nproperty float y\nproperty float z\nend_header\n500\n1 2 3\n4 5 6\n"
    )
    pts, rgb = read_ply(path)
    assert pts.tolist() == [[1, 2, 3], [4, 5, 6]] and rgb is None


@pytest.mark.parametrize(
    "text, match",
    [
        ("hello\n", "not a PLY"),
        ("ply\nelement vertex 1\nproperty float x\nend_header\n", "format"),
        ("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n1\n", "x, y, z"),
        (
            "ply\nformat binary_little_endian 1.0\nelement vertex 9\nproperty float x\nproperty "
            "float y\nproperty float z\nend_header\n",
            "too short",
        ),
        ("ply\nformat ascii 1.0\nelement vertex 1\n", "end_header"),
    ],
)
def test_malformed_files(tmp_path, text, match):
    path = tmp_path / "bad.ply"
    path.write_text(text)
    with pytest.raises(PLYError, match=match):
        read_ply(path)


def test_errors(tmp_path):
    with pytest.raises(mvsgeom.ShapeError, match="points"):
        write_ply(tmp_path / "a.ply", torch.zeros(3, 2))
    with pytest.raises(mvsgeom.ShapeError, match="colors"):
        write_ply(tmp_path / "a.ply", torch.zeros(3, 3), torch.zeros(4, 3))
    assert not os.listdir(tmp_path)
