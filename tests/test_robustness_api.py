"""Issue 23, API family: the one NaN policy of the geometry (a non-finite input value is a hole:
mask False, value 0, zero gradient, never NaN), exact depth metrics, empty warps, and ATVSNet's
non-finite pixels, dtypes and memory (docs/conventions.md, "Invalid inputs").

Each case states a property against a reference: the sweep of the same image with the hole
filled by two different finite values (the unmasked samples must not depend on the fill), the
masked result of finite inputs, or a float64 gradcheck.
"""

from __future__ import annotations

import dataclasses

import pytest
import torch

import mvsgeom
from atvsnet.nn.config import ATVSNetConfig
import atvsnet.nn.model
import atvsnet.pipelines.predict
from atvsnet.nn.model import ATVSNet

F64 = torch.float64
NAN, INF = float("nan"), float("inf")
BAD = {"nan": NAN, "inf": INF, "-inf": -INF}


def _K(B=1, dtype=F64):
    return (
        torch.tensor([[40.0, 0, 15.5], [0, 40.0, 11.5], [0, 0, 1]], dtype=dtype)
        .expand(B, 3, 3)
        .clone()
    )


def _T(B=1, dtype=F64):
    T = torch.eye(4, dtype=dtype).repeat(B, 1, 1)
    T[:, 0, 3] = -0.1
    return T


def _planes(dtype=F64):
    return torch.tensor([[0.0, 0.23, 0.51, 0.77]], dtype=dtype)


def _src(C=2, seed=0, dtype=F64):
    return torch.rand(1, C, 24, 32, generator=torch.Generator().manual_seed(seed), dtype=dtype)


def _with_hole(x, value, where=(0, slice(None), 10, 12)):
    y = x.clone()
    y[where] = value
    return y


def _filled(x, hole, value):
    return torch.where(hole, torch.full_like(x, value), x)


# -- plane_sweep ---------------------------------------------------------------------------------


@pytest.mark.parametrize("bad", list(BAD))
def test_plane_sweep_hole_is_masked_and_others_do_not_depend_on_it(bad):
    src = _src()
    broken = _with_hole(src, BAD[bad])
    hole = ~torch.isfinite(broken)
    warped, mask = mvsgeom.plane_sweep(broken, _planes(), _K(), _K(), _T())
    assert torch.isfinite(warped).all() and (warped[~mask[:, None].expand_as(warped)] == 0).all()
    a, mask_a = mvsgeom.plane_sweep(_filled(broken, hole, 0.0), _planes(), _K(), _K(), _T())
    b, _ = mvsgeom.plane_sweep(_filled(broken, hole, 1e3), _planes(), _K(), _K(), _T())
    m = mask[:, None].expand_as(warped)
    torch.testing.assert_close(warped[m], a[m], rtol=0, atol=1e-9)
    torch.testing.assert_close(warped[m], b[m], rtol=0, atol=1e-9)
    assert not (mask & ~mask_a).any()  # masking only removes samples
    lost = mask_a & ~mask  # exactly the samples the hole enters with weight
    assert lost.any() and ((a - b).abs().amax(1)[lost] > 1e-6).all()
    assert ((a - b).abs().amax(1)[mask_a & mask] < 1e-6).all()


def test_plane_sweep_hole_in_one_channel_masks_every_channel():
    broken = _with_hole(_src(C=3), NAN, (0, 1, 5, 7))
    warped, mask = mvsgeom.plane_sweep(broken, _planes(), _K(), _K(), _T())
    clean, clean_mask = mvsgeom.plane_sweep(_src(C=3), _planes(), _K(), _K(), _T())
    lost = clean_mask & ~mask
    assert lost.any() and (warped.permute(0, 2, 3, 4, 1)[lost] == 0).all()


def test_plane_sweep_of_an_all_nan_source_is_all_masked_zeros():
    warped, mask = mvsgeom.plane_sweep(
        torch.full((1, 2, 24, 32), NAN, dtype=F64), _planes(), _K(), _K(), _T()
    )
    assert not mask.any() and (warped == 0).all()


