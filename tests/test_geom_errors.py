"""photometric_error (Eq. 5) and geometric_error (Eq. 6) against the reference and exact scenes."""

from __future__ import annotations

import pytest
import reference as R
import torch
from conftest import assert_close, camera_leaves, cameras_from, grads_of, weighted_sum
from hypothesis import assume, given, settings
from hypothesis import strategies as st

import mvsgeom
import mvsgeom.testing as mt
from mvsgeom import geometric_error, photometric_error

F64 = torch.float64
MODES = ["nearest", "bilinear"]


def _to(device, *tensors):
    return [x.to(device) for x in tensors]


def _cpu(out):
    return tuple(x.cpu() for x in out)


def _map(rig, view, data, holes=True):
    lo, hi = rig.planes(2, margin=1.3).unbind(1)
    lo, hi = lo[:, None, None, None], hi[:, None, None, None]
    m = lo + (hi - lo) * data.draw(mt.images(rig.batch_size, 1, rig.sizes[view], lo=0.0, hi=1.0))
    return data.draw(mt.holes(m, max_fraction=0.3)) if holes else m


def _footprint_same_plane(xy, ok, src_index, ref_index, mode):
    """``(B, H, W)`` bool: the source pixels read at ``xy`` all see the reference pixel's plane."""
    B, H, W = ok.shape
    Hs, Ws = src_index.shape[-2:]
    out = torch.zeros(B, H, W, dtype=torch.bool)
    for b, y, x in ok.nonzero().tolist():
        px, py = float(xy[b, y, x, 0]), float(xy[b, y, x, 1])
        if mode == "nearest":
            cells = [(int(torch.tensor(py).round()), int(torch.tensor(px).round()))]
        else:
            x0, y0 = int(torch.tensor(px).floor()), int(torch.tensor(py).floor())
            cells = [(r, c) for r in (y0, y0 + 1) for c in (x0, x0 + 1)]
        cells = [(r, c) for r, c in cells if 0 <= r < Hs and 0 <= c < Ws]
        out[b, y, x] = bool(cells) and all(
            int(src_index[b, 0, r, c]) == int(ref_index[b, 0, y, x]) for r, c in cells
        )
    return out


