"""depth_metrics: the release's definitions, against a plain-Python float64 version."""

from __future__ import annotations

import math

import numpy as np
import pytest
import reference as R
import torch
from conftest import assert_close
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import mvsgeom
from mvsgeom import depth_metrics

F64 = torch.float64
KEYS = {"L1", "L1_inv", "L1_rel", "sc_inv", "inlier_1", "inlier_3", "inlier_5", "inlier_10",
        "rmse", "rmse_inv", "log_mae", "log_rmse", "sq_rel", "valid_pixels"}  # fmt: skip
special = st.sampled_from([0.0, -1.0, float("nan"), float("inf"), 2e10])
depths = st.one_of(st.floats(0.1, 50.0), special)


@st.composite
def depth_pairs(draw):
    B, H, W = draw(st.integers(1, 3)), draw(st.integers(1, 4)), draw(st.integers(1, 5))
    gt = draw(hnp.arrays(np.float64, (B, 1, H, W), elements=depths))
    noise = draw(hnp.arrays(np.float64, (B, 1, H, W), elements=st.floats(0.5, 1.5)))
    pred = gt * noise
    swap = draw(hnp.arrays(np.bool_, (B, 1, H, W)))
    pred = np.where(swap, draw(hnp.arrays(np.float64, (B, 1, H, W), elements=depths)), pred)
    mask = draw(st.one_of(st.none(), hnp.arrays(np.bool_, (B, 1, H, W)).map(torch.from_numpy)))
    return torch.from_numpy(pred), torch.from_numpy(gt), mask


class TestDepthMetrics:
    def test_names(self):
        m = depth_metrics(torch.ones(2, 1, 3, 3), torch.ones(2, 1, 3, 3))
        assert set(m) == KEYS
        assert set(mvsgeom.METRIC_NAMES) <= KEYS
        assert all(v.shape == (2,) for v in m.values())

    @settings(max_examples=50)
    @given(case=depth_pairs())
    def test_matches_reference(self, case):
        pred, gt, mask = case
        with np.errstate(all="ignore"):
            got = depth_metrics(pred, gt, mask)
            want = R.depth_metrics(pred, gt, mask)
        for k in KEYS:
            assert torch.isfinite(got[k]).all(), k
            if (
                k == "sc_inv"
            ):  # sqrt of a difference of means: compare the variances (sqrt(1e-17) = 3e-9)
                assert_close(got[k] ** 2, want[k] ** 2, 1e-9, k)
            else:
                assert_close(got[k], want[k], 1e-9, k)

    def test_hand_computed(self):
        gt = torch.tensor([1.0, 2.0, 4.0, 5.0], dtype=F64).reshape(1, 1, 2, 2)
        pred = torch.tensor([1.0, 2.5, 4.0, 4.0], dtype=F64).reshape(1, 1, 2, 2)
        m = depth_metrics(pred, gt)
        assert m["L1"].item() == pytest.approx(1.5 / 4)
        assert m["L1_inv"].item() == pytest.approx((1 / 2 - 1 / 2.5 + 1 / 4 - 1 / 5) / 4)
        assert m["L1_rel"].item() == pytest.approx((0.5 / 2 + 1 / 5) / 4)
        assert m["sq_rel"].item() == pytest.approx((0.25 / 4 + 1 / 25) / 4)
        e = [0.0, math.log(2 / 2.5), 0.0, math.log(5 / 4)]
        assert m["sc_inv"].item() == pytest.approx(
            math.sqrt(sum(x * x for x in e) / 4 - (sum(e) / 4) ** 2)
        )
        # delta = (5 - 1) / 100 = 0.04: errors 0, 0.5, 0, 1 -> below 1, 3, 5, 10 deltas: only the exact ones
        assert m["inlier_1"].item() == pytest.approx(50.0)
        assert m["inlier_10"].item() == pytest.approx(50.0)
        assert m["valid_pixels"].item() == 4

    def test_invalid_pixels_and_empty_images(self):
        gt = torch.tensor(
            [[[[1.0, 0.0], [float("nan"), 2e10]]], [[[0.0, 0.0], [0.0, 0.0]]]], dtype=F64
        )
        pred = torch.tensor([[[[1.1, 1.0], [1.0, 1.0]]], [[[1.0, 1.0], [1.0, 1.0]]]], dtype=F64)
        m = depth_metrics(pred, gt)
        assert m["valid_pixels"].tolist() == [1.0, 0.0]
        assert all(float(v[1]) == 0 for v in m.values())
        pred_nan = pred.clone()
        pred_nan[0, 0, 0, 0] = float("nan")
        m = depth_metrics(pred_nan, gt)
        assert m["valid_pixels"].tolist() == [0.0, 0.0] and all(
            torch.isfinite(v).all() for v in m.values()
        )

    def test_three_dim_input_and_mask(self):
        gt = torch.rand(2, 3, 4, dtype=F64) + 1
        pred = gt * 1.1
        mask = torch.rand(2, 3, 4) > 0.3
        a = depth_metrics(pred, gt, mask)
        b = depth_metrics(pred[:, None], gt[:, None], mask[:, None])
        for k in KEYS:
            assert_close(a[k], b[k], 1e-12, k)

    def test_exception(self):
        x = torch.ones(1, 1, 2, 2)
        with pytest.raises(ValueError, match="gt_depth"):
            depth_metrics(x, x[..., :1])
        with pytest.raises(mvsgeom.DTypeError, match="mask: expected a bool"):
            depth_metrics(x, x, torch.ones(1, 1, 2, 2))  # not bool
        with pytest.raises(ValueError, match="mask"):
            depth_metrics(x, x, torch.ones(1, 1, 2, 3, dtype=torch.bool))
        with pytest.raises(mvsgeom.DTypeError, match="pred_depth"):
            depth_metrics(x.long(), x)
