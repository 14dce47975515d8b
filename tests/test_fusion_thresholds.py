"""fuse_depth_maps: the reprojection threshold is a distance in pixels (not a squared one).

Two views, a pure x baseline: reference pixel ``x`` at depth 2 lands on source pixel
``x - 2`` exactly, whose (wrong) depth ``4 / 3.5`` reprojects to ``x + 1.5``: a reprojection
distance of exactly 1.5 pixels for every reference pixel that the source sees.
"""

import math

import pytest
import torch

from mvsgeom import fuse_depth_maps


def _maps(dtype=torch.float64):
    K = torch.tensor([[40.0, 0, 15.5], [0, 40.0, 11.5], [0, 0, 1]], dtype=dtype).expand(2, 3, 3)
    T = torch.eye(4, dtype=dtype).repeat(2, 1, 1)
    T[1, 0, 3] = -0.1  # view 1 sits 0.1 to the right
    depths = torch.stack([torch.full((1, 24, 32), 2.0), torch.full((1, 24, 32), 4 / 3.5)]).to(dtype)
    return depths, K, T


@pytest.mark.parametrize("reproj_px, kept", [(2.0, True), (1.6, True), (1.4, False), (1.0, False)])
def test_reprojection_threshold_in_pixels(reproj_px, kept):
    depths, K, T = _maps()
    cloud = fuse_depth_maps(depths, K, T, reproj_px=reproj_px, rel_depth=math.inf, min_consistent=1)
    from_ref = int((cloud.view == 0).sum())
    assert (from_ref == 24 * 30) if kept else (from_ref == 0)  # the source sees 30 of 32 columns
