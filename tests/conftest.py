"""Shared test setup: hypothesis profiles, real-data location, the device and dtype parameters.

``tests/`` is on the import path through pytest's ``pythonpath`` setting (``pyproject.toml``), so
test files ``import reference``.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch
from hypothesis import HealthCheck, Phase, settings

TESTS = Path(__file__).resolve().parent

# Profiles: "default" keeps the fast set fast; HYPOTHESIS_PROFILE=thorough for a deeper run.
settings.register_profile(
    "default",
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
settings.register_profile(
    "thorough",
    max_examples=300,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
# CI draws the same examples every run (derandomize): a red CI is a real regression, and the
# random exploration happens in local runs (`HYPOTHESIS_PROFILE=thorough` for more of it)
# and spends no time shrinking a failure (the failing example is printed as drawn)
settings.register_profile(
    "ci",
    derandomize=True,
    database=None,
    phases=[Phase.explicit, Phase.reuse, Phase.generate],
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
# tests/mutate.py: the same examples every run (a reproducible score), no shrinking of a failure
# (only the verdict matters) and no example database (the scratch copy is thrown away)
settings.register_profile(
    "mutate",
    derandomize=True,
    database=None,
    phases=[Phase.explicit, Phase.generate],
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
settings.load_profile(
    os.environ.get("HYPOTHESIS_PROFILE", "ci" if os.environ.get("CI") else "default")
)

# torch threads: the cores available to this process divided among the xdist workers (atvsnet.pipelines.threads)
from atvsnet.pipelines.threads import set_threads  # noqa: E402

set_threads()

# ../shared next to the repository root (the repository is <root>/main, data in <root>/shared)
SHARED = Path(os.environ.get("MVSGEOM_SHARED", TESTS.parents[1] / "shared"))
DEMON_PAIRS = SHARED / "data" / "demon-pairs"


# ----------------------------------------------------------------------------------------------
# devices and dtypes, in the style of Kornia's BaseTester: a test that takes a ``device`` argument
# runs on the CPU and, where ``torch.cuda.is_available()``, on CUDA too; one that takes ``dtype``
# runs in float32 and float64, and also in the dtypes a ``@pytest.mark.dtypes(...)`` marker names
# instead (e.g. ``@pytest.mark.dtypes(torch.float32, torch.bfloat16)`` for an op that allows half
# precision). ``MVSGEOM_TEST_DEVICES=cpu`` (comma-separated) restricts the devices.

DEVICES = tuple(
    os.environ.get("MVSGEOM_TEST_DEVICES", "").split(",")
    if os.environ.get("MVSGEOM_TEST_DEVICES")
    else ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
)
DTYPES = (torch.float32, torch.float64)


def pytest_configure(config):
    config.addinivalue_line(
        "markers",
        "dtypes(*dtypes): the dtypes a test's `dtype` argument takes (default float32, float64)",
    )


def pytest_generate_tests(metafunc):
    if "device" in metafunc.fixturenames:
        metafunc.parametrize("device", [torch.device(d) for d in DEVICES], ids=str)
    if "dtype" in metafunc.fixturenames and not _parametrized(metafunc, "dtype"):
        marker = metafunc.definition.get_closest_marker("dtypes")
        dtypes = marker.args if marker is not None else DTYPES
        metafunc.parametrize("dtype", dtypes, ids=lambda d: str(d).removeprefix("torch."))


def _parametrized(metafunc, name: str) -> bool:
    """Whether the test parametrizes ``name`` itself (``@pytest.mark.parametrize("dtype", ...)``)."""
    for marker in metafunc.definition.iter_markers("parametrize"):
        names = marker.args[0]
        names = [n.strip() for n in names.split(",")] if isinstance(names, str) else list(names)
        if name in names:
            return True
    return False


@pytest.fixture(autouse=True)
def _float64_default_untouched():
    """Tests must not leak a changed default dtype into each other."""
    before = torch.get_default_dtype()
    yield
    torch.set_default_dtype(before)


def load_benchmark(name: str):
    """The module ``benchmarks/<name>.py`` (benchmarks are scripts, not a package)."""
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "benchmarks" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def make_two_view(
    seed: int,
    *,
    batch: int = 1,
    size=(5, 6),
    src_size=None,
    num_planes: int = 3,
    dtype=torch.float64,
    device=None,
) -> dict:
    """A seeded, generic two-view setup for gradchecks (hypothesis tests use mvsgeom.testing).

    Cameras look at a common point from ~3 units with a ~0.6 baseline; intrinsics differ per
    view; planes and maps lie in the overlap's disparity range, so samples are off the grid
    and mostly in bounds. Returns K_ref, K_src, src_T_ref, planes, disparity_ref (B, 1, H, W),
    disparity_src (B, 1, Hs, Ws), src (B, 2, Hs, Ws), ref (B, 2, H, W), in ``dtype`` on ``device``
    (drawn in float64 on the CPU, then moved: the same values on every device).
    """
    import numpy as np

    from mvsgeom.testing import look_at

    rng = np.random.default_rng(seed)
    src_size = tuple(src_size or size)

    def K_for(s):
        H, W = s
        f = rng.uniform(0.9, 1.3) * W
        return np.array(
            [
                [f, 0, (W - 1) / 2 + rng.uniform(-0.3, 0.3)],
                [0, f * rng.uniform(0.9, 1.1), (H - 1) / 2 + rng.uniform(-0.3, 0.3)],
                [0, 0, 1.0],
            ]
        )

    Kr, Ks, Ts = [], [], []
    for _ in range(batch):
        target = rng.uniform(-0.5, 0.5, 3)
        c0 = target + np.array([0.0, 0.0, -3.0]) + rng.uniform(-0.3, 0.3, 3)
        T0 = look_at(c0, target, np.array([0.0, 1.0, 0.0]), rng.uniform(-0.2, 0.2))
        c1 = c0 + rng.normal(size=3) * 0.35
        T1 = look_at(
            c1,
            target + rng.uniform(-0.1, 0.1, 3),
            np.array([0.0, 1.0, 0.0]),
            rng.uniform(-0.2, 0.2),
        )
        Kr.append(K_for(size))
        Ks.append(K_for(src_size))
        Ts.append(T1 @ np.linalg.inv(T0))
    out = {
        "K_ref": torch.tensor(np.array(Kr), dtype=dtype),
        "K_src": torch.tensor(np.array(Ks), dtype=dtype),
        "src_T_ref": torch.tensor(np.array(Ts), dtype=dtype),
    }
    lo, hi = 1 / 4.0, 1 / 2.4
    out["planes"] = torch.tensor(np.sort(rng.uniform(lo, hi, (batch, num_planes)), 1), dtype=dtype)
    out["disparity_ref"] = torch.tensor(rng.uniform(lo, hi, (batch, 1, *size)), dtype=dtype)
    out["disparity_src"] = torch.tensor(rng.uniform(lo, hi, (batch, 1, *src_size)), dtype=dtype)
    out["src"] = torch.tensor(rng.normal(size=(batch, 2, *src_size)), dtype=dtype)
    out["ref"] = torch.tensor(rng.normal(size=(batch, 2, *size)), dtype=dtype)
    return {k: v.to(device) for k, v in out.items()} if device is not None else out


@pytest.fixture
def two_view():
    """Factory fixture: ``two_view(seed, batch=1, size=(5, 6), src_size=None, num_planes=3,
    dtype=torch.float64, device=None)``."""
    return make_two_view


# ----------------------------------------------------------------------------------------------
# helpers shared by the test_geom_* files (import with `from conftest import ...`)


def assert_close(actual, expected, tol: float = 1e-9, msg: str = "") -> None:
    """``|a - e| <= tol * (1 + |e|)`` elementwise, with a readable message."""
    actual = torch.as_tensor(actual)
    expected = torch.as_tensor(expected, dtype=actual.dtype)
    assert actual.shape == expected.shape, (
        f"{msg} shapes {tuple(actual.shape)} vs {tuple(expected.shape)}"
    )
    err = (actual - expected).abs()
    bound = tol * (1 + expected.abs())
    bad = ~(err <= bound)
    if bad.any():
        i = bad.nonzero()[0].tolist()
        raise AssertionError(
            f"{msg} {int(bad.sum())} of {bad.numel()} entries differ (max err {float(err.max()):.3e}); "
            f"first at {i}: {float(actual[tuple(i)])!r} vs {float(expected[tuple(i)])!r}"
        )


def weighted_sum(out: torch.Tensor, seed: int = 0) -> torch.Tensor:
    """A generic scalar loss ``sum(w * out)`` with fixed random weights."""
    g = torch.Generator().manual_seed(seed)
    w = torch.randn(out.shape, generator=g, dtype=torch.float64).to(out.dtype)
    return (w * out).sum()


def grads_of(loss: torch.Tensor, leaves: dict) -> dict:
    names = list(leaves)
    gs = torch.autograd.grad(loss, [leaves[n] for n in names], allow_unused=True)
    return {n: (torch.zeros_like(leaves[n]) if g is None else g) for n, g in zip(names, gs)}


def camera_leaves(K_ref, K_src, src_T_ref) -> dict:
    """Differentiable on-manifold parameters of a two-view camera triple."""
    import reference as R

    omega, t = R.pose_to_params(src_T_ref)
    return {
        "k_ref": R.K_to_params(K_ref).requires_grad_(),
        "k_src": R.K_to_params(K_src).requires_grad_(),
        "omega": omega.requires_grad_(),
        "t": t.requires_grad_(),
    }


def cameras_from(leaves: dict):
    import reference as R

    return (
        R.K_from_params(leaves["k_ref"]),
        R.K_from_params(leaves["k_src"]),
        R.pose_from_params(leaves["omega"], leaves["t"]),
    )