def test_plane_sweep_chunked_equals_unchunked_with_a_hole():
    broken = _with_hole(_src(), NAN)
    a = mvsgeom.plane_sweep(broken, _planes(), _K(), _K(), _T())
    b = mvsgeom.plane_sweep(broken, _planes(), _K(), _K(), _T(), chunk=1)
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_plane_sweep_half_precision_hole(dtype):
    broken = _with_hole(_src(dtype=torch.float32), NAN).to(dtype)
    warped, mask = mvsgeom.plane_sweep(
        broken,
        _planes(torch.float32),
        _K(dtype=torch.float32),
        _K(dtype=torch.float32),
        _T(dtype=torch.float32),
    )
    assert warped.dtype == dtype and torch.isfinite(warped).all() and mask.any()
    _, clean_mask = mvsgeom.plane_sweep(
        _src(dtype=torch.float32).to(dtype),
        _planes(torch.float32),
        _K(dtype=torch.float32),
        _K(dtype=torch.float32),
        _T(dtype=torch.float32),
    )
    assert (clean_mask & ~mask).any()


def test_plane_sweep_gradients_with_a_hole_are_finite_and_zero_at_the_hole():
    src = _with_hole(_src(), NAN).requires_grad_()
    planes = torch.tensor([[0.11, 0.37, 0.62]], dtype=F64, requires_grad=True)
    K, T = _K().requires_grad_(), _T().requires_grad_()
    warped, _ = mvsgeom.plane_sweep(src, planes, K, _K(), T)
    warped.square().sum().backward()
    for g in (src.grad, planes.grad, K.grad, T.grad):
        assert torch.isfinite(g).all()
    assert (src.grad[0, :, 10, 12] == 0).all() and src.grad.abs().sum() > 0


def test_plane_sweep_gradcheck_with_a_hole():
    hole = torch.zeros(1, 2, 12, 16, dtype=torch.bool)
    hole[0, 0, 6, 7] = True
    K = torch.tensor([[[20.0, 0, 7.5], [0, 20.0, 5.5], [0, 0, 1]]], dtype=F64)

    def f(x, planes):
        src = torch.where(hole, torch.full_like(x, NAN), x)
        return mvsgeom.plane_sweep(src, planes, K, K, _T())[0]

    x = torch.rand(1, 2, 12, 16, dtype=F64, requires_grad=True)
    planes = torch.tensor([[0.13, 0.41]], dtype=F64, requires_grad=True)
    assert torch.autograd.gradcheck(f, (x, planes))


# -- warp_by_disparity and the photometric error -------------------------------------------------


def _disparity(value=0.43):
    return torch.full((1, 1, 24, 32), value, dtype=F64)


@pytest.mark.parametrize("mode", ["bilinear", "nearest"])
@pytest.mark.parametrize("bad", list(BAD))
def test_warp_by_disparity_hole(mode, bad):
    broken = _with_hole(_src(), BAD[bad])
    warped, mask = mvsgeom.warp_by_disparity(broken, _disparity(), _K(), _K(), _T(), mode=mode)
    a, mask_a = mvsgeom.warp_by_disparity(
        _filled(broken, ~torch.isfinite(broken), 0.0), _disparity(), _K(), _K(), _T(), mode=mode
    )
    assert torch.isfinite(warped).all() and (mask_a & ~mask).any() and not (mask & ~mask_a).any()
    m = mask.expand_as(warped)
    assert torch.equal(warped[m], a[m]) and (warped[~m] == 0).all()


def test_warp_by_disparity_gradcheck_with_a_hole():
    hole = torch.zeros(1, 2, 12, 16, dtype=torch.bool)
    hole[0, 1, 4, 9] = True
    K = torch.tensor([[[20.0, 0, 7.5], [0, 20.0, 5.5], [0, 0, 1]]], dtype=F64)

    def f(x, d):
        return mvsgeom.warp_by_disparity(
            torch.where(hole, torch.full_like(x, INF), x), d, K, K, _T()
        )[0]

    x = torch.rand(1, 2, 12, 16, dtype=F64, requires_grad=True)
    d = (0.3 + 0.2 * torch.rand(1, 1, 12, 16, dtype=F64)).requires_grad_()
    assert torch.autograd.gradcheck(f, (x, d))


