"""project_disparity: the one projection of docs/conventions.md, against the loop reference and Kornia."""

from __future__ import annotations

import pytest
import reference as R
import torch
from conftest import assert_close, camera_leaves, cameras_from, grads_of, weighted_sum
from hypothesis import given, settings
from hypothesis import strategies as st
from kornia.geometry.camera import project_points, unproject_points
from kornia.geometry.linalg import transform_points

import mvsgeom
import mvsgeom.testing as mt
from mvsgeom import project_disparity

F64 = torch.float64


def _to(device, *tensors):
    return [x.to(device) for x in tensors]


def _cpu(out):
    return tuple(x.cpu() for x in out)


def _compare(got, want, tol=1e-9):
    xy, ds, front = got
    xy_r, ds_r, front_r = want
    assert front.dtype == torch.bool
    assert torch.equal(front, front_r), "in_front masks differ"
    assert_close(xy, xy_r, tol, "xy")
    assert_close(ds, ds_r, tol, "disparity_src")


class TestProjectDisparity:
    def test_smoke(self, two_view, device, dtype):
        s = two_view(0, dtype=dtype, device=device)
        xy, ds, front = project_disparity(
            s["planes"], s["K_ref"], s["K_src"], s["src_T_ref"], size=(5, 6)
        )
        assert (
            xy.shape == (1, 3, 5, 6, 2) and ds.shape == (1, 3, 5, 6) and front.shape == (1, 3, 5, 6)
        )
        assert xy.dtype == dtype and ds.dtype == dtype and front.dtype == torch.bool
        assert xy.device == ds.device == front.device == s["planes"].device
        assert front.all()

    @pytest.mark.parametrize("B,D,H,W", [(1, 1, 1, 1), (2, 3, 4, 5), (3, 2, 7, 2)])
    @pytest.mark.parametrize("per_pixel", [False, True])
    def test_cardinality(self, two_view, B, D, H, W, per_pixel, dtype, device):
        s = two_view(1, batch=B, size=(H, W), num_planes=D, dtype=dtype, device=device)
        d = (
            s["planes"][:, :, None, None].expand(B, D, H, W).contiguous()
            if per_pixel
            else s["planes"]
        )
        kw = {} if per_pixel else {"size": (H, W)}
        xy, ds, front = project_disparity(d, s["K_ref"], s["K_src"], s["src_T_ref"], **kw)
        assert (
            xy.shape == (B, D, H, W, 2) and ds.shape == (B, D, H, W) and front.shape == (B, D, H, W)
        )
        assert xy.dtype == dtype and ds.dtype == dtype

    def test_exception(self, two_view, device):
        s = two_view(0, device=device)
        K, Ks, T, p = s["K_ref"], s["K_src"], s["src_T_ref"], s["planes"]
        cases = {
            "disparity": [lambda: project_disparity(p[0], K, Ks, T, size=(5, 6)),
                          lambda: project_disparity(p[:, :, None], K, Ks, T, size=(5, 6))],
            "K_ref": [lambda: project_disparity(p, K[:, :2], Ks, T, size=(5, 6))],
            "K_src": [lambda: project_disparity(p, K, torch.cat([Ks, Ks]), T, size=(5, 6))],
            "src_T_ref": [lambda: project_disparity(p, K, Ks, T[:, :3], size=(5, 6))],
            "size": [lambda: project_disparity(p, K, Ks, T)],
        }  # fmt: skip
        for name, calls in cases.items():
            for call in calls:
                with pytest.raises(ValueError, match=name):
                    call()
        with pytest.raises(ValueError, match="disparity"):
            project_disparity(p.long(), K, Ks, T, size=(5, 6))
        with pytest.raises(ValueError):
            project_disparity(p.float(), K, Ks, T, size=(5, 6))  # mixed dtypes

    def test_shape_error_names_shapes(self, two_view):
        s = two_view(0)
        with pytest.raises(mvsgeom.ShapeError, match=r"K_ref.*3, 4"):
            project_disparity(
                s["planes"],
                torch.zeros(1, 3, 4, dtype=F64),
                s["K_src"],
                s["src_T_ref"],
                size=(5, 6),
            )

    @settings(max_examples=25)
    @given(
        rig=mt.camera_rigs(batch_size=2, max_side=7),
        D=st.integers(1, 3),
        per_pixel=st.booleans(),
        data=st.data(),
    )
    def test_matches_reference(self, rig, D, per_pixel, data, device):
        K_ref, K_src, T = rig.pair(1)
        H, W = rig.sizes[0]
        planes = rig.planes(D, margin=1.5)
        if per_pixel:
            d = data.draw(
                mt.holes(planes[:, :, None, None] * torch.linspace(0.8, 1.2, W, dtype=F64))
            )
            _compare(
                _cpu(project_disparity(*_to(device, d, K_ref, K_src, T))),
                R.project_disparity(d, K_ref, K_src, T),
            )
        else:
            _compare(
                _cpu(project_disparity(*_to(device, planes, K_ref, K_src, T), size=(H, W))),
                R.project_disparity(planes, K_ref, K_src, T, size=(H, W)),
            )

    @settings(max_examples=10)
    @given(rig=mt.camera_rigs(max_side=6))
    def test_gradients_match_reference(self, rig):
        K_ref, K_src, T = rig.pair(1)
        H, W = rig.sizes[0]
        leaves = camera_leaves(K_ref, K_src, T)
        leaves["d"] = (
            rig.planes(2)[:, :, None, None]
            * torch.linspace(0.9, 1.1, H * W, dtype=F64).reshape(H, W)
        ).requires_grad_()
        out = []
        for fn in (project_disparity, R.project_disparity):
            xy, ds, _ = fn(leaves["d"], *cameras_from(leaves))
            out.append(grads_of(weighted_sum(xy, 1) + weighted_sum(ds, 2), leaves))
        for name in leaves:
            assert_close(out[0][name], out[1][name], 1e-8, name)

    def test_gradcheck(self, two_view, device):
        s = two_view(3, size=(3, 4), num_planes=2, device=device)
        d = (
            s["planes"][:, :, None, None] + 0.01 * torch.rand(1, 2, 3, 4, dtype=F64).to(device)
        ).requires_grad_()
        Kr, Ks, T = (s[k].clone().requires_grad_() for k in ("K_ref", "K_src", "src_T_ref"))

        def f(d, Kr, Ks, T):
            xy, ds, _ = project_disparity(d, Kr, Ks, T)
            return xy, ds

        assert torch.autograd.gradcheck(f, (d, Kr, Ks, T))
        planes = s["planes"].clone().requires_grad_()
        assert torch.autograd.gradcheck(
            lambda p: project_disparity(p, Kr, Ks, T, size=(3, 4))[0], (planes,)
        )

    @settings(max_examples=40)
    @given(rig=mt.camera_rigs(batch_size=2, different_sizes=True, max_side=9), data=st.data())
    def test_equals_kornia_unproject_transform_project(self, rig, data):
        """For d > 0: pixel -> 3-D point at depth 1/d -> source frame -> source pixel (Kornia)."""
        K_ref, K_src, T = rig.pair(1)
        H, W = rig.sizes[0]
        D = 3
        planes = rig.planes(D)
        d = planes[:, :, None, None] * torch.linspace(0.7, 1.3, W, dtype=F64)  # (B, D, 1, W) -> map
        d = d.expand(2, D, H, W).contiguous()
        xy, ds, front = project_disparity(d, K_ref, K_src, T)
        ys, xs = torch.meshgrid(
            torch.arange(H, dtype=F64), torch.arange(W, dtype=F64), indexing="ij"
        )
        pix = torch.stack([xs, ys], -1).reshape(1, 1, H * W, 2).expand(2, D, H * W, 2)
        B = 2
        pts = unproject_points(pix.reshape(B, -1, 2), (1 / d).reshape(B, -1, 1), K_ref[:, None])
        pts_src = transform_points(T[:, None], pts)
        z = pts_src[..., 2]
        uv = project_points(pts_src, K_src[:, None])
        assert torch.equal(front.reshape(B, -1), z > 0)
        ok = z > 1e-6
        assert_close(xy.reshape(B, -1, 2)[ok], uv[ok], 1e-9, "xy vs kornia")
        assert_close(ds.reshape(B, -1)[ok], 1 / z[ok], 1e-9, "disparity_src vs kornia 1/z")

    @settings(max_examples=25)
    @given(rig=mt.camera_rigs(max_side=9))
    def test_plane_at_infinity_is_rotation_only(self, rig):
        """d = 0: the source pixel is the rotated ray's projection (no translation), d_src = 0."""
        K_ref, K_src, T = rig.pair(1)
        H, W = rig.sizes[0]
        xy, ds, front = project_disparity(
            torch.zeros(1, 1, dtype=F64), K_ref, K_src, T, size=(H, W)
        )
        ys, xs = torch.meshgrid(
            torch.arange(H, dtype=F64), torch.arange(W, dtype=F64), indexing="ij"
        )
        pix = torch.stack([xs, ys], -1).reshape(1, -1, 2)
        rays = unproject_points(pix, torch.ones(1, H * W, 1, dtype=F64), K_ref[:, None])
        rot = T.clone()
        rot[:, :3, 3] = 0
        r_src = transform_points(rot[:, None], rays)
        ok = r_src[..., 2] > 1e-6
        assert torch.equal(front.reshape(1, -1), r_src[..., 2] > 0)
        assert_close(xy.reshape(1, -1, 2)[ok], project_points(r_src, K_src[:, None])[ok], 1e-9)
        assert (ds == 0).all()

    @settings(max_examples=25)
    @given(rig=mt.camera_rigs(batch_size=2, max_side=8))
    def test_planes_equal_constant_maps(self, rig, device):
        K_ref, K_src, T = _to(device, *rig.pair(1))
        H, W = rig.sizes[0]
        planes = rig.planes(4).to(device)
        a = project_disparity(planes, K_ref, K_src, T, size=(H, W))
        b = project_disparity(
            planes[:, :, None, None].expand(2, 4, H, W).contiguous(), K_ref, K_src, T
        )
        _compare(a, b, 1e-12)

    @settings(max_examples=25)
    @given(rig=mt.near_identity_rigs(max_perturbation=0.0, batch_size=2))
    def test_identity_pose_returns_grid(self, rig, device):
        K_ref, K_src, T = _to(device, *rig.pair(1))
        H, W = rig.sizes[0]
        planes = torch.cat([torch.zeros(2, 1, dtype=F64), rig.planes(3)], 1).to(device)
        xy, ds, front = project_disparity(planes, K_ref, K_src, T, size=(H, W))
        ys, xs = torch.meshgrid(
            torch.arange(H, dtype=F64, device=device),
            torch.arange(W, dtype=F64, device=device),
            indexing="ij",
        )
        grid = torch.stack([xs, ys], -1).expand_as(xy)
        assert front.all()
        assert_close(xy, grid, 1e-12)
        assert_close(ds, planes[:, :, None, None].expand_as(ds), 1e-12)

    def test_invalid_hypotheses_are_masked_zero(self, two_view, device, dtype):
        s = two_view(0, size=(2, 3), num_planes=1, dtype=dtype, device=device)
        d = torch.tensor(
            [[[[0.3, -0.1, float("nan")], [float("inf"), 0.0, float("-inf")]]]],
            dtype=dtype,
            device=device,
            requires_grad=True,
        )
        xy, ds, front = project_disparity(d, s["K_ref"], s["K_src"], s["src_T_ref"])
        bad = torch.tensor([[[[False, True, True], [True, False, True]]]], device=device)
        assert not front[bad].any() and front[~bad].all()
        assert (xy[bad] == 0).all() and (ds[bad] == 0).all()
        (xy.sum() + ds.sum()).backward()
        assert torch.isfinite(d.grad).all() and (d.grad[bad] == 0).all()
