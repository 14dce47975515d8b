"""warp_by_disparity against the loop reference, plane_sweep, and exact scenes."""

from __future__ import annotations

import pytest
import reference as R
import torch
from conftest import assert_close, camera_leaves, cameras_from, grads_of, weighted_sum
from hypothesis import assume, given, settings
from hypothesis import strategies as st

import mvsgeom.testing as mt
from mvsgeom import plane_sweep, warp_by_disparity

F64 = torch.float64


def _to(device, *tensors):
    return [x.to(device) for x in tensors]


def _check(got, want, tol=1e-9):
    (w, m), (wr, mr) = got, want
    assert m.dtype == torch.bool and m.shape == mr.shape
    assert torch.equal(m, mr), f"masks differ at {(m != mr).nonzero()[:5].tolist()}"
    assert_close(w, wr, tol, "warped")
    assert (w * ~m == 0).all()


class TestWarpByDisparity:
    def test_smoke(self, two_view, device, dtype):
        s = two_view(0, src_size=(7, 4), dtype=dtype, device=device)
        w, m = warp_by_disparity(
            s["src"], s["disparity_ref"], s["K_ref"], s["K_src"], s["src_T_ref"]
        )
        assert w.shape == (1, 2, 5, 6) and m.shape == (1, 1, 5, 6) and m.dtype == torch.bool
        assert w.dtype == dtype and w.device == m.device == s["src"].device and m.any()

    @pytest.mark.parametrize(
        "B,C,size,src_size",
        [(1, 1, (1, 1), (2, 2)), (2, 3, (4, 5), (6, 3)), (3, 2, (2, 9), (2, 9))],
    )
    @pytest.mark.parametrize("mode", ["bilinear", "nearest"])
    def test_cardinality(self, two_view, B, C, size, src_size, mode, dtype, device):
        s = two_view(1, batch=B, size=size, src_size=src_size, dtype=dtype, device=device)
        src = torch.randn(B, C, *src_size, dtype=dtype, device=device)
        w, m = warp_by_disparity(
            src, s["disparity_ref"], s["K_ref"], s["K_src"], s["src_T_ref"], mode=mode
        )
        assert w.shape == (B, C, *size) and m.shape == (B, 1, *size) and w.dtype == dtype

    def test_exception(self, two_view, device):
        s = two_view(0, device=device)
        src, d, K, Ks, T = s["src"], s["disparity_ref"], s["K_ref"], s["K_src"], s["src_T_ref"]
        for name, call in {
            "src": lambda: warp_by_disparity(src[:, 0], d, K, Ks, T),
            "disparity_ref": lambda: warp_by_disparity(src, d.expand(1, 2, 5, 6), K, Ks, T),
            "K_ref": lambda: warp_by_disparity(src, d, K[:, :, :2], Ks, T),
            "K_src": lambda: warp_by_disparity(src, d, K, Ks[0], T),
            "src_T_ref": lambda: warp_by_disparity(src, d, K, Ks, T[..., :3]),
            "mode": lambda: warp_by_disparity(src, d, K, Ks, T, mode="area"),
        }.items():
            with pytest.raises(ValueError, match=name):
                call()
        with pytest.raises(ValueError, match="disparity_ref"):
            warp_by_disparity(src, d.int(), K, Ks, T)
        with pytest.raises(ValueError):
            warp_by_disparity(src, torch.cat([d, d]), K, Ks, T)  # batch mismatch

    @settings(max_examples=25)
    @given(
        rig=mt.camera_rigs(batch_size=2, different_sizes=True, max_side=8),
        mode=st.sampled_from(["bilinear", "nearest"]), data=st.data(),
    )  # fmt: skip
    def test_matches_reference(self, rig, mode, data, device):
        K_ref, K_src, T = rig.pair(1)
        src = data.draw(mt.images(2, 2, rig.sizes[1]))
        H, W = rig.sizes[0]
        lo, hi = rig.planes(2, margin=1.5).unbind(1)
        t = data.draw(mt.images(2, 1, (H, W), lo=0.0, hi=1.0))
        d = data.draw(mt.holes(lo[:, None, None, None] + (hi - lo)[:, None, None, None] * t))
        args = (src, d, K_ref, K_src, T)
        got = warp_by_disparity(*_to(device, *args), mode=mode)
        _check(tuple(x.cpu() for x in got), R.warp_by_disparity(*args, mode=mode))

    @settings(max_examples=10)
    @given(rig=mt.camera_rigs(different_sizes=True, max_side=7), data=st.data())
    def test_gradients_match_reference(self, rig, data):
        K_ref, K_src, T = rig.pair(1)
        leaves = camera_leaves(K_ref, K_src, T)
        leaves["src"] = data.draw(mt.images(1, 2, rig.sizes[1])).requires_grad_()
        lo, hi = rig.planes(2).unbind(1)
        t = data.draw(mt.images(1, 1, rig.sizes[0], lo=0.0, hi=1.0))
        leaves["d"] = (lo + (hi - lo) * t).requires_grad_()
        g = []
        for fn in (warp_by_disparity, R.warp_by_disparity):
            w, _ = fn(leaves["src"], leaves["d"], *cameras_from(leaves))
            g.append(grads_of(weighted_sum(w), leaves))
        for name in leaves:
            assert_close(g[0][name], g[1][name], 1e-8, name)

    @pytest.mark.parametrize("mode", ["bilinear", "nearest"])
    def test_gradcheck(self, two_view, mode, device):
        s = two_view(11, size=(3, 4), src_size=(5, 4), device=device)
        args = [
            s[k].clone().requires_grad_()
            for k in ("src", "disparity_ref", "K_ref", "K_src", "src_T_ref")
        ]
        assert torch.autograd.gradcheck(lambda *a: warp_by_disparity(*a, mode=mode)[0], args)

    @settings(max_examples=25)
    @given(rig=mt.camera_rigs(batch_size=2, different_sizes=True, max_side=8), data=st.data())
    def test_constant_map_equals_plane_sweep(self, rig, data, device):
        K_ref, K_src, T = _to(device, *rig.pair(1))
        src = data.draw(mt.images(2, 2, rig.sizes[1])).to(device)
        planes = rig.planes(3).to(device)
        sw, sm = plane_sweep(src, planes, K_ref, K_src, T, ref_size=rig.sizes[0])
        for i in range(3):
            d = planes[:, i, None, None, None].expand(2, 1, *rig.sizes[0])
            w, m = warp_by_disparity(src, d, K_ref, K_src, T)
            assert torch.equal(m[:, 0], sm[:, i])
            assert_close(w, sw[:, :, i], 1e-12)

    @settings(max_examples=30)
    @given(
        scene=mt.piecewise_planar_scenes(
            mt.camera_rigs(batch_size=2, different_sizes=True, max_side=10)
        ),
        data=st.data(),
    )
    def test_exact_scene_reproduces_reference_image(self, scene, data):
        """Texture affine in the source pixels: the warp by the exact disparity is exact where
        the source sees the same point (not occluded: same plane at the sampled pixels)."""
        rig = scene.rig
        tex = data.draw(mt.projective_textures(rig, view=1, channels=2))
        ref_img, src_img = scene.render(0, tex), scene.render(1, tex)
        K_ref, K_src, T = rig.pair(1)
        w, m = warp_by_disparity(src_img, scene.disparity[0], K_ref, K_src, T)
        # co-visible: the 4 source neighbours see the same plane as the reference pixel
        xy, _, ok = R.project_disparity(scene.disparity[0], K_ref, K_src, T)
        same = _same_plane_footprint(
            xy[:, 0], ok[:, 0] & m[:, 0], scene.plane_index[1], scene.plane_index[0][:, 0]
        )
        assume(bool(same.any()))  # a tiny drawn rig may share no unoccluded pixel
        err = (w - ref_img).abs().amax(1)
        assert err[same].max() < 1e-9, float(err[same].max())


