"""Degenerate geometry on purpose: finite values, finite gradients, masked exact zeros.

Rigs from ``mvsgeom.testing.degenerate_rigs`` (facing away, pure rotation, zero baseline, huge
baseline, source behind the planes) and disparity maps with holes (0, negative, NaN, +-inf),
planes at infinity (d = 0) and invalid planes (negative, NaN, inf).
"""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import mvsgeom.testing as mt
from mvsgeom import (
    geometric_cost_volume,
    geometric_error,
    photometric_error,
    plane_sweep,
    project_disparity,
    rescale_disparity,
    visual_hull,
    warp_by_disparity,
)

F64 = torch.float64
BAD = [0.0, -0.3, float("nan"), float("inf"), float("-inf")]


def _leaves(rig, data, holes=True):
    K_ref, K_src, T = rig.pair(1)
    lo, hi = rig.planes(2, margin=1.5).unbind(1)
    lo, hi = lo[:, None, None, None], hi[:, None, None, None]
    maps = []
    for v in (0, 1):
        m = lo + (hi - lo) * data.draw(mt.images(rig.batch_size, 1, rig.sizes[v], lo=0.0, hi=1.0))
        maps.append(data.draw(mt.holes(m, min_fraction=0.1, max_fraction=0.6)) if holes else m)
    planes = torch.cat([torch.zeros(rig.batch_size, 1, dtype=F64), rig.planes(3, margin=1.5)], 1)
    out = {
        "K_ref": K_ref, "K_src": K_src, "src_T_ref": T, "planes": planes,
        "d_ref": maps[0], "d_src": maps[1],
        "ref": data.draw(mt.images(rig.batch_size, 2, rig.sizes[0])),
        "src": data.draw(mt.images(rig.batch_size, 2, rig.sizes[1])),
    }  # fmt: skip
    return {k: v.clone().requires_grad_() for k, v in out.items()}


def _ops(L):
    cams = (L["K_ref"], L["K_src"], L["src_T_ref"])
    return {
        "project_disparity": lambda: project_disparity(L["d_ref"].expand(-1, 2, -1, -1), *cams)[:2],
        "project_disparity(planes)": lambda: project_disparity(
            L["planes"], *cams, size=tuple(L["d_ref"].shape[-2:])
        )[:2],
        "plane_sweep": lambda: (
            plane_sweep(L["src"], L["planes"], *cams, ref_size=tuple(L["ref"].shape[-2:]))[0],
        ),
        "plane_sweep(nearest,chunk)": lambda: (
            plane_sweep(
                L["src"],
                L["planes"],
                *cams,
                ref_size=tuple(L["ref"].shape[-2:]),
                chunk=2,
                mode="nearest",
            )[0],
        ),
        "warp_by_disparity": lambda: (warp_by_disparity(L["src"], L["d_ref"], *cams)[0],),
        "rescale_disparity": lambda: (rescale_disparity(L["d_src"], *cams)[0],),
        "geometric_cost_volume(estimate)": lambda: (
            geometric_cost_volume(L["d_ref"], L["d_src"], L["planes"], *cams, mode="bilinear")[0],
        ),
        "geometric_cost_volume(plane)": lambda: (
            geometric_cost_volume(L["d_ref"], L["d_src"], L["planes"], *cams, sample_at="plane")[0],
        ),
        "photometric_error": lambda: (photometric_error(L["ref"], L["src"], L["d_ref"], *cams)[0],),
        "geometric_error(nearest)": lambda: (geometric_error(L["d_ref"], L["d_src"], *cams)[0],),
        "geometric_error(bilinear)": lambda: (
            geometric_error(L["d_ref"], L["d_src"], *cams, mode="bilinear")[0],
        ),
    }


