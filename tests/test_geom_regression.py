"""expected_disparity (soft argmax) and confidence (MVSNet's 4-plane mass) against the reference."""

from __future__ import annotations

import pytest
import reference as R
import torch
from conftest import assert_close, grads_of, weighted_sum
from hypothesis import given, settings
from hypothesis import strategies as st

import mvsgeom.testing as mt
from mvsgeom import confidence, disparity_planes, expected_disparity

F64 = torch.float64
shapes = st.tuples(st.integers(1, 2), st.integers(1, 6), st.integers(1, 3), st.integers(1, 3))


def _planes(data, B, D, per_pixel, H, W):
    d_min = data.draw(mt.images(1, 1, (1, B), lo=0.0, hi=1.0)).reshape(B)
    interval = data.draw(mt.images(1, 1, (1, B), lo=0.01, hi=0.5)).reshape(B)
    planes = disparity_planes(d_min, interval, D)
    if per_pixel:
        planes = planes[:, :, None, None] * (
            1 + 0.1 * data.draw(mt.images(B, 1, (H, W), lo=0.0, hi=1.0))
        )
    return planes


class TestExpectedDisparity:
    @settings(max_examples=30)
    @given(shape=shapes, per_pixel=st.booleans(), five_d=st.booleans(), data=st.data())
    def test_matches_reference(self, shape, per_pixel, five_d, data):
        B, D, H, W = shape
        logits = data.draw(mt.images(B, D, (H, W), lo=-20.0, hi=20.0))
        planes = _planes(data, B, D, per_pixel, H, W)
        arg = logits[:, None] if five_d else logits
        d, p = expected_disparity(arg, planes, return_probability=True)
        dr, pr = R.expected_disparity(logits, planes, return_probability=True)
        assert d.shape == (B, 1, H, W) and p.shape == (B, D, H, W)
        assert_close(d, dr, 1e-12)
        assert_close(p, pr, 1e-12)
        assert_close(expected_disparity(arg, planes), d, 0)

    def test_extreme_logits_stay_finite(self):
        logits = torch.tensor([[1e4, -1e4, 0.0]], dtype=F64)[:, :, None, None]
        d = expected_disparity(logits, torch.tensor([[0.1, 0.2, 0.3]], dtype=F64))
        assert_close(d, torch.full((1, 1, 1, 1), 0.1, dtype=F64), 1e-12)

    def test_gradients(self):
        logits = torch.randn(2, 4, 2, 3, dtype=F64, requires_grad=True)
        planes = torch.rand(2, 4, dtype=F64).cumsum(1).requires_grad_()
        leaves = {"logits": logits, "planes": planes}
        g = [
            grads_of(weighted_sum(fn(logits, planes)), leaves)
            for fn in (expected_disparity, R.expected_disparity)
        ]
        for name in leaves:
            assert_close(g[0][name], g[1][name], 1e-10, name)
        assert torch.autograd.gradcheck(expected_disparity, (logits, planes))

    def test_exception(self):
        logits, planes = torch.zeros(1, 4, 2, 3), torch.zeros(1, 4)
        with pytest.raises(ValueError, match="logits"):
            expected_disparity(logits[0], planes)
        with pytest.raises(ValueError, match="logits"):
            expected_disparity(logits[:, None].expand(1, 2, 4, 2, 3), planes)
        with pytest.raises(ValueError, match="planes"):
            expected_disparity(logits, planes[:, :3])
        with pytest.raises(ValueError, match="planes"):
            expected_disparity(logits, torch.zeros(1, 4, 2, 2))