class TestPhotometricError:
    def test_smoke(self, two_view, device, dtype):
        s = two_view(0, src_size=(7, 7), dtype=dtype, device=device)
        e, m = photometric_error(
            s["ref"], s["src"], s["disparity_ref"], s["K_ref"], s["K_src"], s["src_T_ref"]
        )
        assert (
            e.shape == (1, 2, 5, 6)
            and m.shape == (1, 1, 5, 6)
            and m.dtype == torch.bool
            and (e >= 0).all()
        )
        assert e.dtype == dtype and e.device == m.device == s["ref"].device

    @pytest.mark.parametrize("B,C,size,src_size", [(1, 1, (1, 1), (1, 1)), (2, 3, (4, 5), (5, 2))])
    @pytest.mark.parametrize("mode", MODES)
    def test_cardinality(self, two_view, B, C, size, src_size, mode, device):
        s = two_view(1, batch=B, size=size, src_size=src_size, device=device)
        ref = torch.randn(B, C, *size, dtype=F64, device=device)
        src = torch.randn(B, C, *src_size, dtype=F64, device=device)
        e, m = photometric_error(
            ref, src, s["disparity_ref"], s["K_ref"], s["K_src"], s["src_T_ref"], mode=mode
        )
        assert e.shape == (B, C, *size) and m.shape == (B, 1, *size)

    def test_exception(self, two_view, device):
        s = two_view(0, device=device)
        ref, src, d, K, Ks, T = (
            s[k] for k in ("ref", "src", "disparity_ref", "K_ref", "K_src", "src_T_ref")
        )
        # (a list: a dict literal's repeated "src" key silently dropped the channel-mismatch case)
        for name, call in [
            ("^src: .*dimension C", lambda: photometric_error(ref[:, :1], src, d, K, Ks, T)),
            ("^src", lambda: photometric_error(ref, src[0], d, K, Ks, T)),
            ("^disparity_ref", lambda: photometric_error(ref, src, d[:, :, :3], K, Ks, T)),
            ("^K_src", lambda: photometric_error(ref, src, d, K, Ks[:, :2], T)),
            ("^mode", lambda: photometric_error(ref, src, d, K, Ks, T, mode="x")),
        ]:
            with pytest.raises(ValueError, match=name):
                call()
        with pytest.raises(mvsgeom.DTypeError, match="ref, src: dtypes differ"):
            photometric_error(ref.float(), src, d, K, Ks, T)

    @settings(max_examples=25)
    @given(
        rig=mt.camera_rigs(batch_size=2, different_sizes=True, max_side=7),
        mode=st.sampled_from(MODES),
        data=st.data(),
    )
    def test_matches_reference(self, rig, mode, data, device):
        K_ref, K_src, T = rig.pair(1)
        ref, src = (
            data.draw(mt.images(2, 2, rig.sizes[0])),
            data.draw(mt.images(2, 2, rig.sizes[1])),
        )
        args = (ref, src, _map(rig, 0, data), K_ref, K_src, T)
        (e, m), (er, mr) = (
            _cpu(photometric_error(*_to(device, *args), mode=mode)),
            R.photometric_error(*args, mode=mode),
        )
        assert torch.equal(m, mr)
        assert_close(e, er)

    @settings(max_examples=10)
    @given(rig=mt.camera_rigs(different_sizes=True, max_side=6), data=st.data())
    def test_gradients_match_reference(self, rig, data):
        leaves = camera_leaves(*rig.pair(1))
        leaves.update(
            ref=data.draw(mt.images(1, 2, rig.sizes[0])).requires_grad_(),
            src=data.draw(mt.images(1, 2, rig.sizes[1])).requires_grad_(),
            d=_map(rig, 0, data, holes=False).requires_grad_(),
        )
        g = []
        for fn in (photometric_error, R.photometric_error):
            e, _ = fn(leaves["ref"], leaves["src"], leaves["d"], *cameras_from(leaves))
            g.append(grads_of(weighted_sum(e), leaves))
        for name in leaves:
            assert_close(g[0][name], g[1][name], 1e-8, name)

    def test_gradcheck(self, two_view, device):
        s = two_view(13, size=(3, 4), src_size=(4, 5), device=device)
        s["ref"] = s["ref"] + 5.0  # away from |.|'s kink
        args = [
            s[k].clone().requires_grad_()
            for k in ("ref", "src", "disparity_ref", "K_ref", "K_src", "src_T_ref")
        ]
        assert torch.autograd.gradcheck(lambda *a: photometric_error(*a)[0], args)

    @settings(max_examples=30)
    @given(
        scene=mt.piecewise_planar_scenes(
            mt.camera_rigs(batch_size=2, different_sizes=True, max_side=10)
        ),
        data=st.data(),
    )
    def test_vanishes_on_exact_scenes(self, scene, data):
        """Texture affine in the source's pixels, exact reference disparity: e_p = 0 (1e-9) where
        the warp is valid and its source footprint sees the reference pixel's plane."""
        rig = scene.rig
        tex = data.draw(mt.projective_textures(rig, 1, channels=3))
        K_ref, K_src, T = rig.pair(1)
        e, m = photometric_error(
            scene.render(0, tex), scene.render(1, tex), scene.disparity[0], K_ref, K_src, T
        )
        xy, _, ok = R.project_disparity(scene.disparity[0], K_ref, K_src, T)
        co = _footprint_same_plane(
            xy[:, 0], ok[:, 0] & m[:, 0], scene.plane_index[1], scene.plane_index[0], "bilinear"
        )
        assume(co.any())  # rarely, a tiny drawn rig shares no pixel of one plane
        assert e.amax(1)[co].max() < 1e-9


