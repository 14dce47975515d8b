"""atvsnet.nn.loss: masked L1 on disparity and the paper's Eq. 8 weights."""

from __future__ import annotations

import pytest
import torch

from atvsnet.nn.loss import REFINED_WEIGHT, STACK_WEIGHTS, atvsnet_loss, masked_l1
from atvsnet.nn.model import ATVSNetOutput


def _output(disparity, stacks, *, requires_grad=False):
    if requires_grad:
        disparity = disparity.clone().requires_grad_()
        stacks = tuple(s.clone().requires_grad_() for s in stacks)
    return ATVSNetOutput(disparity, disparity, disparity, disparity, stacks, torch.zeros(1))


def test_paper_weights():
    assert REFINED_WEIGHT == 0.8 and STACK_WEIGHTS == (0.2, 0.3, 0.5)


def test_masked_l1_ignores_invalid_ground_truth():
    pred = torch.tensor([[[[1.0, 2.0, 3.0, 4.0, 5.0]]]])
    gt = torch.tensor([[[[2.0, 0.0, float("nan"), -1.0, float("inf")]]]])
    assert masked_l1(pred, gt).item() == pytest.approx(1.0)  # only the first pixel counts
    mask = torch.tensor([[[[False, True, True, True, True]]]])
    assert masked_l1(pred, gt, mask).item() == 0.0


def test_masked_l1_is_the_mean_over_valid_pixels_of_the_batch():
    g = torch.Generator().manual_seed(0)
    pred, gt = torch.rand(2, 1, 4, 5, generator=g), torch.rand(2, 1, 4, 5, generator=g) + 0.1
    gt[0, 0, :2] = 0
    valid = gt > 0
    expected = (pred - gt).abs()[valid].mean()
    torch.testing.assert_close(masked_l1(pred, gt), expected)


def test_masked_l1_per_pair_maps_share_the_target():
    g = torch.Generator().manual_seed(1)
    pred, gt = torch.rand(2, 3, 1, 4, 5, generator=g), torch.rand(2, 1, 4, 5, generator=g) + 0.1
    expected = torch.stack([masked_l1(pred[:, n], gt) for n in range(3)]).mean()
    torch.testing.assert_close(masked_l1(pred, gt), expected)


def test_all_invalid_gives_zero_loss_and_zero_gradients():
    pred = torch.tensor([[[[1.0, float("nan")], [3.0, 4.0]]]])
    out = _output(pred, (pred[:, None],) * 3, requires_grad=True)
    gt = torch.tensor([[[[0.0, float("nan")], [-2.0, 0.0]]]])
    loss = atvsnet_loss(out, gt)
    loss.backward()
    assert loss.item() == 0.0
    for t in (out.disparity, *out.stack_disparities):
        assert torch.equal(t.grad, torch.zeros_like(t))


def test_invalid_pixels_pass_no_gradient_even_with_nan_predictions():
    pred = torch.tensor([[[[1.0, float("nan")]]]], requires_grad=True)
    loss = masked_l1(pred, torch.tensor([[[[2.0, 0.0]]]]))
    loss.backward()
    assert loss.item() == 1.0 and torch.equal(pred.grad, torch.tensor([[[[-1.0, 0.0]]]]))


def test_eq8_and_the_stage2_form():
    gt = torch.full((1, 1, 2, 3), 2.0)
    stacks = tuple(torch.full((1, 2, 1, 2, 3), v) for v in (1.0, 3.0, 2.5))  # errors 1, 1, 0.5
    out = _output(torch.full((1, 1, 2, 3), 1.5), stacks)  # error 0.5
    assert atvsnet_loss(out, gt).item() == pytest.approx(0.8 * 0.5 + 0.2 * 1 + 0.3 * 1 + 0.5 * 0.5)
    assert atvsnet_loss(out, gt, intermediate=False).item() == pytest.approx(0.8 * 0.5)
    assert atvsnet_loss(
        out, gt, refined_weight=1.0, stack_weights=(0, 0, 1)
    ).item() == pytest.approx(1.0)


def test_missing_intermediates_is_a_clear_error():
    out = _output(torch.ones(1, 1, 2, 2), ())
    with pytest.raises(ValueError, match="intermediates=True"):
        atvsnet_loss(out, torch.ones(1, 1, 2, 2))
    assert atvsnet_loss(out, torch.ones(1, 1, 2, 2), intermediate=False).item() == 0.0


def test_target_shape_is_checked():
    with pytest.raises(ValueError, match=r"target: expected \(B, 1, H, W\)"):
        masked_l1(torch.ones(1, 1, 2, 2), torch.ones(1, 2, 2))