def _assert_finite_everywhere(L):
    for name, op in _ops(L).items():
        for x in L.values():
            x.grad = None
        outs = op()
        for o in outs:
            assert torch.isfinite(o).all(), f"{name}: non-finite output"
        loss = sum(
            (o * torch.linspace(-1, 1, o.numel(), dtype=o.dtype).reshape(o.shape)).sum()
            for o in outs
        )
        loss.backward()
        for k, x in L.items():
            if x.grad is not None:
                assert torch.isfinite(x.grad).all(), f"{name}: non-finite gradient w.r.t. {k}"


@pytest.mark.parametrize("kind", mt.DEGENERATE_KINDS)
@settings(max_examples=12)
@given(data=st.data())
def test_degenerate_rigs_are_finite_with_finite_gradients(kind, data):
    rig = data.draw(mt.degenerate_rigs(kind, batch_size=2, max_side=7))
    _assert_finite_everywhere(_leaves(rig, data))


@settings(max_examples=20)
@given(rig=mt.camera_rigs(batch_size=2, different_sizes=True, max_side=7), data=st.data())
def test_holes_in_maps_are_finite_masked_zeros(rig, data):
    L = _leaves(rig, data)
    _assert_finite_everywhere(L)
    cams = (L["K_ref"], L["K_src"], L["src_T_ref"])
    bad_ref = ~(torch.isfinite(L["d_ref"]) & (L["d_ref"] > 0))
    w, m = warp_by_disparity(L["src"], L["d_ref"], *cams)
    assert not m[bad_ref].any() and (w * bad_ref == 0).all()
    e, m = geometric_error(L["d_ref"], L["d_src"], *cams)
    assert not m[bad_ref].any() and (e[bad_ref] == 0).all()
    d, m = rescale_disparity(L["d_src"], *cams)
    bad_src = ~(torch.isfinite(L["d_src"]) & (L["d_src"] > 0))
    assert not m[bad_src].any() and (d[bad_src] == 0).all()


def test_nan_disparity_gradient_is_zero_not_nan(two_view):
    """A NaN "no estimate" must pass no gradient at all (0, not NaN) to any input."""
    s = two_view(0)
    d_ref = s["disparity_ref"].clone()
    d_ref[0, 0, 1, 2] = float("nan")
    d_ref[0, 0, 3, 3] = -1.0
    d_src = s["disparity_src"].clone()
    d_src[0, 0, 2, 2] = float("nan")
    cams = (s["K_ref"], s["K_src"], s["src_T_ref"])
    for name, fn in {
        "geometric_error(nearest)": lambda a, b: geometric_error(a, b, *cams)[0],
        "geometric_error(bilinear)": lambda a, b: geometric_error(a, b, *cams, mode="bilinear")[0],
        "geometric_cost_volume(estimate)": lambda a, b: geometric_cost_volume(
            a, b, s["planes"], *cams
        )[0],
        "geometric_cost_volume(plane)": lambda a, b: geometric_cost_volume(
            a, b, s["planes"], *cams, sample_at="plane"
        )[0],
        "warp_by_disparity": lambda a, b: warp_by_disparity(s["src"], a, *cams)[0],
        "rescale_disparity": lambda a, b: rescale_disparity(b, *cams)[0],
    }.items():
        a, b = d_ref.clone().requires_grad_(), d_src.clone().requires_grad_()
        fn(a, b).sum().backward()
        for arg, x in (("disparity_ref", a), ("disparity_src", b)):
            if x.grad is not None:
                assert torch.isfinite(x.grad).all(), f"{name}: NaN gradient w.r.t. {arg}"
                assert x.grad[~(torch.isfinite(x) & (x > 0))].eq(0).all(), (
                    f"{name}: gradient into a hole of {arg}"
                )


@settings(max_examples=20)
@given(rig=mt.degenerate_rigs("facing_away", batch_size=2, max_side=7), data=st.data())
def test_facing_away_masks_everything(rig, data):
    L = _leaves(rig, data, holes=False)
    cams = (L["K_ref"], L["K_src"], L["src_T_ref"])
    w, m = plane_sweep(L["src"], L["planes"], *cams, ref_size=rig.sizes[0])
    assert not m.any() and (w == 0).all()
    _, _, front = project_disparity(L["planes"], *cams, size=rig.sizes[0])
    assert not front.any()
    e, m = geometric_error(L["d_ref"], L["d_src"], *cams)
    assert not m.any() and (e == 0).all()


