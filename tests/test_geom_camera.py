"""relative_pose, scale_intrinsics, disparity_planes, disparity_planes_from_depth."""

from __future__ import annotations

import pytest
import reference as R
import torch
import torch.nn.functional as F
from conftest import assert_close
from hypothesis import given, settings
from hypothesis import strategies as st

import mvsgeom.testing as mt
from mvsgeom import disparity_planes, disparity_planes_from_depth, relative_pose, scale_intrinsics

F64 = torch.float64


class TestRelativePose:
    @settings(max_examples=30)
    @given(rig=mt.camera_rigs(num_views=3, batch_size=2))
    def test_matches_reference(self, rig, device):
        T = rig.cam_T_world.to(device)
        for n in (1, 2):
            got = relative_pose(T[:, 0], T[:, n]).cpu()
            assert_close(got, R.relative_pose(rig.cam_T_world[:, 0], rig.cam_T_world[:, n]), 1e-12)
            assert_close(got, rig.relative_pose(n), 1e-12)
        # leading dims: (B, V, 4, 4) at once
        all_views = relative_pose(T[:, :1].expand(-1, 3, -1, -1), T)
        assert_close(all_views[:, 0].cpu(), torch.eye(4, dtype=F64).expand(2, 4, 4), 1e-12)

    def test_smoke(self, device, dtype):
        a = torch.eye(4, dtype=dtype, device=device)[None].clone()
        b = a.clone()
        b[0, :3, 3] = torch.tensor([0.5, -1.0, 2.0])
        got = relative_pose(a, b)
        assert got.dtype == dtype and got.device == a.device and torch.equal(got, b)

    def test_gradcheck(self, device):
        a = R.pose_from_params(
            torch.tensor([[0.1, 0.2, -0.3]], dtype=F64), torch.tensor([[0.5, 0.0, 1.0]], dtype=F64)
        ).to(device)
        b = R.pose_from_params(
            torch.tensor([[-0.2, 0.1, 0.05]], dtype=F64), torch.tensor([[0.0, 0.3, 1.5]], dtype=F64)
        ).to(device)
        assert torch.autograd.gradcheck(relative_pose, (a.requires_grad_(), b.requires_grad_()))

    def test_exception(self, device):
        T = torch.eye(4, device=device)[None]
        for a, b in ((T, T[:, :3]), (T, torch.cat([T, T])), (T[:, :3, :3], T[:, :3, :3])):
            with pytest.raises(ValueError, match="T_world"):
                relative_pose(a, b)


class TestScaleIntrinsics:
    @settings(max_examples=30)
    @given(
        K=mt.intrinsics((8, 12), batch_size=2, skew=True),
        sx=st.sampled_from([0.25, 0.5, 2.0, 1 / 3]),
        sy=st.sampled_from([None, 0.5]),
    )
    def test_matches_area_rule(self, K, sx, sy):
        assert_close(scale_intrinsics(K, sx, sy), R.scale_intrinsics(K, sx, sy), 1e-12)

    @settings(max_examples=20)
    @given(scene=mt.planar_scenes(mt.camera_rigs(num_views=1, size=(8, 12))))
    def test_agrees_with_interpolate_on_a_plane(self, scene):
        """A plane's disparity is affine in the pixel: F.interpolate (align_corners=False, the
        area rule) of the full map equals the exact map rendered with the scaled intrinsics."""
        K, T = scene.rig.K[:, 0], scene.rig.cam_T_world[:, 0]
        full = scene.disparity[0]
        half = F.interpolate(full, scale_factor=0.5, mode="bilinear", align_corners=False)
        want, _ = mt.exact_disparity(scale_intrinsics(K, 0.5), T, (4, 6), scene.planes)
        if (full > 0).all():
            assert_close(half, want, 1e-9)
        pooled = F.avg_pool2d(full, 2)
        if (full > 0).all():
            assert_close(pooled, want, 1e-9)

    def test_kornia_trap_is_avoided(self, device, dtype):
        """c' = s (c + 0.5) - 0.5, not s c (PinholeCamera.scale)."""
        K = torch.tensor(
            [[[100.0, 0, 63.5], [0, 100.0, 47.5], [0, 0, 1]]], dtype=dtype, device=device
        )
        out = scale_intrinsics(K, 0.25)
        assert out.dtype == dtype and out.device == K.device
        assert_close(out[0, :2, 2].cpu(), torch.tensor([15.5, 11.5], dtype=dtype), 1e-12)

    def test_gradcheck_and_exception(self, device):
        K = torch.tensor(
            [[[10.0, 0.1, 3.0], [0, 11.0, 2.0], [0, 0, 1]]],
            dtype=F64,
            device=device,
            requires_grad=True,
        )
        assert torch.autograd.gradcheck(lambda k: scale_intrinsics(k, 0.5, 0.25), (K,))
        with pytest.raises(ValueError, match="K"):
            scale_intrinsics(K[:, :2], 0.5)
        with pytest.raises(ValueError, match="scale"):
            scale_intrinsics(K, 0.0)


