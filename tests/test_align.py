"""mvsgeom.similarity_align: recovers known similarities; agrees with SciPy's Kabsch rotation."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from mvsgeom import similarity_align
from mvsgeom.core.checks import ShapeError


def _rotation(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(3, 30), log_s=st.floats(-3, 3))
def test_recovers_an_exact_similarity(seed, n, log_s):
    rng = np.random.default_rng(seed)
    src = rng.normal(size=(n, 3))
    R, t, s = _rotation(rng), rng.normal(size=3) * 5, float(np.exp(log_s))
    dst = s * src @ R.T + t
    sim = similarity_align(torch.tensor(src), torch.tensor(dst))
    assert abs(float(sim.scale) - s) < 1e-8 * s
    np.testing.assert_allclose(sim.rotation.numpy(), R, atol=1e-8)
    np.testing.assert_allclose(sim.apply(torch.tensor(src)).numpy(), dst, atol=1e-7 * max(1.0, s))
    assert abs(float(torch.det(sim.rotation)) - 1) < 1e-10


def test_noisy_rotation_matches_scipy_kabsch():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(0)
    src = rng.normal(size=(50, 3))
    dst = 1.7 * src @ _rotation(rng).T + 3.0 + rng.normal(size=(50, 3)) * 0.05
    sim = similarity_align(torch.tensor(src), torch.tensor(dst))
    ref, _ = Rotation.align_vectors(dst - dst.mean(0), src - src.mean(0))
    np.testing.assert_allclose(sim.rotation.numpy(), ref.as_matrix(), atol=1e-9)

    # least squares: no nearby scale does better
    def res(k):
        return float(
            ((k * (src - src.mean(0)) @ sim.rotation.numpy().T - (dst - dst.mean(0))) ** 2).sum()
        )

    s = float(sim.scale)
    assert res(s) <= min(res(s * 1.01), res(s * 0.99))


def test_reflection_is_not_returned():
    src = np.random.default_rng(1).normal(size=(8, 3))
    dst = src * np.array(
        [1.0, 1.0, -1.0]
    )  # a mirror image: the best proper rotation, not the mirror
    sim = similarity_align(torch.tensor(src), torch.tensor(dst))
    assert abs(float(torch.det(sim.rotation)) - 1) < 1e-10


def test_degenerate_and_bad_input():
    sim = similarity_align(
        torch.ones(4, 3, dtype=torch.float64), torch.randn(4, 3, dtype=torch.float64)
    )
    assert float(sim.scale) == 0 and torch.isfinite(sim.translation).all()
    with pytest.raises(ShapeError, match="dst"):
        similarity_align(torch.zeros(4, 3), torch.zeros(5, 3))