class TestGeometricError:
    def test_smoke(self, two_view, device, dtype):
        s = two_view(0, src_size=(4, 8), dtype=dtype, device=device)
        e, m = geometric_error(
            s["disparity_ref"], s["disparity_src"], s["K_ref"], s["K_src"], s["src_T_ref"]
        )
        assert (
            e.shape == (1, 1, 5, 6)
            and m.shape == (1, 1, 5, 6)
            and m.dtype == torch.bool
            and (e >= 0).all()
        )
        assert e.dtype == dtype and e.device == m.device == s["K_ref"].device

    @pytest.mark.parametrize("B,size,src_size", [(1, (1, 1), (1, 1)), (3, (4, 5), (5, 2))])
    @pytest.mark.parametrize("mode", MODES)
    def test_cardinality(self, two_view, B, size, src_size, mode, device):
        s = two_view(1, batch=B, size=size, src_size=src_size, device=device)
        e, m = geometric_error(
            s["disparity_ref"],
            s["disparity_src"],
            s["K_ref"],
            s["K_src"],
            s["src_T_ref"],
            mode=mode,
        )
        assert e.shape == (B, 1, *size) and m.shape == (B, 1, *size)

    def test_exception(self, two_view, device):
        s = two_view(0, device=device)
        dr, ds, K, Ks, T = (
            s[k] for k in ("disparity_ref", "disparity_src", "K_ref", "K_src", "src_T_ref")
        )
        for name, call in {
            "disparity_ref": lambda: geometric_error(dr[:, 0], ds, K, Ks, T),
            "disparity_src": lambda: geometric_error(dr, ds.expand(1, 2, 5, 6), K, Ks, T),
            "K_ref": lambda: geometric_error(dr, ds, K[..., :2], Ks, T),
            "src_T_ref": lambda: geometric_error(dr, ds, K, Ks, T[:, :3]),
            "mode": lambda: geometric_error(dr, ds, K, Ks, T, mode="area"),
        }.items():
            with pytest.raises(ValueError, match=name):
                call()
        with pytest.raises(ValueError):
            geometric_error(dr, torch.cat([ds, ds]), K, Ks, T)

    @settings(max_examples=25)
    @given(
        rig=mt.camera_rigs(batch_size=2, different_sizes=True, max_side=7),
        mode=st.sampled_from(MODES),
        data=st.data(),
    )
    def test_matches_reference(self, rig, mode, data, device):
        K_ref, K_src, T = rig.pair(1)
        args = (_map(rig, 0, data), _map(rig, 1, data), K_ref, K_src, T)
        (e, m), (er, mr) = (
            _cpu(geometric_error(*_to(device, *args), mode=mode)),
            R.geometric_error(*args, mode=mode),
        )
        assert torch.equal(m, mr)
        assert_close(e, er)

    @settings(max_examples=10)
    @given(
        rig=mt.camera_rigs(different_sizes=True, max_side=6),
        mode=st.sampled_from(MODES),
        data=st.data(),
    )
    def test_gradients_match_reference(self, rig, mode, data):
        leaves = camera_leaves(*rig.pair(1))
        leaves.update(
            d_ref=_map(rig, 0, data, holes=False).requires_grad_(),
            d_src=_map(rig, 1, data, holes=False).requires_grad_(),
        )
        g = []
        for fn in (geometric_error, R.geometric_error):
            e, _ = fn(leaves["d_ref"], leaves["d_src"], *cameras_from(leaves), mode=mode)
            g.append(grads_of(weighted_sum(e), leaves))
        for name in leaves:
            assert_close(g[0][name], g[1][name], 1e-8, name)

    @pytest.mark.parametrize("mode", MODES)
    def test_gradcheck(self, two_view, mode, device):
        s = two_view(17, size=(3, 4), src_size=(4, 4), device=device)
        args = [
            s[k].clone().requires_grad_()
            for k in ("disparity_ref", "disparity_src", "K_ref", "K_src", "src_T_ref")
        ]
        assert torch.autograd.gradcheck(lambda *a: geometric_error(*a, mode=mode)[0], args)

    @settings(max_examples=30)
    @given(
        scene=mt.piecewise_planar_scenes(
            mt.camera_rigs(batch_size=2, different_sizes=True, max_side=10), fronto_parallel=True
        ),
        mode=st.sampled_from(MODES),
    )
    def test_vanishes_on_exact_scenes(self, scene, mode):
        """Planes parallel to the reference image: d*_src is piecewise constant, so e_g = 0 exactly
        where the sampled source pixels see the reference pixel's plane (co-visible)."""
        K_ref, K_src, T = scene.rig.pair(1)
        e, m = geometric_error(scene.disparity[0], scene.disparity[1], K_ref, K_src, T, mode=mode)
        xy, _, ok = R.project_disparity(scene.disparity[0], K_ref, K_src, T)
        co = _footprint_same_plane(
            xy[:, 0], ok[:, 0] & m[:, 0], scene.plane_index[1], scene.plane_index[0], mode
        )
        assume(co.any())  # rarely, a tiny drawn rig shares no pixel of one plane
        assert e[:, 0][co].max() < 1e-12

    @settings(max_examples=30)
    @given(scene=mt.planar_scenes(mt.camera_rigs(batch_size=2, different_sizes=True, max_side=10)))
    def test_small_on_slanted_planes(self, scene):
        """One slanted plane: bilinear e_g is only the interpolation error of a smooth map, at
        most the spread (max - min) of ``d*_src`` over the 2 x 2 source pixels it reads; nearest
        at most the map's spread. The bound is exact, not a drawn tolerance: on a plane ``d*_src``
        is linear-fractional in the source pixel (an affine function of the reference pixel, seen
        through a homography), so its extrema over a pixel cell lie at the cell's corners, where
        bilinear interpolation is bounded too. (A relative bound of 2e-2 failed by chance: a
        targeted search finds relative errors of 0.12 on 4 px wide rigs.)"""
        K_ref, K_src, T = scene.rig.pair(1)
        d_ref = scene.disparity[0]
        e, m = geometric_error(d_ref, scene.disparity[1], K_ref, K_src, T, mode="bilinear")
        d_star, _ = R.rescale_disparity(scene.disparity[1], K_ref, K_src, T)  # (B, 1, Hs, Ws)
        xy, _, _ = R.project_disparity(d_ref, K_ref, K_src, T)  # (B, 1, H, W, 2)
        Hs, Ws = d_star.shape[-2:]
        x0, y0 = xy[:, 0, ..., 0].floor().long(), xy[:, 0, ..., 1].floor().long()
        corners = torch.stack(
            [
                torch.stack(
                    [
                        d_star[b, 0][(y0[b] + dy).clamp(0, Hs - 1), (x0[b] + dx).clamp(0, Ws - 1)]
                        for dy in (0, 1)
                        for dx in (0, 1)
                    ]
                )
                for b in range(d_ref.shape[0])
            ]
        )  # (B, 4, H, W)
        spread = (corners.amax(1) - corners.amin(1))[:, None]  # (B, 1, H, W)
        assert (e[m] <= spread[m] + 1e-12 * d_ref[m]).all()
        en, mn = geometric_error(d_ref, scene.disparity[1], K_ref, K_src, T, mode="nearest")
        spread = (d_star.amax() - d_star.amin()).item()
        if mn.any():
            assert en[mn].max() <= spread + 1e-12


@pytest.mark.slow
@settings(max_examples=60)
@given(
    scene=mt.piecewise_planar_scenes(
        mt.camera_rigs(batch_size=2, different_sizes=True, min_side=10, max_side=16),
        fronto_parallel=True,
    )
)
def test_slow_exact_scenes_larger(scene):
    K_ref, K_src, T = scene.rig.pair(1)
    for mode in MODES:
        e, m = geometric_error(scene.disparity[0], scene.disparity[1], K_ref, K_src, T, mode=mode)
        xy, _, ok = R.project_disparity(scene.disparity[0], K_ref, K_src, T)
        co = _footprint_same_plane(
            xy[:, 0], ok[:, 0] & m[:, 0], scene.plane_index[1], scene.plane_index[0], mode
        )
        assert (e[:, 0][co] < 1e-12).all()