@pytest.mark.parametrize("bad", list(BAD))
def test_photometric_error_with_a_non_finite_reference_pixel(bad):
    ref, src = _src(C=3, seed=1), _src(C=3, seed=2)
    broken = _with_hole(ref, BAD[bad], (0, 1, 5, 5))
    e, m = mvsgeom.photometric_error(broken, src, _disparity(), _K(), _K(), _T())
    e0, m0 = mvsgeom.photometric_error(ref, src, _disparity(), _K(), _K(), _T())
    assert m0[0, 0, 5, 5] and not m[0, 0, 5, 5] and (e[0, :, 5, 5] == 0).all()
    keep = m0.clone()
    keep[0, 0, 5, 5] = False
    assert torch.equal(m, keep) and torch.equal(e[keep.expand_as(e)], e0[keep.expand_as(e0)])


def test_photometric_error_with_a_non_finite_source_pixel():
    e, m = mvsgeom.photometric_error(
        _src(C=3, seed=1), _with_hole(_src(C=3, seed=2), NAN), _disparity(), _K(), _K(), _T()
    )
    _, m0 = mvsgeom.photometric_error(
        _src(C=3, seed=1), _src(C=3, seed=2), _disparity(), _K(), _K(), _T()
    )
    assert torch.isfinite(e).all() and (m0 & ~m).any()


def test_photometric_error_gradcheck_with_a_nan_reference_pixel():
    K = torch.tensor([[[20.0, 0, 7.5], [0, 20.0, 5.5], [0, 0, 1]]], dtype=F64)
    hole = torch.zeros(1, 3, 12, 16, dtype=torch.bool)
    hole[0, :, 3, 3] = True

    def f(ref, src, d):
        return mvsgeom.photometric_error(
            torch.where(hole, torch.full_like(ref, NAN), ref), src, d, K, K, _T()
        )[0]

    g = torch.Generator().manual_seed(3)
    ref = torch.rand(1, 3, 12, 16, generator=g, dtype=F64, requires_grad=True)
    src = torch.rand(1, 3, 12, 16, generator=g, dtype=F64, requires_grad=True)
    d = (0.3 + 0.2 * torch.rand(1, 1, 12, 16, generator=g, dtype=F64)).requires_grad_()
    assert torch.autograd.gradcheck(f, (ref, src, d))


# -- other ops that sample: masked too -----------------------------------------------------------


def test_classical_mvs_with_a_nan_pixel_is_finite():
    images = torch.rand(2, 1, 24, 32, dtype=F64)
    images[1, 0, 12, 16] = NAN
    K = torch.cat([_K(), _K()])
    T = torch.cat([torch.eye(4, dtype=F64)[None], _T()])
    disp, conf = mvsgeom.classical_mvs(
        images, K, T, torch.linspace(0.1, 0.8, 8, dtype=F64), scale=1.0, aggregation="none"
    )
    assert torch.isfinite(disp).all() and torch.isfinite(conf).all()


def test_geometric_cost_volume_gradients_with_nan_disparities():
    d_ref = _disparity().clone()
    d_ref[0, 0, 3, 3] = NAN
    d_src = _disparity().clone()
    d_src[0, 0, 10:12, 10:12] = INF
    d_ref.requires_grad_()
    vol, mask = mvsgeom.geometric_cost_volume(d_ref, d_src, _planes(), _K(), _K(), _T())
    vol.sum().backward()
    assert torch.isfinite(vol).all() and torch.isfinite(d_ref.grad).all() and mask.any()


# -- fusion colours ------------------------------------------------------------------------------


def _fusion_inputs():
    K = torch.cat([_K(), _K()])
    T = torch.cat([torch.eye(4, dtype=F64)[None], _T()])
    return torch.full((2, 1, 24, 32), 2.0, dtype=F64), K, T


