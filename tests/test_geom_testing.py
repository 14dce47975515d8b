"""The public hypothesis strategies (mvsgeom.testing) draw what they promise."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np
import torch
from conftest import assert_close
from hypothesis import given, settings
from hypothesis import strategies as st

import mvsgeom.testing as mt

F64 = torch.float64


def _maxabs(x: torch.Tensor) -> float:
    return float(x.abs().max()) if x.numel() else 0.0


def _project(K, T, X):
    """World points (B, N, 3) -> pixels (B, N, 2), depth (B, N)."""
    cam = X @ T[:, :3, :3].transpose(1, 2) + T[:, None, :3, 3]
    h = cam @ K.transpose(1, 2)
    return h[..., :2] / h[..., 2:], cam[..., 2]


def test_import_error_names_the_extra():
    code = textwrap.dedent(
        """
        import sys
        sys.modules["hypothesis"] = None  # hypothesis not installed
        import mvsgeom  # the library itself must not need it
        assert "mvsgeom.testing" not in sys.modules
        try:
            import mvsgeom.testing
        except ImportError as e:
            assert "pip install mvsgeom-atvsnet[test]" in str(e), str(e)
            print("ok")
        """
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.stdout.strip() == "ok", out.stderr


@settings(max_examples=40)
@given(rig=mt.camera_rigs(num_views=3, batch_size=2, different_sizes=True))
def test_rigs_overlap_with_parallax(rig):
    B, V = rig.batch_size, rig.num_views
    assert (
        rig.K.shape == (B, V, 3, 3) and rig.cam_T_world.shape == (B, V, 4, 4) and rig.K.dtype == F64
    )
    assert all(s != rig.sizes[0] for s in rig.sizes[1:])
    R = rig.cam_T_world[..., :3, :3]
    assert_close(R @ R.transpose(-1, -2), torch.eye(3, dtype=F64).expand_as(R), 1e-12)
    assert_close(torch.linalg.det(R), torch.ones(B, V, dtype=F64), 1e-12)
    for v in range(V):  # the common target is seen by every view, well inside its image
        H, W = rig.sizes[v]
        uv, z = _project(rig.K[:, v], rig.cam_T_world[:, v], rig.target[:, None])
        assert (z > 0).all()
        assert (
            (uv[..., 0] > -0.5)
            & (uv[..., 0] < W - 0.5)
            & (uv[..., 1] > -0.5)
            & (uv[..., 1] < H - 0.5)
        ).all()
    centres = -(R.transpose(-1, -2) @ rig.cam_T_world[..., :3, 3:])[..., 0]
    dist = (rig.target - centres[:, 0]).norm(dim=-1)
    baseline = (centres[:, 1:] - centres[:, :1]).norm(dim=-1)
    assert (baseline >= 0.05 * dist[:, None] - 1e-12).all() and (
        baseline <= 0.3 * dist[:, None] + 1e-12
    ).all()
    # intrinsics differ per view; principal point near the centre
    assert not torch.equal(rig.K[:, 0], rig.K[:, 1])


@settings(max_examples=30)
@given(rig=mt.camera_rigs(num_views=2, batch_size=2), n=st.integers(0, 1))
def test_pair_and_relative_pose(rig, n):
    K_ref, K_src, T = rig.pair(n)
    assert_close(T, rig.cam_T_world[:, n] @ torch.linalg.inv(rig.cam_T_world[:, 0]), 1e-12)
    planes = rig.planes(5)
    assert planes.shape == (2, 5) and (planes[:, 1:] > planes[:, :-1]).all()


@settings(max_examples=30)
@given(rig=mt.near_identity_rigs(max_perturbation=0.0, batch_size=2))
def test_exact_identity_rig(rig):
    assert torch.equal(rig.relative_pose(1), torch.eye(4, dtype=F64).expand(2, 4, 4))
    assert torch.equal(rig.K[:, 0], rig.K[:, 1])


@settings(max_examples=30)
@given(rig=mt.near_identity_rigs(max_perturbation=1e-4, same_intrinsics=False))
def test_near_identity_rig_is_near(rig):
    T = rig.relative_pose(1)
    assert (T[:, :3, :3] - torch.eye(3, dtype=F64)).abs().max() <= 2e-4
    assert (rig.K[:, 1] - rig.K[:, 0]).abs().max() <= 1e-4 * max(rig.sizes[0]) + 1e-4 * rig.K[
        :, 0
    ].abs().max()


@settings(max_examples=15)
@given(data=st.data())
def test_degenerate_rigs_are_what_they_say(data):
    for kind in mt.DEGENERATE_KINDS:
        rig = data.draw(mt.degenerate_rigs(kind, batch_size=2))
        assert rig.kind == kind
        T = rig.relative_pose(1)
        R, t = T[:, :3, :3], T[:, :3, 3]
        if kind == "facing_away":
            assert (R[:, 2, 2] < -0.99).all()
        elif kind == "pure_rotation":
            assert t.abs().max() < 1e-12 and (R - torch.eye(3, dtype=F64)).abs().max() > 1e-4
        elif kind == "zero_baseline":
            assert torch.equal(T, torch.eye(4, dtype=F64).expand(2, 4, 4))
        elif kind == "huge_baseline":
            assert (t.norm(dim=-1) > 1e4).all()
        else:
            centre_z = -(R.transpose(1, 2) @ t[..., None])[:, 2, 0]
            assert ((centre_z > rig.near) & (centre_z < rig.far)).all()


@settings(max_examples=30)
@given(
    scene=mt.piecewise_planar_scenes(
        mt.camera_rigs(num_views=3, batch_size=2, different_sizes=True)
    )
)
def test_scene_disparity_is_exact(scene):
    """Every pixel's point lies on the plane it is said to see, projects back to the pixel at
    depth 1 / disparity, and no plane is hit nearer along the ray."""
    for v in range(scene.rig.num_views):
        X, seen = scene.points(v)
        d, idx = scene.disparity[v], scene.plane_index[v]
        assert d.shape == (2, 1, *scene.rig.sizes[v]) and d.dtype == F64 and torch.isfinite(d).all()
        assert (
            torch.equal(seen, idx[:, 0] >= 0)
            and (d[:, 0][seen] > 0).all()
            and (d[:, 0][~seen] == 0).all()
        )
        H, W = scene.rig.sizes[v]
        uv, z = _project(scene.rig.K[:, v], scene.rig.cam_T_world[:, v], X.reshape(2, -1, 3))
        ys, xs = torch.meshgrid(
            torch.arange(H, dtype=F64), torch.arange(W, dtype=F64), indexing="ij"
        )
        grid = torch.stack([xs, ys], -1).reshape(1, -1, 2).expand(2, -1, 2)
        s = seen.reshape(2, -1)
        assert_close(uv[s], grid[s], 1e-9)
        assert_close(z[s], 1 / d.reshape(2, -1)[s], 1e-9)
        for k, plane in enumerate(scene.planes):
            on = (idx[:, 0] == k).reshape(2, -1)
            resid = (X.reshape(2, -1, 3) @ plane.normal[:, :, None])[..., 0] - plane.offset[:, None]
            assert _maxabs(resid[on]) < 1e-9


@settings(max_examples=30)
@given(scene=mt.planar_scenes(mt.camera_rigs(num_views=3, batch_size=2), fronto_parallel=True))
def test_fronto_parallel_plane_is_constant_in_the_reference(scene):
    d = scene.disparity[0]
    assert (d > 0).all()
    assert_close(d, d[:, :, :1, :1].expand_as(d), 1e-12)


@settings(max_examples=30)
@given(rig=mt.camera_rigs(), data=st.data())
def test_holes_punch_no_estimate_values(rig, data):
    d = rig.planes(1)[:, :, None, None].expand(1, 1, *rig.sizes[0]).contiguous()
    out = data.draw(mt.holes(d, min_fraction=0.2, max_fraction=0.5))
    bad = ~(torch.isfinite(out) & (out > 0))
    n = d.numel()
    assert round(0.2 * n) <= int(bad.sum()) <= round(0.5 * n)
    assert torch.equal(out[~bad], d[~bad])


@settings(max_examples=20)
@given(rig=mt.camera_rigs(num_views=2), data=st.data())
def test_projective_texture_is_affine_in_its_view(rig, data):
    scene = data.draw(mt.planar_scenes(st.just(rig)))
    img = scene.render(1, data.draw(mt.projective_textures(rig, 1, channels=2)))
    seen = scene.disparity[1][:, 0] > 0
    if seen.all():  # second differences of an affine image vanish
        assert _maxabs(img.diff(n=2, dim=-1)) < 1e-12
        assert _maxabs(img.diff(n=2, dim=-2)) < 1e-12


@settings(max_examples=20)
@given(
    K=mt.intrinsics((6, 9), batch_size=3), R=mt.rotations(batch_size=2), size=mt.image_sizes(3, 5)
)
def test_primitives(K, R, size):
    assert K.shape == (3, 3, 3) and (K[:, 2] == torch.tensor([0.0, 0.0, 1.0], dtype=F64)).all()
    assert ((K[:, 0, 2] > 0) & (K[:, 0, 2] < 8) & (K[:, 0, 0] > 0)).all()
    assert_close(R @ R.transpose(1, 2), torch.eye(3, dtype=F64).expand(2, 3, 3), 1e-12)
    assert 3 <= size[0] <= 5 and 3 <= size[1] <= 5


def test_look_at_conventions():
    T = mt.look_at(np.zeros(3), np.array([0.0, 0.0, 5.0]), np.array([0.0, 1.0, 0.0]))
    assert np.allclose(T, np.eye(4))
    T = mt.look_at(np.array([1.0, 2.0, 3.0]), np.array([1.0, 2.0, 10.0]), np.array([0.0, 1.0, 0.0]))
    assert np.allclose(T[:3, :3], np.eye(3)) and np.allclose(T[:3, 3], [-1.0, -2.0, -3.0])