@settings(max_examples=25)
@given(rig=mt.degenerate_rigs("source_behind_plane", batch_size=2, max_side=8))
def test_planes_behind_the_source_are_masked(rig):
    K_ref, K_src, T = rig.pair(1)
    s = (-T[:, :3, :3].transpose(1, 2) @ T[:, :3, 3:])[
        :, 2, 0
    ]  # source centre's depth in the reference
    depths = s[:, None] * torch.tensor([0.3, 0.6, 0.8, 1.25, 2.0, 4.0], dtype=F64)
    _, _, front = project_disparity(1 / depths, K_ref, K_src, T, size=rig.sizes[0])
    assert not front[:, :3].any(), "points nearer than the source centre are behind it"
    assert front[:, 3:].all(), "points well beyond the source centre are in front of it"


@settings(max_examples=20)
@given(rig=mt.degenerate_rigs("zero_baseline", batch_size=2, max_side=8), data=st.data())
def test_zero_baseline_is_a_pure_homography_on_every_plane(rig, data):
    K_ref, K_src, T = rig.pair(1)
    assert torch.equal(T, torch.eye(4, dtype=F64).expand(2, 4, 4))
    src = data.draw(mt.images(2, 2, rig.sizes[1]))
    w, m = plane_sweep(src, rig.planes(4), K_ref, K_src, T)
    assert (m == m[:, :1]).all()
    assert (w == w[:, :, :1]).all()


@settings(max_examples=20)
@given(rig=mt.camera_rigs(num_views=3, batch_size=2, max_side=6), temperature=st.sampled_from([None, 0.05]),
       invalid=st.sampled_from(["ignore", "carve"]), data=st.data())  # fmt: skip
def test_visual_hull_with_holes_and_bad_planes_is_finite(rig, temperature, invalid, data):
    H, W = rig.sizes[0]
    lo, hi = rig.planes(2).unbind(1)
    maps = (
        lo[:, None, None, None, None]
        + (hi - lo)[:, None, None, None, None]
        * data.draw(mt.images(2, 3, (H, W), lo=0.0, hi=1.0))[:, :, None]
    )
    maps = data.draw(mt.holes(maps, min_fraction=0.1)).requires_grad_()
    planes = torch.cat(
        [rig.planes(3), torch.tensor([[0.0, -0.1, float("nan"), float("inf")]] * 2, dtype=F64)], 1
    )
    planes.requires_grad_()
    K, T = rig.K.clone().requires_grad_(), rig.cam_T_world.clone().requires_grad_()
    hull = visual_hull(
        planes, maps, K, T, invalid=invalid, temperature=temperature, mode="bilinear"
    )
    assert torch.isfinite(hull).all() and (hull >= 0).all() and (hull <= 1).all()
    assert (hull[:, :, 4:] == 0).all(), "negative / non-finite planes are no hypotheses: 0"
    if hull.requires_grad:
        hull.sum().backward()
        for name, x in (("planes", planes), ("disparities", maps), ("K", K), ("cam_T_world", T)):
            assert x.grad is None or torch.isfinite(x.grad).all(), (
                f"non-finite gradient w.r.t. {name}"
            )


@settings(max_examples=20)
@given(rig=mt.degenerate_rigs("huge_baseline", batch_size=2, max_side=8), data=st.data())
def test_float32_degenerate_is_finite(rig, data):
    L = {k: v.detach().float().requires_grad_() for k, v in _leaves(rig, data).items()}
    _assert_finite_everywhere(L)


# ----------------------------------------------------------------------------------------------
# bad input shared by every function: another device or another dtype for one argument


