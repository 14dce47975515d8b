"""concat_volume, variance_volume (streamed) and groupwise_correlation against the reference."""

from __future__ import annotations

import pytest
import reference as R
import torch
from conftest import assert_close, grads_of, weighted_sum
from hypothesis import given, settings
from hypothesis import strategies as st

import mvsgeom.testing as mt
from mvsgeom import concat_volume, groupwise_correlation, variance_volume

F64 = torch.float64
shapes = st.tuples(
    st.integers(1, 2), st.integers(1, 4), st.integers(1, 3), st.integers(1, 4), st.integers(1, 4)
)


def _vol(data, B, C, D, H, W):
    return data.draw(mt.images(B, C * D, (H, W))).reshape(B, C, D, H, W)


class TestConcatVolume:
    @settings(max_examples=25)
    @given(shape=shapes, data=st.data())
    def test_matches_reference(self, shape, data):
        B, C, D, H, W = shape
        ref, warped = data.draw(mt.images(B, C, (H, W))), _vol(data, *shape)
        out = concat_volume(ref, warped)
        assert out.shape == (B, 2 * C, D, H, W)
        assert torch.equal(out, R.concat_volume(ref, warped))

    def test_gradcheck(self):
        ref = torch.randn(1, 2, 3, 4, dtype=F64, requires_grad=True)
        warped = torch.randn(1, 2, 3, 3, 4, dtype=F64, requires_grad=True)
        assert torch.autograd.gradcheck(concat_volume, (ref, warped))

    def test_exception(self):
        ref, warped = torch.zeros(1, 2, 3, 4), torch.zeros(1, 2, 5, 3, 4)
        with pytest.raises(ValueError, match="ref"):
            concat_volume(ref[0], warped)
        with pytest.raises(ValueError, match="warped"):
            concat_volume(ref, warped[:, :1])
        with pytest.raises(ValueError, match="warped"):
            concat_volume(ref, warped[..., :2])


class TestVarianceVolume:
    @settings(max_examples=25)
    @given(shape=shapes, N=st.integers(1, 4), as_tensor=st.booleans(), data=st.data())
    def test_matches_reference(self, shape, N, as_tensor, data):
        B, C, D, H, W = shape
        ref = data.draw(mt.images(B, C, (H, W)))
        views = [_vol(data, *shape) for _ in range(N)]
        arg = torch.stack(views, 1) if as_tensor else iter(views)
        out = variance_volume(ref, arg)
        assert out.shape == (B, C, D, H, W) and (out >= 0).all()
        assert_close(out, R.variance_volume(ref, views), 1e-9)

    @settings(max_examples=25)
    @given(shape=shapes, perm=st.permutations(range(3)), data=st.data())
    def test_independent_of_source_view_order(self, shape, perm, data):
        B, C, D, H, W = shape
        ref = data.draw(mt.images(B, C, (H, W)))
        views = [_vol(data, *shape) for _ in range(3)]
        assert_close(
            variance_volume(ref, [views[i] for i in perm]), variance_volume(ref, views), 1e-12
        )

    def test_identical_views_give_zero(self):
        ref = torch.randn(2, 3, 4, 5, dtype=F64)
        same = ref[:, :, None].expand(2, 3, 6, 4, 5)
        assert variance_volume(ref, [same, same.clone()]).abs().max() < 1e-12

    def test_gradients_match_reference_and_gradcheck(self):
        ref = torch.randn(1, 2, 3, 4, dtype=F64, requires_grad=True)
        views = [torch.randn(1, 2, 3, 3, 4, dtype=F64, requires_grad=True) for _ in range(2)]
        leaves = {"ref": ref, "v0": views[0], "v1": views[1]}
        g = [
            grads_of(weighted_sum(fn(ref, views)), leaves)
            for fn in (variance_volume, R.variance_volume)
        ]
        for name in leaves:
            assert_close(g[0][name], g[1][name], 1e-10, name)
        assert torch.autograd.gradcheck(lambda r, a, b: variance_volume(r, [a, b]), (ref, *views))
        assert torch.autograd.gradcheck(
            lambda r, v: variance_volume(r, v),
            (ref, torch.stack(views, 1).detach().requires_grad_()),
        )

    def test_does_not_modify_inputs(self):
        ref = torch.randn(1, 2, 3, 4, dtype=F64)
        views = [torch.randn(1, 2, 3, 3, 4, dtype=F64) for _ in range(2)]
        copies = [ref.clone()] + [v.clone() for v in views]
        variance_volume(ref, views)
        assert all(torch.equal(a, b) for a, b in zip([ref, *views], copies))

    def test_exception(self):
        ref = torch.zeros(1, 2, 3, 4)
        w = torch.zeros(1, 2, 5, 3, 4)
        with pytest.raises(ValueError, match="warped_views"):
            variance_volume(ref, [])
        with pytest.raises(ValueError, match="warped_views"):
            variance_volume(ref, [w, w[:, :1]])
        with pytest.raises(ValueError, match="warped_views"):
            variance_volume(ref, torch.zeros(1, 2, 3, 5, 3, 4))  # (B, N, C, D, H, W) with C = 3
        with pytest.raises(ValueError, match="ref"):
            variance_volume(ref[0], [w])


class TestGroupwiseCorrelation:
    @settings(max_examples=25)
    @given(shape=shapes, G=st.sampled_from([1, 2, 4]), data=st.data())
    def test_matches_reference(self, shape, G, data):
        B, C, D, H, W = shape
        C = C * G
        ref, warped = data.draw(mt.images(B, C, (H, W))), _vol(data, B, C, D, H, W)
        out = groupwise_correlation(ref, warped, G)
        assert out.shape == (B, G, D, H, W)
        assert_close(out, R.groupwise_correlation(ref, warped, G), 1e-12)

    def test_gradcheck(self):
        ref = torch.randn(1, 4, 3, 2, dtype=F64, requires_grad=True)
        warped = torch.randn(1, 4, 2, 3, 2, dtype=F64, requires_grad=True)
        assert torch.autograd.gradcheck(lambda a, b: groupwise_correlation(a, b, 2), (ref, warped))

    def test_exception(self):
        ref, warped = torch.zeros(1, 6, 3, 4), torch.zeros(1, 6, 2, 3, 4)
        for bad in (0, 4, -2, 2.0):
            with pytest.raises(ValueError, match="groups"):
                groupwise_correlation(ref, warped, bad)
        with pytest.raises(ValueError, match="warped"):
            groupwise_correlation(ref, warped[:, :3], 3)


@pytest.mark.dtypes(torch.float32, torch.float64, torch.bfloat16)
def test_smoke_on_every_device_and_dtype(device, dtype):
    """The three volumes keep the inputs' device and dtype (bfloat16 included: no geometry)."""
    g = torch.Generator().manual_seed(0)
    ref = torch.randn(2, 4, 3, 5, generator=g).to(device, dtype)
    warped = torch.randn(2, 4, 6, 3, 5, generator=g).to(device, dtype)
    outs = {
        "concat": concat_volume(ref, warped),
        "variance": variance_volume(ref, [warped, warped.flip(2)]),
        "groupwise": groupwise_correlation(ref, warped, 2),
    }
    shapes = {"concat": (2, 8, 6, 3, 5), "variance": (2, 4, 6, 3, 5), "groupwise": (2, 2, 6, 3, 5)}
    for name, out in outs.items():
        assert out.shape == shapes[name] and out.dtype == dtype and out.device == ref.device, name
        assert torch.isfinite(out).all(), name