@pytest.mark.parametrize("bad", list(BAD))
def test_fuse_depth_maps_all_non_finite_colours_are_zero_and_counted(bad):
    depths, K, T = _fusion_inputs()
    cloud = mvsgeom.fuse_depth_maps(
        depths, K, T, min_consistent=1, images=torch.full((2, 3, 24, 32), BAD[bad], dtype=F64)
    )
    plain = mvsgeom.fuse_depth_maps(depths, K, T, min_consistent=1)
    assert len(cloud) == len(plain) > 0 and torch.equal(cloud.points, plain.points)
    assert (cloud.colors == 0).all() and cloud.report["nonfinite_color"] == len(cloud)


def test_fuse_depth_maps_one_nan_colour_leaves_the_others():
    depths, K, T = _fusion_inputs()
    images = torch.rand(2, 3, 24, 32, dtype=F64)
    broken = images.clone()
    broken[0, 2, 8, 9] = NAN
    a = mvsgeom.fuse_depth_maps(depths, K, T, min_consistent=1, images=broken)
    b = mvsgeom.fuse_depth_maps(depths, K, T, min_consistent=1, images=images)
    hit = (a.view == 0) & (a.pixel[:, 0] == 9) & (a.pixel[:, 1] == 8)
    assert (
        int(hit.sum()) == 1
        and a.report["nonfinite_color"] == 1
        and b.report["nonfinite_color"] == 0
    )
    assert a.colors[hit][0, 2] == 0 and torch.equal(
        a.colors[hit][0, :2], b.colors[hit][0, :2]
    )  # per value
    assert torch.equal(a.colors[~hit], b.colors[~hit])


# -- empty warps -----------------------------------------------------------------------------------


EMPTY = {  # (B, C, source size, reference map size)
    "H=0": (1, 2, (0, 32), (0, 32)),
    "W=0": (1, 2, (24, 0), (24, 0)),
    "B=0": (0, 2, (24, 32), (24, 32)),
    "C=0": (1, 0, (24, 32), (24, 32)),
    "empty source": (1, 2, (0, 32), (24, 32)),
    "empty reference": (1, 2, (24, 32), (0, 32)),
}


@pytest.mark.parametrize("case", list(EMPTY))
def test_warp_by_disparity_empty_dimensions(case):
    B, C, (Hs, Ws), (H, W) = EMPTY[case]
    warped, mask = mvsgeom.warp_by_disparity(
        torch.rand(B, C, Hs, Ws, dtype=F64),
        torch.full((B, 1, H, W), 0.5, dtype=F64),
        _K(B),
        _K(B),
        _T(B),
    )
    assert warped.shape == (B, C, H, W) and mask.shape == (B, 1, H, W)
    assert not mask.any() and (warped == 0).all()


def test_photometric_error_of_empty_images():
    e, m = mvsgeom.photometric_error(
        torch.rand(1, 3, 0, 32, dtype=F64),
        torch.rand(1, 3, 0, 32, dtype=F64),
        torch.rand(1, 1, 0, 32, dtype=F64),
        _K(),
        _K(),
        _T(),
    )
    assert e.shape == (1, 3, 0, 32) and m.shape == (1, 1, 0, 32)


# -- depth metrics ---------------------------------------------------------------------------------

INLIERS = [f"inlier_{k}" for k in (1, 3, 5, 10)]


def test_depth_metrics_exact_prediction_of_a_constant_ground_truth_is_all_inliers():
    gt = torch.full((1, 1, 4, 4), 2.0)
    m = mvsgeom.depth_metrics(gt.clone(), gt)
    assert all(m[k].item() == 100.0 for k in INLIERS) and m["L1"].item() == 0


def test_depth_metrics_exact_prediction_is_all_inliers():
    gt = 1 + torch.rand(2, 1, 5, 6, dtype=F64)
    m = mvsgeom.depth_metrics(gt.clone(), gt)
    assert all((m[k] == 100).all() for k in INLIERS)


def test_depth_metrics_constant_ground_truth_counts_only_exact_pixels():
    gt = torch.full((1, 1, 2, 2), 2.0, dtype=F64)
    pred = torch.tensor([2.0, 2.0, 2.0, 2.1], dtype=F64).reshape(1, 1, 2, 2)
    m = mvsgeom.depth_metrics(pred, gt)
    assert all(m[k].item() == 75.0 for k in INLIERS)


