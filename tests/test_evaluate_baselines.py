"""evaluate's median baseline is the median of the valid ground truth (not its mean)."""

import torch

from atvsnet.pipelines.evaluate import median_depth


def test_median_depth_is_the_median_of_the_valid_pixels():
    gt = torch.tensor([1.0, 2.0, 10.0, 0.0, float("nan"), float("inf"), -3.0]).reshape(1, 1, 1, 7)
    assert torch.equal(median_depth(gt), torch.full_like(gt, 2.0))  # mean of the valid: 4.33


def test_median_depth_without_valid_pixels_is_zero():
    gt = torch.tensor([0.0, float("nan")]).reshape(1, 1, 1, 2)
    assert torch.equal(median_depth(gt), torch.zeros_like(gt))