def _same_plane_footprint(xy, ok, src_index, ref_index):
    """``(B, H, W)``: every bilinear neighbour of ``xy`` sees the plane the reference pixel sees."""
    B, H, W = ok.shape
    Hs, Ws = src_index.shape[-2:]
    out = torch.zeros(B, H, W, dtype=torch.bool)
    for b in range(B):
        for y in range(H):
            for x in range(W):
                if not ok[b, y, x]:
                    continue
                px, py = float(xy[b, y, x, 0]), float(xy[b, y, x, 1])
                x0, y0 = int(torch.floor(torch.tensor(px))), int(torch.floor(torch.tensor(py)))
                cols = [c for c in (x0, x0 + 1) if 0 <= c < Ws]
                rows = [r for r in (y0, y0 + 1) if 0 <= r < Hs]
                out[b, y, x] = all(
                    int(src_index[b, 0, r, c]) == int(ref_index[b, y, x])
                    for r in rows
                    for c in cols
                )
    return out


@pytest.mark.dtypes(torch.float16, torch.bfloat16)
def test_half_src_is_sampled_with_a_float32_grid_at_1024_wide(dtype, device):
    """A half-precision source is sampled exactly as its float32 copy (rounded to the dtype),
    by both warp_by_disparity and plane_sweep: a half grid at W=1024 would misplace samples."""
    g = torch.Generator().manual_seed(0)
    H, W = 64, 1024
    src = torch.rand(1, 2, H, W, generator=g).to(device)
    K = torch.tensor([[[800.0, 0, (W - 1) / 2], [0, 800.0, (H - 1) / 2], [0, 0, 1]]], device=device)
    T = torch.eye(4, device=device)[None].clone()
    T[0, 0, 3] = 0.1
    disp = torch.full((1, 1, H, W), 0.37, device=device)
    want, want_m = warp_by_disparity(src.to(dtype).float(), disp, K, K, T)
    got, m = warp_by_disparity(src.to(dtype), disp, K, K, T)
    assert got.dtype == dtype and torch.equal(m, want_m) and want_m.float().mean() > 0.5
    assert torch.isfinite(got).all() and torch.equal(got, want.to(dtype))
    planes = torch.tensor([[0.0, 0.37, 1.0]], device=device)
    sw, sm = plane_sweep(src.to(dtype), planes, K, K, T)
    sw32, sm32 = plane_sweep(src.to(dtype).float(), planes, K, K, T)
    assert torch.equal(sm, sm32) and torch.equal(sw, sw32.to(dtype))
    assert torch.equal(sw[:, :, 1], got)


