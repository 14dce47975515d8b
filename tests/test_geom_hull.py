"""visual_hull (Eq. 7): both invalid modes, the soft version, and its set properties."""

from __future__ import annotations

import pytest
import reference as R
import torch
from conftest import assert_close, grads_of, weighted_sum
from hypothesis import given, settings
from hypothesis import strategies as st

import mvsgeom.testing as mt
from mvsgeom import visual_hull

F64 = torch.float64
INVALID = ["ignore", "carve"]


def _maps(rig, data, holes=True):
    lo, hi = rig.planes(2, margin=1.3).unbind(1)
    lo, hi = lo[:, None, None, None, None], hi[:, None, None, None, None]
    H, W = rig.sizes[0]
    m = (
        lo
        + (hi - lo)
        * data.draw(mt.images(rig.batch_size, rig.num_views, (H, W), lo=0.0, hi=1.0))[:, :, None]
    )
    return data.draw(mt.holes(m, max_fraction=0.3)) if holes else m


def _stack(s):
    """(B, V=2, ...) from a two_view() setup, view 0 at the identity."""
    B = s["K_ref"].shape[0]
    eye = torch.eye(4, dtype=s["K_ref"].dtype, device=s["K_ref"].device).expand(B, 4, 4)
    return (
        torch.stack([s["disparity_ref"], s["disparity_src"]], 1),
        torch.stack([s["K_ref"], s["K_src"]], 1),
        torch.stack([eye, s["src_T_ref"]], 1),
    )