@pytest.mark.parametrize("tiny", [1e-30, 1e-45, 1e-9])
@pytest.mark.parametrize("which", ["pred", "gt"])
def test_depth_metrics_of_subnormal_depths_are_invalid_not_inf(tiny, which):
    gt = torch.full((1, 1, 4, 4), 2.0)
    other = torch.full_like(gt, tiny)
    pred, ref = (other, gt) if which == "pred" else (gt, other)
    m = mvsgeom.depth_metrics(pred, ref)
    assert all(torch.isfinite(v).all() for v in m.values()) and m["valid_pixels"].item() == 0


def test_depth_metrics_extreme_valid_ratios_stay_finite_in_float32():
    gt = torch.full((1, 1, 64, 64), 2e-8)
    pred = torch.full_like(gt, 9.9e9)
    m = mvsgeom.depth_metrics(pred, gt)
    assert m["valid_pixels"].item() == 64 * 64
    assert all(torch.isfinite(v).all() for v in m.values()), {k: v.item() for k, v in m.items()}


@pytest.mark.parametrize("bad", [INF, -INF, NAN, -0.0, 1e10])
def test_depth_metrics_invalid_predictions_are_left_out(bad):
    gt = torch.tensor([1.0, 2.0, 3.0, 4.0]).reshape(1, 1, 2, 2)
    pred = gt.clone()
    pred[0, 0, 0, 0] = bad
    m = mvsgeom.depth_metrics(pred, gt)
    assert m["valid_pixels"].item() == 3 and m["L1"].item() == 0 and m["inlier_1"].item() == 100


# -- ATVSNet: non-finite pixels, dtypes, memory ----------------------------------------------------

TINY = ATVSNetConfig.tiny()


def _net(dtype=torch.float32, norm="instance"):
    torch.manual_seed(0)
    return ATVSNet(dataclasses.replace(TINY, norm=norm)).to(dtype).eval()


def _inputs(B=1, H=32, W=64, D=8, dtype=torch.float32, seed=0):
    g = torch.Generator().manual_seed(seed)
    V = 2
    K = torch.tensor([[0.8 * W, 0, (W - 1) / 2], [0, 0.8 * W, (H - 1) / 2], [0, 0, 1]], dtype=dtype)
    T = torch.eye(4, dtype=dtype).repeat(B, V, 1, 1)
    T[:, 1, 0, 3] = -0.1
    planes = mvsgeom.disparity_planes(0.15, 0.05, D).to(dtype).expand(B, D).clone()
    images = torch.randn(B, V, 3, H, W, generator=g, dtype=dtype)
    return dict(images=images, K=K.expand(B, V, 3, 3).clone(), cam_T_world=T, planes=planes)


FIELDS = ("disparity", "depth", "confidence", "initial_disparity", "logits")


@pytest.mark.parametrize("bad", list(BAD))
def test_atvsnet_non_finite_reference_pixel_is_masked_and_marked(bad):
    x = _inputs()
    broken = x["images"].clone()
    broken[0, 0, 1, 5, 7] = BAD[bad]
    zeroed = x["images"].clone()
    zeroed[0, 0, :, 5, 7] = 0  # the documented replacement: the standardised mean
    net = _net()
    with torch.no_grad():
        out = net(**{**x, "images": broken})
        want = net(**{**x, "images": zeroed})
    for f in FIELDS:
        assert torch.isfinite(getattr(out, f)).all(), f
    assert (
        out.disparity[0, 0, 5, 7] == 0
        and out.confidence[0, 0, 5, 7] == 0
        and out.depth[0, 0, 5, 7] == 0
    )
    keep = torch.ones_like(out.disparity, dtype=torch.bool)
    keep[0, 0, 5, 7] = False
    assert (
        torch.equal(out.disparity[keep], want.disparity[keep]) and (out.disparity[keep] > 0).all()
    )
    assert torch.equal(out.logits, want.logits)


def test_atvsnet_non_finite_source_image_leaves_the_reference_estimated():
    x = _inputs()
    x["images"][0, 1] = NAN
    with torch.no_grad():
        out = _net()(**x)
    assert all(torch.isfinite(getattr(out, f)).all() for f in FIELDS) and (out.disparity > 0).all()