def _calls(s):
    """name -> (function, args dict) for every public function with tensor arguments."""
    import mvsgeom as g

    eye2 = torch.eye(4, dtype=F64).expand(1, 2, 4, 4).contiguous()
    vol = torch.zeros(1, 2, 3, 5, 6, dtype=F64)
    cams = {"K_ref": s["K_ref"], "K_src": s["K_src"], "src_T_ref": s["src_T_ref"]}
    return {
        "relative_pose": (
            g.relative_pose,
            {"ref_T_world": s["src_T_ref"], "src_T_world": s["src_T_ref"].clone()},
        ),
        "project_disparity": (
            g.project_disparity,
            {"disparity": s["planes"][:, :, None, None].expand(1, 3, 5, 6).contiguous(), **cams},
        ),
        "plane_sweep": (g.plane_sweep, {"src": s["src"], "planes": s["planes"], **cams}),
        "warp_by_disparity": (
            g.warp_by_disparity,
            {"src": s["src"], "disparity_ref": s["disparity_ref"], **cams},
        ),
        "rescale_disparity": (g.rescale_disparity, {"disparity_src": s["disparity_src"], **cams}),
        "geometric_cost_volume": (
            g.geometric_cost_volume,
            {
                "disparity_ref": s["disparity_ref"],
                "disparity_src": s["disparity_src"],
                "planes": s["planes"],
                **cams,
            },
        ),
        "photometric_error": (
            g.photometric_error,
            {"ref": s["ref"], "src": s["src"], "disparity_ref": s["disparity_ref"], **cams},
        ),
        "geometric_error": (
            g.geometric_error,
            {"disparity_ref": s["disparity_ref"], "disparity_src": s["disparity_src"], **cams},
        ),
        "visual_hull": (
            g.visual_hull,
            {
                "planes": s["planes"],
                "disparities": torch.stack([s["disparity_ref"]] * 2, 1),
                "K": torch.stack([s["K_ref"]] * 2, 1),
                "cam_T_world": eye2,
            },
        ),
        "concat_volume": (g.concat_volume, {"ref": s["ref"], "warped": vol}),
        "variance_volume": (g.variance_volume, {"ref": s["ref"], "warped_views": vol[:, None]}),
        "variance_volume(list)": (
            lambda ref, view: g.variance_volume(ref, [view]),
            {"ref": s["ref"], "view": vol},
        ),
        "groupwise_correlation": (
            lambda ref, warped: g.groupwise_correlation(ref, warped, 2),
            {"ref": s["ref"], "warped": vol},
        ),
        "expected_disparity": (g.expected_disparity, {"logits": vol[:, 0], "planes": s["planes"]}),
        "confidence": (
            g.confidence,
            {"probability": vol[:, 0], "planes": s["planes"], "disparity": s["disparity_ref"]},
        ),
        "depth_metrics": (
            g.depth_metrics,
            {"pred_depth": s["disparity_ref"], "gt_depth": s["disparity_ref"].clone()},
        ),
    }


@pytest.mark.parametrize("fname", list(_calls(__import__("conftest").make_two_view(0))))
def test_another_device_or_dtype_is_a_value_error_naming_an_argument(two_view, fname):
    fn, args = _calls(two_view(0))[fname]
    fn(**args)  # the clean call works
    names = list(args)
    for arg in names:
        for change, what in ((lambda t: t.to("meta"), "device"), (lambda t: t.float(), "dtype")):
            if what == "dtype" and arg == "src" and fname in ("plane_sweep", "warp_by_disparity"):
                continue  # documented: features may be half/float32 while the geometry is float64
            if what == "dtype" and fname == "confidence" and arg == "disparity":
                continue  # only the estimate's plane index is used (detached)
            if what == "dtype" and fname in ("expected_disparity", "confidence"):
                continue  # documented: half-precision scores (autocast) are promoted to the planes' dtype
            bad = dict(args)
            bad[arg] = change(args[arg])
            with pytest.raises(ValueError) as info:
                fn(**bad)
            msg = str(info.value)
            assert any(n in msg for n in names) or fname.startswith("variance_volume(list)"), (
                f"{fname}/{what}: {msg}"
            )