class TestVisualHull:
    def test_smoke(self, two_view, device, dtype):
        s = two_view(0, dtype=dtype, device=device)
        maps, K, T = _stack(s)
        hull = visual_hull(s["planes"], maps, K, T)
        assert hull.shape == (1, 1, 3, 5, 6) and hull.dtype == dtype and hull.device == K.device
        assert ((hull >= 0) & (hull <= 1)).all()

    @pytest.mark.parametrize(
        "B,V,D,size", [(1, 1, 1, (1, 1)), (2, 2, 3, (4, 5)), (1, 4, 2, (3, 3))]
    )
    @pytest.mark.parametrize("invalid", INVALID)
    @pytest.mark.parametrize("temperature", [None, 0.05])
    def test_cardinality(self, B, V, D, size, invalid, temperature):
        K = torch.tensor([[5.0, 0, 1.0], [0, 5.0, 1.0], [0, 0, 1]], dtype=F64).expand(B, V, 3, 3)
        T = torch.eye(4, dtype=F64).expand(B, V, 4, 4).clone()
        T[:, :, 0, 3] = torch.linspace(0, 0.3, V, dtype=F64)
        maps = torch.rand(B, V, 1, *size, dtype=F64) + 0.2
        hull = visual_hull(
            torch.rand(B, D, dtype=F64), maps, K, T, invalid=invalid, temperature=temperature
        )
        assert hull.shape == (B, 1, D, *size)

    def test_exception(self, two_view):
        s = two_view(0)
        maps, K, T = _stack(s)
        p = s["planes"]
        for name, call in {
            "planes": lambda: visual_hull(p[0], maps, K, T),
            "disparities": lambda: visual_hull(p, maps[:, :, 0], K, T),
            "K": lambda: visual_hull(p, maps, K[:, :1], T),
            "cam_T_world": lambda: visual_hull(p, maps, K, T[..., :3, :]),
            "invalid": lambda: visual_hull(p, maps, K, T, invalid="keep"),
            "mode": lambda: visual_hull(p, maps, K, T, mode="cubic"),
            "temperature": lambda: visual_hull(p, maps, K, T, temperature=0.0),
        }.items():
            with pytest.raises(ValueError, match=name):
                call()

    @settings(max_examples=20)
    @given(
        rig=mt.camera_rigs(num_views=3, batch_size=2, max_side=5),
        invalid=st.sampled_from(INVALID), mode=st.sampled_from(["nearest", "bilinear"]),
        temperature=st.sampled_from([None, 0.02]), data=st.data(),
    )  # fmt: skip
    def test_matches_reference(self, rig, invalid, mode, temperature, data):
        maps = _maps(rig, data)
        planes = rig.planes(3, margin=1.3)
        kw = dict(invalid=invalid, temperature=temperature, mode=mode)
        got = visual_hull(planes, maps, rig.K, rig.cam_T_world, **kw)
        assert_close(got, R.visual_hull(planes, maps, rig.K, rig.cam_T_world, **kw))

    @settings(max_examples=8)
    @given(
        rig=mt.camera_rigs(num_views=3, max_side=5),
        invalid=st.sampled_from(INVALID),
        data=st.data(),
    )
    def test_soft_gradients_match_reference(self, rig, invalid, data):
        leaves = {
            "maps": _maps(rig, data, holes=False).requires_grad_(),
            "planes": rig.planes(3).requires_grad_(),
        }
        g = []
        for fn in (visual_hull, R.visual_hull):
            h = fn(
                leaves["planes"],
                leaves["maps"],
                rig.K,
                rig.cam_T_world,
                invalid=invalid,
                temperature=0.05,
                mode="bilinear",
            )
            g.append(grads_of(weighted_sum(h), leaves))
        for name in leaves:
            assert_close(g[0][name], g[1][name], 1e-8, name)

    @pytest.mark.parametrize("invalid", INVALID)
    @pytest.mark.parametrize("mode", ["nearest", "bilinear"])
    def test_gradcheck_soft(self, two_view, invalid, mode):
        s = two_view(23, size=(3, 4), num_planes=2)
        maps, K, T = _stack(s)
        args = [x.clone().requires_grad_() for x in (s["planes"], maps, K, T)]
        fn = lambda *a: visual_hull(*a, invalid=invalid, temperature=0.05, mode=mode)  # noqa: E731
        assert torch.autograd.gradcheck(fn, args)

    def test_hard_step_passes_zero_gradient(self, two_view):
        s = two_view(1)
        maps, K, T = _stack(s)
        maps.requires_grad_()
        hull = visual_hull(s["planes"], maps, K, T)
        if hull.requires_grad:
            hull.sum().backward()
        assert maps.grad is None or (maps.grad == 0).all()

    @settings(max_examples=30)
    @given(rig=mt.camera_rigs(num_views=3, batch_size=2, max_side=8), invalid=st.sampled_from(INVALID),
           temperature=st.sampled_from([None, 0.01]), data=st.data())  # fmt: skip
    def test_in_unit_interval(self, rig, invalid, temperature, data):
        hull = visual_hull(
            rig.planes(5, margin=2.0),
            _maps(rig, data),
            rig.K,
            rig.cam_T_world,
            invalid=invalid,
            temperature=temperature,
        )
        assert torch.isfinite(hull).all() and (hull >= 0).all() and (hull <= 1).all()

    @settings(max_examples=30)
    @given(
        rig=mt.camera_rigs(num_views=1, batch_size=2, max_side=8),
        invalid=st.sampled_from(INVALID),
        data=st.data(),
    )
    def test_one_view_is_a_step_along_each_ray(self, rig, invalid, data):
        maps = _maps(rig, data)
        planes = rig.planes(6, margin=1.5)
        hull = visual_hull(planes, maps, rig.K, rig.cam_T_world, invalid=invalid)[
            :, 0
        ]  # (B, D, H, W)
        d0 = maps[:, 0]  # (B, 1, H, W)
        valid = torch.isfinite(d0) & (d0 > 0)
        want = ((planes[:, :, None, None] <= d0) & valid).to(F64)
        assert torch.equal(hull, want)

    @settings(max_examples=30)
    @given(rig=mt.camera_rigs(num_views=4, batch_size=2, max_side=7), data=st.data())
    def test_carve_never_grows_when_a_view_is_added(self, rig, data):
        maps = _maps(rig, data)
        planes = rig.planes(5, margin=1.5)
        prev = None
        for V in range(1, 5):
            sub = rig.subset(range(V))
            full = visual_hull(planes, maps[:, :V], sub.K, sub.cam_T_world, invalid="carve")
            inside = full == 1
            if prev is not None:
                assert not (inside & ~prev).any(), (
                    "a voxel entered the carved hull when a view was added"
                )
            prev = inside

    @settings(max_examples=25)
    @given(rig=mt.camera_rigs(num_views=4, batch_size=2, max_side=7), perm=st.permutations([1, 2, 3]),
           invalid=st.sampled_from(INVALID), temperature=st.sampled_from([None, 0.03]), data=st.data())  # fmt: skip
    def test_independent_of_source_view_order(self, rig, perm, invalid, temperature, data):
        maps = _maps(rig, data)
        planes = rig.planes(4)
        order = [0, *perm]
        a = visual_hull(
            planes, maps, rig.K, rig.cam_T_world, invalid=invalid, temperature=temperature
        )
        b = visual_hull(
            planes,
            maps[:, order],
            rig.K[:, order],
            rig.cam_T_world[:, order],
            invalid=invalid,
            temperature=temperature,
        )
        assert_close(a, b, 1e-12)

    @settings(max_examples=25)
    @given(scene=mt.planar_scenes(mt.camera_rigs(num_views=3, batch_size=2, max_side=8), fronto_parallel=True),
           k=st.integers(0, 4))  # fmt: skip
    def test_exact_plane_hull_is_the_half_space_behind_it(self, scene, k):
        """One plane parallel to the reference image at disparity c: every view that sees a voxel
        agrees, so H = 1 behind the plane (d_i < c) and 0 in front (d_i > c)."""
        c = scene.disparity[0][:, 0, 0, 0]
        planes = c[:, None] * (1 + 0.15 * (torch.arange(5, dtype=F64) - k) + 0.01)
        hull = visual_hull(planes, scene.stacked_disparity(), scene.rig.K, scene.rig.cam_T_world)[
            :, 0
        ]
        behind = (planes < c[:, None])[:, :, None, None].expand_as(hull)
        assert (hull[behind] == 1).all() and (hull[~behind] == 0).all()


@pytest.mark.slow
@settings(max_examples=40)
@given(rig=mt.camera_rigs(num_views=5, batch_size=2, min_side=6, max_side=9), invalid=st.sampled_from(INVALID),
       temperature=st.sampled_from([None, 0.02]), data=st.data())  # fmt: skip
def test_slow_five_views_match_reference(rig, invalid, temperature, data):
    maps = _maps(rig, data)
    planes = rig.planes(4, margin=1.3)
    kw = dict(invalid=invalid, temperature=temperature)
    assert_close(
        visual_hull(planes, maps, rig.K, rig.cam_T_world, **kw),
        R.visual_hull(planes, maps, rig.K, rig.cam_T_world, **kw),
    )