class TestPlanes:
    @settings(max_examples=30)
    @given(
        d_min=st.floats(0.0, 2.0),
        interval=st.floats(1e-3, 1.0),
        num=st.integers(1, 40),
        batch=st.booleans(),
    )
    def test_disparity_planes(self, d_min, interval, num, batch):
        if batch:
            dm, iv = (
                torch.tensor([d_min, d_min + 1], dtype=F64),
                torch.tensor([interval, 2 * interval], dtype=F64),
            )
            got = disparity_planes(dm, iv, num)
            assert_close(got, R.disparity_planes(dm, iv, num, batch=2), 1e-12)
        else:
            got = disparity_planes(d_min, interval, num)
            assert got.shape == (1, num)
            assert_close(got.double(), R.disparity_planes(d_min, interval, num), 1e-6)

    @settings(max_examples=30)
    @given(near=st.floats(0.1, 10.0), ratio=st.floats(1.01, 100.0), num=st.integers(2, 40))
    def test_disparity_planes_from_depth(self, near, ratio, num):
        zn, zf = (
            torch.tensor([near, 2 * near], dtype=F64),
            torch.tensor([near * ratio, 2 * near * ratio], dtype=F64),
        )
        got = disparity_planes_from_depth(zn, zf, num)
        assert_close(got, R.disparity_planes_from_depth(zn, zf, num, batch=2), 1e-12)
        assert (got[:, 1:] > got[:, :-1]).all()
        assert_close(got[:, 0], 1 / zf, 1e-12)
        assert_close(got[:, -1], 1 / zn, 1e-12)

    def test_smoke(self, device, dtype):
        d = disparity_planes(torch.tensor([0.1, 0.2], dtype=dtype, device=device), 0.05, 4)
        p = disparity_planes_from_depth(torch.tensor([1.0], dtype=dtype, device=device), 4.0, 4)
        assert d.shape == (2, 4) and p.shape == (1, 4)
        assert d.dtype == p.dtype == dtype and d.device == p.device == torch.device(device)
        assert_close(p.cpu(), torch.tensor([[0.25, 0.5, 0.75, 1.0]], dtype=dtype), 1e-6)

    def test_plane_at_infinity_and_gradients(self, device):
        p = disparity_planes_from_depth(1.0, float("inf"), 3)
        assert p[0, 0] == 0 and torch.isfinite(p).all()
        dm = torch.tensor([0.1], dtype=F64, device=device, requires_grad=True)
        iv = torch.tensor([0.05], dtype=F64, device=device, requires_grad=True)
        assert torch.autograd.gradcheck(lambda a, b: disparity_planes(a, b, 4), (dm, iv))
        zn = torch.tensor([1.0, 2.0], dtype=F64, device=device, requires_grad=True)
        zf = torch.tensor([3.0, 9.0], dtype=F64, device=device, requires_grad=True)
        assert torch.autograd.gradcheck(lambda a, b: disparity_planes_from_depth(a, b, 5), (zn, zf))

    def test_exception(self):
        with pytest.raises(ValueError, match="num"):
            disparity_planes(0.1, 0.1, 0)
        with pytest.raises(ValueError, match="num"):
            disparity_planes_from_depth(1.0, 2.0, 1)
        with pytest.raises(ValueError):
            disparity_planes(torch.zeros(2), torch.ones(3), 4)