class TestConfidence:
    @settings(max_examples=30)
    @given(shape=shapes, per_pixel=st.booleans(), data=st.data())
    def test_matches_reference(self, shape, per_pixel, data):
        B, D, H, W = shape
        planes = _planes(data, B, D, per_pixel, H, W)
        logits = data.draw(mt.images(B, D, (H, W), lo=-5.0, hi=5.0))
        d, p = expected_disparity(logits, planes, return_probability=True)
        c = confidence(p, planes, d)
        assert c.shape == (B, 1, H, W)
        assert_close(c, R.confidence(p, planes, d), 1e-12)
        assert ((c >= -1e-12) & (c <= 1 + 1e-12)).all()

    @settings(max_examples=30)
    @given(shape=shapes, data=st.data())
    def test_estimates_off_the_planes(self, shape, data):
        """Estimates below, between and beyond the planes: the window is clipped to the volume."""
        B, D, H, W = shape
        planes = _planes(data, B, D, False, H, W)
        p = data.draw(mt.images(B, D, (H, W), lo=0.0, hi=1.0))
        p = p / p.sum(1, keepdim=True).clamp_min(1e-9)
        span = planes[:, -1] - planes[:, 0] + 0.1
        d = (
            planes[:, :1, None, None]
            - 0.05
            + span[:, None, None, None] * data.draw(mt.images(B, 1, (H, W), lo=-0.5, hi=1.5))
        )
        assert_close(confidence(p, planes, d), R.confidence(p, planes, d), 1e-12)

    def test_mvsnet_window(self):
        p = torch.tensor([0.05, 0.1, 0.2, 0.3, 0.2, 0.1, 0.05], dtype=F64)[None, :, None, None]
        planes = torch.linspace(0.0, 0.6, 7, dtype=F64)[None]
        for d, want in (
            (0.35, 0.1 + 0.2 + 0.3 + 0.2),
            (0.0, 0.05 + 0.1 + 0.2),
            (0.6, 0.1 + 0.05),
            (0.19, 0.05 + 0.1 + 0.2 + 0.3),
        ):
            got = confidence(p, planes, torch.full((1, 1, 1, 1), d, dtype=F64))
            assert_close(got, torch.full((1, 1, 1, 1), want, dtype=F64), 1e-12, f"d={d}")

    def test_descending_planes_match_ascending(self):
        p = torch.softmax(torch.randn(2, 6, 3, 3, dtype=F64), 1)
        planes = torch.linspace(0.1, 0.6, 6, dtype=F64)[None].expand(2, 6)
        d = expected_disparity(torch.log(p), planes)
        assert_close(confidence(p.flip(1), planes.flip(1), d), confidence(p, planes, d), 1e-12)

    def test_gradients(self):
        p = torch.softmax(torch.randn(1, 5, 2, 3, dtype=F64), 1).requires_grad_()
        planes = torch.linspace(0.1, 0.5, 5, dtype=F64)[None]
        d = torch.full((1, 1, 2, 3), 0.27, dtype=F64)
        g = [
            grads_of(weighted_sum(fn(p, planes, d)), {"p": p})["p"]
            for fn in (confidence, R.confidence)
        ]
        assert_close(g[0], g[1], 1e-12)
        assert torch.autograd.gradcheck(lambda q: confidence(q, planes, d), (p,))

    def test_exception(self):
        p, planes, d = torch.zeros(1, 4, 2, 3), torch.zeros(1, 4), torch.zeros(1, 1, 2, 3)
        with pytest.raises(ValueError, match="probability"):
            confidence(p[0], planes, d)
        with pytest.raises(ValueError, match="planes"):
            confidence(p, planes[:, :2], d)
        with pytest.raises(ValueError, match="disparity"):
            confidence(p, planes, d[..., :2])


@pytest.mark.dtypes(torch.float32, torch.float64, torch.bfloat16)
def test_smoke_on_every_device_and_dtype(device, dtype):
    """Soft-argmax and confidence keep the inputs' device and dtype and stay within the planes."""
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(2, 8, 3, 5, generator=g).to(device, dtype)
    planes = torch.linspace(0.1, 0.8, 8).expand(2, 8).to(device, dtype)
    d = expected_disparity(logits, planes)
    assert d.shape == (2, 1, 3, 5) and d.dtype == dtype and d.device == logits.device
    slack = 1e-2 if dtype == torch.bfloat16 else 1e-6  # rounding of the weighted sum
    lo, hi = planes[:, :1, None, None] - slack, planes[:, -1:, None, None] + slack
    assert ((d >= lo) & (d <= hi)).all()
    c = confidence(torch.softmax(logits.float(), 1).to(dtype), planes, d)
    assert c.shape == (2, 1, 3, 5) and c.dtype == dtype and c.device == logits.device
