"""Self-supervised losses (mvsgeom.core.selfsup): exact synthetic scenes, gradients, masks, degenerate rigs."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import mvsgeom.testing as mt
from mvsgeom import (
    ShapeError,
    disparity_smoothness,
    geometric_consistency,
    photometric_reconstruction,
    relative_pose,
    self_supervised_loss,
)
from mvsgeom.synthetic import patches as _scenes

F64 = torch.float64


def _scene(height=96, width=128, *, views=3, card=True, baseline=0.3):
    s = _scenes.default_scene(views, height, width, card=card, baseline=baseline, dtype=F64)
    depth = s["depth"]
    disp = torch.where(depth > 0, 1 / depth.clamp_min(1e-12), torch.zeros_like(depth))
    return s["images"][None], disp[None], s["K"][None], s["cam_T_world"][None]


def _pair_args(images, K, T, ref=0):
    V = images.shape[1]
    others = [n for n in range(V) if n != ref]
    src_T_ref = torch.stack([relative_pose(T[:, ref], T[:, n]) for n in others], 1)
    return images[:, ref], images[:, others], K[:, ref], K[:, others], src_T_ref


@pytest.fixture(scope="module")
def scene():
    return _scene()


# ----------------------------------------------------------------------------------------------
# exact scenes: the ground truth is where the loss is lowest


@pytest.mark.parametrize("ref", [0, 1])
@pytest.mark.parametrize("scale", [0.95, 1.05])
def test_photometric_lower_at_gt_than_at_scaled_gt_per_pixel(scene, ref, scale):
    images, disp, K, T = scene
    img_ref, sources, K_ref, K_src, src_T_ref = _pair_args(images, K, T, ref)
    gt, m_gt = photometric_reconstruction(img_ref, sources, disp[:, ref], K_ref, K_src, src_T_ref)
    off, m_off = photometric_reconstruction(
        img_ref, sources, scale * disp[:, ref], K_ref, K_src, src_T_ref
    )
    both = m_gt & m_off
    assert both.double().mean() > 0.9
    share = (gt[both] < off[both]).double().mean()
    assert share >= 0.95, f"GT lower on only {float(share):.3f} of valid pixels"


def test_combined_loss_minimal_at_scale_one(scene):
    images, disp, K, T = scene
    scales = torch.linspace(0.8, 1.2, 21, dtype=F64)
    losses = torch.stack([self_supervised_loss(images, s * disp, K, T).total for s in scales])
    assert int(losses.argmin()) == 10, losses
    # and it grows monotonically away from 1 on both sides
    assert bool((losses[:10].diff() < 0).all()) and bool((losses[10:].diff() > 0).all()), losses


def test_geometric_consistency_zero_at_gt_and_relative_off_it(scene):
    images, disp, K, T = scene
    src_T_ref = relative_pose(T[:, 0], T[:, 1])
    r, m = geometric_consistency(
        disp[:, 0], disp[:, 1], K[:, 0], K[:, 1], src_T_ref, mode="bilinear"
    )
    assert m.double().mean() > 0.8
    # exact maps agree up to interpolation, except across the card's depth edges
    assert (r[m] < 1e-3).double().mean() > 0.97
    # the source 10 % nearer everywhere: d* = 1.1 d, so r = 0.1 / 2.1 on the smooth parts
    r2, m2 = geometric_consistency(
        disp[:, 0], 1.1 * disp[:, 1], K[:, 0], K[:, 1], src_T_ref, mode="bilinear"
    )
    assert abs(float(r2[m2].median()) - 0.1 / 2.1) < 2e-3


def test_geometric_consistency_matches_its_formula():
    """r = |d* - d| / (d* + d) where the rescaled source disparity d* >= d (identity pose: d* = d_src)."""
    K = torch.tensor([[[30.0, 0, 7.5], [0, 30.0, 5.5], [0, 0, 1]]], dtype=F64)
    d_ref = 0.2 + torch.rand(1, 1, 12, 16, dtype=F64)
    d_src = d_ref + torch.rand(1, 1, 12, 16, dtype=F64)
    r, m = geometric_consistency(d_ref, d_src, K, K, torch.eye(4, dtype=F64)[None])
    assert bool(m.all())
    torch.testing.assert_close(r, (d_src - d_ref) / (d_src + d_ref))


def test_auto_mask_drops_pixels_without_parallax():
    """A textureless strip (the same in every view) is explained by the identity warp: masked."""
    images, disp, K, T = _scene(48, 64, card=False)
    images = images.clone()
    images[..., :, :24] = 0.5  # constant band in every view (wider than the parallax)
    args = _pair_args(images, K, T)
    _, m_plain = photometric_reconstruction(*args[:2], disp[:, 0], *args[2:])
    _, m_auto = photometric_reconstruction(*args[:2], disp[:, 0], *args[2:], auto_mask=True)
    assert bool(m_plain[..., 2:-2, 4:14].all())
    assert not bool(m_auto[..., 2:-2, 4:14].any())
    assert m_auto[..., 30:].double().mean() > 0.8  # textured part kept


def test_min_over_sources_is_occlusion_aware():
    """With one useless (constant) source the loss equals the loss from the good source alone."""
    images, disp, K, T = _scene(24, 32, card=False)
    ref, sources, K_ref, K_src, src_T_ref = _pair_args(images, K, T)
    good, m_good = photometric_reconstruction(
        ref, sources[:, :1], disp[:, 0], K_ref, K_src[:, :1], src_T_ref[:, :1]
    )
    bad_sources = torch.cat([sources[:, :1], torch.full_like(sources[:, 1:], 5.0)], 1)
    both, m_both = photometric_reconstruction(ref, bad_sources, disp[:, 0], K_ref, K_src, src_T_ref)
    assert bool((both[m_good] <= good[m_good] + 1e-12).all())
    torch.testing.assert_close(both[m_good], good[m_good])


# ----------------------------------------------------------------------------------------------
# gradients


def _small(seed=0, views=3, height=10, width=12):
    images, disp, K, T = _scene(height, width, views=views, card=True, baseline=0.3)
    g = torch.Generator().manual_seed(seed)
    disp = disp * (
        1 + 0.05 * torch.rand(disp.shape, generator=g, dtype=F64)
    )  # off the exact solution
    return images, disp, K, T


def test_gradcheck_photometric_reconstruction():
    images, disp, K, T = _small(height=6, width=6)
    ref, sources, K_ref, K_src, src_T_ref = _pair_args(images, K, T)
    leaves = [x.clone().requires_grad_() for x in (ref, sources, disp[:, 0], K_ref, src_T_ref)]

    def f(r, s, d, k, t):
        return photometric_reconstruction(r, s, d, k, K_src, t)[0]

    assert torch.autograd.gradcheck(f, leaves, eps=1e-6, atol=1e-5)


def test_gradcheck_geometric_consistency_and_smoothness():
    images, disp, K, T = _small(1)
    src_T_ref = relative_pose(T[:, 0], T[:, 1])
    d0, d1 = (disp[:, v].clone().requires_grad_() for v in (0, 1))
    assert torch.autograd.gradcheck(
        lambda a, b: geometric_consistency(a, b, K[:, 0], K[:, 1], src_T_ref, mode="bilinear")[0],
        (d0, d1),
        eps=1e-7,
        atol=1e-5,
    )
    img = images[:, 0].clone().requires_grad_()
    assert torch.autograd.gradcheck(
        lambda d, i: disparity_smoothness(d, i), (d0, img), eps=1e-6, atol=1e-5
    )


def test_gradcheck_combined():
    images, disp, K, T = _small(2, views=2, height=6, width=6)
    im, d = images.clone().requires_grad_(), disp.clone().requires_grad_()
    assert torch.autograd.gradcheck(
        lambda a, b: self_supervised_loss(a, b, K, T, auto_mask=True).total,
        (im, d),
        eps=1e-6,
        atol=1e-5,
    )


@pytest.mark.parametrize("bad", [0.0, -0.5, float("nan"), float("inf"), float("-inf")])
def test_invalid_pixels_pass_no_gradient(bad):
    images, disp, K, T = _small(3)
    disp = disp.clone()
    holes = torch.zeros_like(disp, dtype=torch.bool)
    holes[:, :, :, 2:5, 3:7] = True
    disp[holes] = bad
    d = disp.requires_grad_()
    out = self_supervised_loss(images, d, K, T)
    assert torch.isfinite(out.total)
    (g,) = torch.autograd.grad(out.total, d)
    assert bool(torch.isfinite(g).all())
    assert bool((g[holes] == 0).all())
    assert bool((g[~holes] != 0).any())


def test_all_invalid_gives_exact_zero():
    images, disp, K, T = _small()
    d = torch.zeros_like(disp).requires_grad_()
    out = self_supervised_loss(images, d, K, T)
    assert float(out.total.detach()) == 0.0 and float(out.valid_fraction) == 0.0
    (g,) = torch.autograd.grad(out.total, d)
    assert bool((g == 0).all())


@settings(max_examples=25)
@given(rig=mt.degenerate_rigs(batch_size=2), data=st.data())
def test_finite_on_degenerate_rigs(rig, data):
    H, W = rig.sizes[0]
    lo, hi = rig.planes(2, margin=1.5).unbind(1)
    maps = lo[:, None, None, None, None] + (hi - lo)[:, None, None, None, None] * torch.rand(
        2, 2, 1, H, W, dtype=F64
    )
    maps = data.draw(mt.holes(maps, max_fraction=0.5))
    images = torch.stack([data.draw(mt.images(2, 3, (H, W), lo=0.0, hi=1.0)) for _ in range(2)], 1)
    im, d = images.requires_grad_(), maps.requires_grad_()
    out = self_supervised_loss(im, d, rig.K, rig.cam_T_world)
    for name in ("total", "photometric", "geometric", "smoothness"):
        assert torch.isfinite(getattr(out, name)), (rig.kind, name)
    g_im, g_d = torch.autograd.grad(out.total, (im, d))
    assert bool(torch.isfinite(g_im).all() and torch.isfinite(g_d).all()), rig.kind
    bad = ~(torch.isfinite(maps) & (maps > 0))
    assert bool((g_d[bad] == 0).all()), rig.kind


@settings(max_examples=15)
@given(rig=mt.camera_rigs(num_views=3, different_sizes=True), data=st.data())
def test_sources_of_other_sizes(rig, data):
    """Sources may have other sizes than the reference (without auto-mask): finite, in [0, 1 + L1]."""
    Hs = max(s[0] for s in rig.sizes[1:])
    Ws = max(s[1] for s in rig.sizes[1:])
    if any(s != (Hs, Ws) for s in rig.sizes[1:]):
        rig = rig.subset([0, 1])
    H, W = rig.sizes[0]
    ref = data.draw(mt.images(1, 3, (H, W), lo=0.0, hi=1.0))
    sources = torch.stack(
        [data.draw(mt.images(1, 3, rig.sizes[n], lo=0.0, hi=1.0)) for n in range(1, rig.num_views)],
        1,
    )
    d = rig.planes(1)[:, :1, None, None].expand(1, 1, H, W).clone()
    src_T_ref = torch.stack([rig.relative_pose(n) for n in range(1, rig.num_views)], 1)
    loss, mask = photometric_reconstruction(ref, sources, d, rig.K[:, 0], rig.K[:, 1:], src_T_ref)
    assert bool(torch.isfinite(loss).all()) and bool((loss >= 0).all()) and bool((loss <= 1).all())
    assert bool((loss[~mask] == 0).all())


# ----------------------------------------------------------------------------------------------
# bad input


def test_errors_name_the_argument():
    images, disp, K, T = _small()
    with pytest.raises(ShapeError, match="images: need at least 2 views"):
        self_supervised_loss(images[:, :1], disp[:, :1], K[:, :1], T[:, :1])
    with pytest.raises(ShapeError, match="disparities"):
        self_supervised_loss(images, disp[..., :5], K, T)
    with pytest.raises(ValueError, match="geometric_weight"):
        self_supervised_loss(images, disp, K, T, geometric_weight=-1.0)
    ref, sources, K_ref, K_src, src_T_ref = _pair_args(images, K, T)
    with pytest.raises(ValueError, match="alpha"):
        photometric_reconstruction(ref, sources, disp[:, 0], K_ref, K_src, src_T_ref, alpha=2.0)
    with pytest.raises(ValueError, match="window_size"):
        photometric_reconstruction(ref, sources, disp[:, 0], K_ref, K_src, src_T_ref, window_size=4)
    with pytest.raises(ShapeError, match="auto_mask"):
        photometric_reconstruction(
            ref, sources[..., :8], disp[:, 0], K_ref, K_src, src_T_ref, auto_mask=True
        )
    with pytest.raises(ShapeError, match="K_src"):
        photometric_reconstruction(ref, sources, disp[:, 0], K_ref, K_src[:, 0], src_T_ref)


# ----------------------------------------------------------------------------------------------
# robust residual mask (outlier_percentile at the initial disparities)


def test_outlier_percentile_drops_the_pixels_worst_at_the_initial_disparity(scene):
    images, disp, K, T = scene
    g = torch.Generator().manual_seed(3)
    initial = disp * (1 + 0.1 * torch.randn(disp.shape, generator=g, dtype=F64))  # a rough start
    current = disp * 1.02
    ref, sources, K_ref, K_src, src_T_ref = _pair_args(images, K, T, 0)
    # slow reference, view 0 only (P = 1, no auto-mask, no geometric term)
    e0, m0 = photometric_reconstruction(ref, sources, initial[:, 0], K_ref, K_src, src_T_ref)
    threshold = torch.quantile(e0[m0], 0.8)
    e, m = photometric_reconstruction(ref, sources, current[:, 0], K_ref, K_src, src_T_ref)
    keep = m & (~m0 | (e0 <= threshold))
    want = e[keep].sum() / keep.sum()
    got = self_supervised_loss(
        images,
        current[:, :1],
        K,
        T,
        auto_mask=False,
        initial_disparities=initial[:, :1],
        outlier_percentile=80.0,
    )
    assert torch.allclose(got.photometric, want, rtol=1e-10)
    assert 0.15 < float(1 - keep.double().sum() / m.double().sum()) < 0.25  # about a fifth dropped
    everything = self_supervised_loss(
        images,
        current[:, :1],
        K,
        T,
        auto_mask=False,
        initial_disparities=initial[:, :1],
        outlier_percentile=100.0,
    )
    plain = self_supervised_loss(images, current[:, :1], K, T, auto_mask=False)
    assert torch.allclose(everything.photometric, plain.photometric, rtol=1e-12)


def test_outlier_pixels_pass_no_gradient():
    images, disp, K, T = _small()
    initial = disp.clone()
    initial[..., :, :4] *= 1.5  # a bad start on the left: those pixels fit worst there
    d = disp[:, :1].clone().requires_grad_()
    # alpha = 0 (L1 only): a pixel's error depends on its own disparity alone (no SSIM window)
    loss = self_supervised_loss(
        images,
        d,
        K,
        T,
        auto_mask=False,
        geometric_weight=0.0,
        smoothness_weight=0.0,
        alpha=0.0,
        initial_disparities=initial[:, :1],
        outlier_percentile=50.0,
    )
    loss.total.backward()
    ref, sources, K_ref, K_src, src_T_ref = _pair_args(images, K, T, 0)
    e0, m0 = photometric_reconstruction(
        ref, sources, initial[:, 0], K_ref, K_src, src_T_ref, alpha=0.0
    )
    dropped = m0 & (e0 > torch.quantile(e0[m0], 0.5))
    assert bool(dropped.any()) and bool((d.grad[:, 0][dropped] == 0).all())
    assert bool(torch.isfinite(d.grad).all()) and bool((d.grad[:, 0][~dropped] != 0).any())


def test_outlier_percentile_errors_name_the_argument():
    images, disp, K, T = _small()
    with pytest.raises(ValueError, match="outlier_percentile"):
        self_supervised_loss(images, disp, K, T, initial_disparities=disp, outlier_percentile=0.0)
    with pytest.raises(ValueError, match="initial_disparities"):
        self_supervised_loss(images, disp, K, T, outlier_percentile=90.0)
    with pytest.raises(ShapeError, match="initial_disparities"):
        self_supervised_loss(
            images, disp, K, T, initial_disparities=disp[:, :1], outlier_percentile=90.0
        )
    with pytest.raises(ValueError, match="outlier_prior_weight"):
        self_supervised_loss(
            images,
            disp,
            K,
            T,
            initial_disparities=disp,
            outlier_percentile=90.0,
            outlier_prior_weight=-1.0,
        )


def test_outlier_prior_pulls_only_the_dropped_pixels_to_the_start():
    images, disp, K, T = _small()
    initial = disp.clone()
    initial[..., :, :4] *= 1.5
    d = (disp[:, :1] * 1.1).requires_grad_()
    opts = dict(
        auto_mask=False,
        photometric_weight=0.0,
        geometric_weight=0.0,
        smoothness_weight=0.0,
        initial_disparities=initial[:, :1],
        outlier_percentile=50.0,
    )
    (g,) = torch.autograd.grad(
        self_supervised_loss(images, d, K, T, outlier_prior_weight=1.0, **opts).total, d
    )
    ref, sources, K_ref, K_src, src_T_ref = _pair_args(images, K, T, 0)
    e0, m0 = photometric_reconstruction(ref, sources, initial[:, 0], K_ref, K_src, src_T_ref)
    e, m = photometric_reconstruction(ref, sources, d[:, 0].detach(), K_ref, K_src, src_T_ref)
    dropped = m & m0 & (e0 > torch.quantile(e0[m0], 0.5))
    assert bool(dropped.any()) and bool((g[:, 0][~dropped] == 0).all())
    # d > d0 or d < d0 on each dropped pixel: the gradient of |d - d0| has that sign
    want = torch.sign(d[:, 0] - initial[:, 0]).detach() / (
        initial[:, 0].numel() * initial[:, 0][initial[:, 0] > 0].mean()
    )
    assert torch.allclose(g[:, 0][dropped], want[dropped], rtol=1e-9)
