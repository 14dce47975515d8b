"""pointcloud_metrics and nearest_distances against an obviously correct brute force."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import mvsgeom
from mvsgeom.core import pointcloud
from mvsgeom.core.pointcloud import nearest_distances, pointcloud_metrics


def reference_metrics(points: np.ndarray, gt: np.ndarray, tolerances) -> dict:
    """ETH3D accuracy / completeness / F1 by explicit loops over point pairs (float64)."""
    out = {}
    for t in tolerances:
        acc = (
            sum(any(math.dist(p, g) <= t for g in gt) for p in points) / len(points)
            if len(points) and len(gt)
            else 0.0
        )
        com = (
            sum(any(math.dist(g, p) <= t for p in points) for g in gt) / len(gt)
            if len(points) and len(gt)
            else 0.0
        )
        f1 = 2 * acc * com / (acc + com) if acc + com > 0 else 0.0
        out[t] = {"accuracy": acc, "completeness": com, "f1": f1}
    return out


def _clouds(seed: int, n: int, m: int):
    g = np.random.default_rng(seed)
    gt = g.uniform(-1, 1, (m, 3))
    # a reconstruction: part of the GT, jittered at the tolerance scale, plus outliers
    idx = g.choice(m, size=min(n, m), replace=False)
    rec = gt[idx] + g.normal(0, 0.04, (len(idx), 3))
    rec = np.concatenate([rec, g.uniform(-1.5, 1.5, (n // 5, 3))])
    return rec, gt


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("backend", ["torch", "kdtree"])
def test_metrics_equal_brute_force(seed, backend):
    rec, gt = _clouds(seed, 60, 80)
    tol = (0.02, 0.05, 0.1)
    got = pointcloud_metrics(torch.from_numpy(rec), torch.from_numpy(gt), tol, backend=backend)
    want = reference_metrics(rec, gt, tol)
    assert got.keys() == want.keys()
    for t in tol:
        for k in ("accuracy", "completeness", "f1"):
            assert got[t][k] == pytest.approx(want[t][k], abs=1e-12), (t, k)
            assert 0.0 <= got[t][k] <= 1.0


def test_backends_agree_on_distances():
    rec, gt = _clouds(3, 2000, 3000)
    a = nearest_distances(torch.from_numpy(rec), torch.from_numpy(gt), backend="torch")
    b = nearest_distances(torch.from_numpy(rec), torch.from_numpy(gt), backend="kdtree")
    brute = np.sqrt(((rec[:, None] - gt[None]) ** 2).sum(-1)).min(1)
    assert np.allclose(a.numpy(), brute, atol=1e-12) and np.allclose(b.numpy(), brute, atol=1e-12)


def test_torch_chunks_and_float32_far_from_the_origin(monkeypatch):
    monkeypatch.setattr(pointcloud, "_CHUNK_PAIRS", 1000)  # many chunks
    rec, gt = _clouds(4, 300, 200)
    offset = np.array([1e4, -2e4, 5e3])  # UTM-like coordinates: float32 keeps ~1 mm there
    a = nearest_distances(
        torch.from_numpy(rec + offset).float(),
        torch.from_numpy(gt + offset).float(),
        backend="torch",
    )
    brute = np.sqrt(((rec[:, None] - gt[None]) ** 2).sum(-1)).min(1)
    assert a.dtype == torch.float32 and np.allclose(a.numpy(), brute, atol=3e-3)


def test_max_distance_bound_only_hides_far_neighbours():
    rec, gt = _clouds(5, 500, 500)
    full = nearest_distances(rec, gt, backend="kdtree")
    bounded = nearest_distances(rec, gt, backend="kdtree", max_distance=0.05)
    near = full <= 0.05
    assert torch.equal(bounded[near], full[near]) and torch.isinf(bounded[~near]).all()


def test_auto_backend_without_scipy(monkeypatch):
    monkeypatch.setattr(pointcloud, "_have_scipy", lambda: False)
    monkeypatch.setattr(pointcloud, "_AUTO_PAIRS", 10)
    rec, gt = _clouds(6, 50, 50)
    assert pointcloud_metrics(rec, gt) == reference_metrics(rec, gt, (0.02, 0.05, 0.1))
    with pytest.raises(ImportError, match="fusion"):
        nearest_distances(rec, gt, backend="kdtree")


def test_identical_and_shifted_clouds():
    gt = torch.rand(100, 3, dtype=torch.float64)
    assert pointcloud_metrics(gt, gt, (1e-9,))[1e-9] == {
        "accuracy": 1.0,
        "completeness": 1.0,
        "f1": 1.0,
    }
    far = gt + torch.tensor([10.0, 0, 0], dtype=torch.float64)
    assert pointcloud_metrics(far, gt, (0.1,))[0.1] == {
        "accuracy": 0.0,
        "completeness": 0.0,
        "f1": 0.0,
    }


def test_empty_clouds_give_zeros_not_nan():
    gt = torch.rand(10, 3)
    empty = torch.zeros(0, 3)
    for a, b in ((empty, gt), (gt, empty), (empty, empty)):
        m = pointcloud_metrics(a, b, (0.1,))
        assert m[0.1] == {"accuracy": 0.0, "completeness": 0.0, "f1": 0.0}
    assert nearest_distances(gt, empty).isinf().all() and nearest_distances(empty, gt).shape == (0,)


def test_errors():
    with pytest.raises(mvsgeom.ShapeError, match="points"):
        pointcloud_metrics(torch.zeros(4, 2), torch.zeros(4, 3))
    with pytest.raises(mvsgeom.ShapeError, match="gt_points"):
        pointcloud_metrics(torch.zeros(4, 3), [1, 2, 3])
    with pytest.raises(ValueError, match="tolerances"):
        pointcloud_metrics(torch.zeros(4, 3), torch.zeros(4, 3), (0.0,))
    with pytest.raises(ValueError, match="backend"):
        nearest_distances(torch.zeros(4, 3), torch.zeros(4, 3), backend="faiss")
