"""mvsgeom.splat_points against a per-point z-buffer loop."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mvsgeom import splat_points
from mvsgeom.core.checks import ShapeError


@pytest.mark.parametrize("seed", [0, 1])
def test_matches_a_per_point_loop(seed):
    rng = np.random.default_rng(seed)
    H, W = 12, 16
    pts = rng.normal(size=(300, 3)) * [2, 1.5, 1] + [0, 0, 4]
    pts[:10, 2] = -1  # behind
    cols = rng.uniform(size=(300, 3))
    K = np.array([[10.0, 0, 7.3], [0, 10.5, 5.6], [0, 0, 1]])
    T = np.eye(4)
    T[:3, 3] = [0.1, -0.2, 0.3]
    img, z = splat_points(
        torch.tensor(pts), torch.tensor(cols), torch.tensor(K), torch.tensor(T), (H, W)
    )
    ref_z = np.full((H, W), np.inf)
    ref_c = np.zeros((H, W, 3))
    for p, c in zip(pts, cols):
        q = T[:3, :3] @ p + T[:3, 3]
        if q[2] <= 0:
            continue
        u = K @ (q / q[2])
        x, y = int(np.round(u[0])), int(np.round(u[1]))
        if 0 <= x < W and 0 <= y < H and q[2] < ref_z[y, x]:
            ref_z[y, x], ref_c[y, x] = q[2], c
    ref_z[~np.isfinite(ref_z)] = 0
    np.testing.assert_allclose(z[0].numpy(), ref_z, rtol=1e-12)
    np.testing.assert_allclose(img.permute(1, 2, 0).numpy(), ref_c)


def test_empty_and_bad_input():
    img, z = splat_points(torch.zeros(0, 3), torch.zeros(0, 3), torch.eye(3), torch.eye(4), (3, 4))
    assert img.shape == (3, 3, 4) and not bool(z.any())
    with pytest.raises(ShapeError, match="colors"):
        splat_points(torch.zeros(2, 3), torch.zeros(3, 3), torch.eye(3), torch.eye(4), (3, 4))
