"""rescale_disparity (paper Eq. 3 read with (x, y, 1, d_s)) against the reference and geometry."""

from __future__ import annotations

import pytest
import reference as R
import torch
from conftest import assert_close, camera_leaves, cameras_from, grads_of, weighted_sum
from hypothesis import given, settings
from hypothesis import strategies as st
from kornia.geometry.camera import project_points, unproject_points
from kornia.geometry.linalg import inverse_transformation, transform_points

import mvsgeom.testing as mt
from mvsgeom import project_disparity, rescale_disparity

F64 = torch.float64


def _grid(H, W):
    ys, xs = torch.meshgrid(torch.arange(H, dtype=F64), torch.arange(W, dtype=F64), indexing="ij")
    return torch.stack([xs, ys], -1)


class TestRescaleDisparity:
    def test_smoke(self, two_view, device, dtype):
        s = two_view(0, src_size=(4, 7), dtype=dtype, device=device)
        d, m = rescale_disparity(s["disparity_src"], s["K_ref"], s["K_src"], s["src_T_ref"])
        assert d.dtype == dtype and d.device == m.device == s["K_ref"].device
        assert (
            d.shape == (1, 1, 4, 7)
            and m.shape == (1, 1, 4, 7)
            and m.dtype == torch.bool
            and m.all()
        )

    @pytest.mark.parametrize("B,size", [(1, (1, 1)), (2, (3, 5)), (3, (6, 2))])
    def test_cardinality(self, two_view, B, size, dtype, device):
        s = two_view(2, batch=B, src_size=size, dtype=dtype, device=device)
        d, m = rescale_disparity(s["disparity_src"], s["K_ref"], s["K_src"], s["src_T_ref"])
        assert d.shape == (B, 1, *size) and m.shape == (B, 1, *size) and d.dtype == dtype

    def test_exception(self, two_view, device):
        s = two_view(0, device=device)
        d, K, Ks, T = s["disparity_src"], s["K_ref"], s["K_src"], s["src_T_ref"]
        for name, call in {
            "disparity_src": lambda: rescale_disparity(d[:, 0], K, Ks, T),
            "K_ref": lambda: rescale_disparity(d, K[None], Ks, T),
            "K_src": lambda: rescale_disparity(d, K, Ks[:, :2], T),
            "src_T_ref": lambda: rescale_disparity(d, K, Ks, T[:, :3, :3]),
        }.items():
            with pytest.raises(ValueError, match=name):
                call()
        with pytest.raises(ValueError):
            rescale_disparity(torch.cat([d, d]), K, Ks, T)
        with pytest.raises(ValueError, match="disparity_src"):
            rescale_disparity(d.long(), K, Ks, T)

    @settings(max_examples=30)
    @given(rig=mt.camera_rigs(batch_size=2, different_sizes=True, max_side=9), data=st.data())
    def test_matches_reference(self, rig, data):
        K_ref, K_src, T = rig.pair(1)
        lo, hi = rig.planes(2, margin=2.0).unbind(1)
        t = data.draw(mt.images(2, 1, rig.sizes[1], lo=0.0, hi=1.0))
        d = data.draw(mt.holes(lo[:, None, None, None] + (hi - lo)[:, None, None, None] * t))
        got, want = rescale_disparity(d, K_ref, K_src, T), R.rescale_disparity(d, K_ref, K_src, T)
        assert torch.equal(got[1], want[1])
        assert_close(got[0], want[0])
        assert (got[0][~got[1]] == 0).all()

    @settings(max_examples=10)
    @given(rig=mt.camera_rigs(different_sizes=True, max_side=7), data=st.data())
    def test_gradients_match_reference(self, rig, data):
        K_ref, K_src, T = rig.pair(1)
        leaves = camera_leaves(K_ref, K_src, T)
        lo, hi = rig.planes(2).unbind(1)
        leaves["d"] = (
            lo + (hi - lo) * data.draw(mt.images(1, 1, rig.sizes[1], lo=0.0, hi=1.0))
        ).requires_grad_()
        g = []
        for fn in (rescale_disparity, R.rescale_disparity):
            out, _ = fn(leaves["d"], *cameras_from(leaves))
            g.append(grads_of(weighted_sum(out), leaves))
        for name in leaves:
            assert_close(g[0][name], g[1][name], 1e-8, name)

    def test_gradcheck(self, two_view):
        s = two_view(9, src_size=(3, 4))
        args = [
            s[k].clone().requires_grad_() for k in ("disparity_src", "K_ref", "K_src", "src_T_ref")
        ]
        assert torch.autograd.gradcheck(lambda *a: rescale_disparity(*a)[0], args)

    def test_translation_along_z(self):
        """Eq. 3 read with (x, y, 1, d_s): a source 1 unit ahead of the reference on its axis sees
        z_src = 1 / d_s, so z_ref = z_src + 1 at every pixel (the paper's (u, 1) gives 1 / (z + d))."""
        K = torch.tensor([[[30.0, 0, 3.7], [0, 28.0, 2.2], [0, 0, 1]]], dtype=F64)
        T = torch.eye(4, dtype=F64)[None].clone()
        T[0, 2, 3] = -1.0
        d = torch.tensor([0.5, 0.25, 0.1, 2.0], dtype=F64).reshape(1, 1, 2, 2)
        out, ok = rescale_disparity(d, K, K, T)
        assert ok.all()
        assert_close(out, 1 / (1 / d + 1), 1e-12)

    @settings(max_examples=30)
    @given(
        scene=mt.piecewise_planar_scenes(
            mt.camera_rigs(batch_size=2, different_sizes=True, max_side=9)
        )
    )
    def test_exact_scene_is_reference_frame_disparity(self, scene):
        """On an exact scene, d*_src is 1 / z_ref of the 3-D point each source pixel sees."""
        K_ref, K_src, T = scene.rig.pair(1)
        out, ok = rescale_disparity(scene.disparity[1], K_ref, K_src, T)
        X, seen = scene.points(1)  # (B, Hs, Ws, 3) world points
        ref_T_world = scene.rig.cam_T_world[:, 0]
        z = transform_points(ref_T_world[:, None], X.flatten(1, 2)).reshape(X.shape)[..., 2]
        valid = seen & (z > 0)
        assert torch.equal(ok[:, 0], valid)
        assert_close(out[:, 0][valid], 1 / z[valid], 1e-9)

    @settings(max_examples=30)
    @given(rig=mt.camera_rigs(batch_size=2, different_sizes=True, max_side=9), data=st.data())
    def test_round_trip_src_ref_src(self, rig, data):
        """src -> ref by rescale_disparity (and project_disparity with the roles swapped gives the
        same disparity and the reference pixel), ref -> src back through Kornia's
        unproject / transform / project: the source pixel and its disparity come back."""
        K_ref, K_src, T = rig.pair(1)
        Hs, Ws = rig.sizes[1]
        lo, hi = rig.planes(2).unbind(1)
        d_src = lo[:, None, None, None] + (hi - lo)[:, None, None, None] * data.draw(
            mt.images(2, 1, (Hs, Ws), lo=0.0, hi=1.0)
        )
        d_star, ok = rescale_disparity(d_src, K_ref, K_src, T)
        xy_ref, d_ref, front = project_disparity(d_src, K_src, K_ref, inverse_transformation(T))
        assert torch.equal(front, ok)
        assert_close(d_ref[ok], d_star[ok], 1e-12, "rescale vs swapped projection")
        pts = unproject_points(
            xy_ref.reshape(2, -1, 2),
            (1 / d_star.clamp_min(1e-12)).reshape(2, -1, 1),
            K_ref[:, None],
        )
        back = transform_points(T[:, None], pts)
        m = ok.reshape(2, -1)
        assert_close(
            project_points(back, K_src[:, None])[m],
            _grid(Hs, Ws).reshape(1, -1, 2).expand(2, -1, 2)[m],
            1e-9,
        )
        assert_close((1 / back[..., 2])[m], d_src.reshape(2, -1)[m], 1e-9)

    @settings(max_examples=30)
    @given(rig=mt.camera_rigs(batch_size=2, different_sizes=True, max_side=9), data=st.data())
    def test_round_trip_on_one_grid_without_rotation(self, rig, data):
        """Without rotation only ``1 + d t_z`` matters: rescaling there and back (inverse pose)
        on the same grid returns the map exactly, whatever the intrinsics."""
        K_ref, K_src, T = rig.pair(1)
        T = T.clone()
        T[:, :3, :3] = torch.eye(3, dtype=F64)
        lo, hi = rig.planes(2).unbind(1)
        d = data.draw(
            mt.holes(
                lo[:, None, None, None]
                + (hi - lo)[:, None, None, None]
                * data.draw(mt.images(2, 1, rig.sizes[1], lo=0.0, hi=1.0))
            )
        )
        there, ok1 = rescale_disparity(d, K_ref, K_src, T)
        back, ok2 = rescale_disparity(there, K_src, K_ref, inverse_transformation(T))
        assert torch.equal(ok1, ok2)
        assert_close(back[ok2], d[ok2], 1e-12)
