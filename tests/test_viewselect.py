"""mvsgeom.view_selection_scores / depth_ranges_from_points against slow per-point references."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from mvsgeom import depth_ranges_from_points, view_selection_scores
from mvsgeom.core.checks import DTypeError, ShapeError


def _look_at(center, target):
    z = np.asarray(target, float) - center
    z /= np.linalg.norm(z)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = -R @ center
    return T


def _rig(seed, V=5, P=40):
    rng = np.random.default_rng(seed)
    centers = rng.normal(size=(V, 3)) * [1.0, 0.3, 0.3]
    T = np.stack([_look_at(c, [0, 0, 8]) for c in centers])
    pts = rng.normal(size=(P, 3)) + [0, 0, 8]
    vis = rng.uniform(size=(V, P)) < 0.7
    return centers, T, pts, vis


def _slow_scores(centers, pts, vis, theta0=5.0, s1=1.0, s2=10.0):
    V = len(centers)
    S = np.zeros((V, V))
    for i in range(V):
        for j in range(V):
            if i == j:
                continue
            for p in range(len(pts)):
                if vis[i, p] and vis[j, p]:
                    a, b = centers[i] - pts[p], centers[j] - pts[p]
                    th = math.degrees(
                        math.acos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))
                    )
                    s = s1 if th <= theta0 else s2
                    S[i, j] += math.exp(-((th - theta0) ** 2) / (2 * s * s))
    return S


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_scores_match_the_per_point_reference(seed):
    centers, T, pts, vis = _rig(seed)
    got = view_selection_scores(torch.tensor(pts), torch.tensor(vis), torch.tensor(T))
    np.testing.assert_allclose(got.numpy(), _slow_scores(centers, pts, vis), rtol=1e-9, atol=1e-12)
    assert torch.equal(got, got.T) and bool((got.diagonal() == 0).all())


def test_scores_prefer_the_five_degree_baseline():
    # three cameras looking at one point: 2 degrees, 5 degrees and 30 degrees away from camera 0
    pts = torch.tensor([[0.0, 0.0, 10.0]], dtype=torch.float64)
    T = []
    for deg in (0.0, 2.0, 5.0, 30.0):
        a = math.radians(deg)
        T.append(_look_at(np.array([10 * math.sin(a), 0.0, 10 - 10 * math.cos(a)]), [0, 0, 10]))
    s = view_selection_scores(pts, torch.ones(4, 1, dtype=torch.bool), torch.tensor(np.stack(T)))
    assert int(s[0].argmax()) == 2 and s[0, 1] < s[0, 3] < s[0, 2]


def test_scores_zero_for_points_not_shared_and_bad_input():
    centers, T, pts, vis = _rig(3)
    vis[:, :] = False
    vis[0, :20] = True
    vis[1, 20:] = True
    s = view_selection_scores(torch.tensor(pts), torch.tensor(vis), torch.tensor(T))
    assert float(s[0, 1]) == 0.0
    with pytest.raises(DTypeError, match="visibility"):
        view_selection_scores(torch.tensor(pts), torch.tensor(vis).float(), torch.tensor(T))
    with pytest.raises(ShapeError, match="visibility"):
        view_selection_scores(torch.tensor(pts), torch.tensor(vis)[:, :3], torch.tensor(T))


def test_depth_ranges_match_numpy_quantiles():
    centers, T, pts, vis = _rig(4, V=4, P=200)
    got = depth_ranges_from_points(torch.tensor(pts), torch.tensor(vis), torch.tensor(T))
    for v in range(4):
        z = (pts @ T[v, :3, :3].T + T[v, :3, 3])[:, 2]
        z = z[vis[v] & (z > 0)]
        np.testing.assert_allclose(
            got[v].numpy(), [0.75 * np.quantile(z, 0.01), 1.25 * np.quantile(z, 0.99)], rtol=1e-12
        )
    # every visible point lies inside the range
    assert bool((got[:, 0] > 0).all() and (got[:, 1] > got[:, 0]).all())


def test_depth_range_of_a_view_that_sees_nothing_in_front_is_zero():
    pts = torch.tensor([[0.0, 0, -3.0]])
    r = depth_ranges_from_points(pts, torch.ones(1, 1, dtype=torch.bool), torch.eye(4)[None])
    assert r.tolist() == [[0.0, 0.0]]
    with pytest.raises(ValueError, match="quantiles"):
        depth_ranges_from_points(
            pts, torch.ones(1, 1, dtype=torch.bool), torch.eye(4)[None], quantiles=(0.9, 0.1)
        )