def test_atvsnet_all_nan_reference_gives_no_estimate_anywhere():
    x = _inputs()
    x["images"][0, 0] = NAN
    with torch.no_grad():
        out = _net()(**x)
    assert (
        (out.disparity == 0).all()
        and (out.confidence == 0).all()
        and torch.isfinite(out.logits).all()
    )


def test_atvsnet_training_gradients_are_finite_with_a_nan_pixel():
    x = _inputs()
    x["images"][0, 1, 2, 10, 20] = NAN
    net = _net().train()
    out = net(**x)
    (out.disparity.mean() + sum(s.mean() for s in out.stack_disparities)).backward()
    grads = [p.grad for p in net.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)


def test_atvsnet_float64_inputs_into_a_float32_model_are_cast():
    x = _inputs()
    net = _net()
    with torch.no_grad():
        a = net(**x)
        b = net(**{k: v.double() for k, v in x.items()})
    assert b.disparity.dtype == torch.float32
    torch.testing.assert_close(b.disparity, a.disparity, rtol=1e-5, atol=1e-6)


def test_atvsnet_float32_inputs_into_a_float64_model_are_cast():
    x = _inputs()
    with torch.no_grad():
        out = _net(F64)(**x)
    assert out.disparity.dtype == F64 and torch.isfinite(out.disparity).all()


def test_predict_scene_refuses_planes_whose_volumes_cannot_fit_naming_num_planes():
    """The memory check before the network runs (``predict_scene``, under every command) names the
    flag a user sets, ``--num-planes``, not the model's argument ``planes``."""
    from atvsnet.pipelines.predict import predict_scene
    from mvsgeom.synthetic import synthetic_scene

    scene = synthetic_scene(0, views=2, height=32, width=64, natural_textures=0)
    D = 8 * 10**6  # ~ hundreds of GiB of cost volume at 32x64
    with pytest.raises(ValueError, match=r"^--num-planes 8000000: the network at 32x64 .* GiB"):
        predict_scene(_net(), scene, num_planes=D, size=(32, 64))


def test_inference_memory_is_a_lower_bound_of_the_cost_volume():
    """The estimate covers at least the concatenation volume the sweep builds: 2F float32 channels."""
    cfg = TINY
    est = atvsnet.pipelines.predict.inference_memory(
        cfg, batch=2, views=3, height=64, width=96, num_planes=32
    )
    concat = 2 * 2 * cfg.feature_channels * 32 * 16 * 24 * 4
    assert est >= concat and est == 2 * atvsnet.pipelines.predict.inference_memory(
        cfg, batch=1, views=3, height=64, width=96, num_planes=32
    )


@pytest.mark.parametrize("hole", [False, True])
def test_the_sync_free_path_of_other_devices_gives_the_same_sweep(monkeypatch, hole):
    """On CUDA the hole indicator is always sampled (no host sync); forced here on the CPU, it gives
    bit for bit what the CPU's finite shortcut gives, with and without a hole."""
    import mvsgeom.core._sampling as sampling

    src = _with_hole(_src(), NAN) if hole else _src()
    a = mvsgeom.plane_sweep(src, _planes(), _K(), _K(), _T())
    wa = mvsgeom.warp_by_disparity(src, _disparity(), _K(), _K(), _T())
    monkeypatch.setattr(sampling, "_CHECKED_DEVICES", ())
    b = mvsgeom.plane_sweep(src, _planes(), _K(), _K(), _T())
    wb = mvsgeom.warp_by_disparity(src, _disparity(), _K(), _K(), _T())
    for x, y in ((a, b), (wa, wb)):
        assert torch.equal(x[0], y[0]) and torch.equal(x[1], y[1])


def test_atvsnet_gradient_wrt_images_is_finite_and_zero_at_a_nan_pixel():
    x = _inputs()
    x["images"][0, 0, 0, 3, 3] = NAN
    images = x["images"].requires_grad_()
    _net()(**x).disparity.sum().backward()
    assert torch.isfinite(images.grad).all() and (images.grad[0, 0, :, 3, 3] == 0).all()
    assert images.grad.abs().sum() > 0