@pytest.mark.parametrize("x", [-0.5, -0.25, 0.5, 2.5, 3.4999, 3.5])
def test_nearest_border_is_half_open_and_mask_agrees_with_value(x, device):
    """Nearest samples: in bounds iff -0.5 <= x < W - 0.5, rounded half to even; a sample
    the mask keeps is the pixel it rounds to (never a zero from outside), in both warps."""
    W = 4
    src = torch.arange(1.0, W + 1, dtype=F64, device=device).expand(1, 1, 3, W).contiguous()
    K = torch.tensor([[[10.0, 0, 0], [0, 10.0, 1.0], [0, 0, 1]]], dtype=F64, device=device)
    T = torch.eye(4, dtype=F64, device=device)[None].clone()
    T[0, 0, 3] = x / 10.0  # with d = 1 the reference pixel x=0 lands at source x
    disp = torch.ones(1, 1, 3, 1, dtype=F64, device=device)
    w, m = warp_by_disparity(src, disp, K, K, T, mode="nearest")
    one = torch.ones(1, 1, dtype=F64, device=device)
    s, sm = plane_sweep(src, one, K, K, T, ref_size=(3, 1), mode="nearest")
    inside = -0.5 <= x < W - 0.5
    assert bool(m.all()) == inside and bool(sm.all()) == inside
    want = float(round(x)) + 1 if inside else 0.0  # Python's round is half to even too
    assert torch.equal(w, torch.full_like(w, want)) and torch.equal(s[:, :, 0], w)
