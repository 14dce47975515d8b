"""The value checks' off switch (``mvsgeom.checks``): the context manager, the environment
variable, one validation at a public boundary, and results identical with the checks on and off."""

from __future__ import annotations

import pytest
import torch

import mvsgeom
from mvsgeom import checks
from mvsgeom.core import camera, projection

BAD_K = torch.zeros(1, 3, 3)  # last row not (0, 0, 1): refused while the checks are on


def _sweep_inputs(two_view, dtype=torch.float64):
    x = two_view(0, size=(6, 7), num_planes=4)
    return {k: v.to(dtype) for k, v in x.items()}


def test_disabled_turns_the_value_checks_off_and_back_on():
    assert checks.enabled()
    with pytest.raises(ValueError, match="K: matrix"):
        mvsgeom.check_intrinsics(K=BAD_K)
    with checks.disabled():
        assert not checks.enabled()
        mvsgeom.check_intrinsics(K=BAD_K)  # not checked
        mvsgeom.check_rigid(T=2 * torch.eye(4)[None])
        mvsgeom.check_planes(planes=torch.tensor([[-1.0]]))
        with checks.disabled(False):  # on again inside
            with pytest.raises(ValueError, match="T: matrix"):
                mvsgeom.check_rigid(T=2 * torch.eye(4)[None])
        assert not checks.enabled()
    assert checks.enabled()
    with pytest.raises(ValueError, match="planes: expected finite"):
        mvsgeom.check_planes(planes=torch.tensor([[-1.0]]))


def test_disabled_restores_the_state_on_an_exception():
    with pytest.raises(RuntimeError, match="inside"):
        with checks.disabled():
            raise RuntimeError("inside")
    assert checks.enabled()
    with pytest.raises(ValueError):
        mvsgeom.check_intrinsics(K=BAD_K)


@pytest.mark.parametrize("value", ["0", "false", "OFF", " no "])
def test_the_environment_variable_turns_them_off(monkeypatch, value):
    monkeypatch.setenv(checks.ENV_VAR, value)
    assert not checks.enabled()
    mvsgeom.check_intrinsics(K=BAD_K)
    with checks.disabled(False):  # the context manager overrides the variable
        with pytest.raises(ValueError):
            mvsgeom.check_intrinsics(K=BAD_K)
    monkeypatch.setenv(checks.ENV_VAR, "1")  # read at each check, not cached at import
    assert checks.enabled()
    with pytest.raises(ValueError):
        mvsgeom.check_intrinsics(K=BAD_K)


def test_shape_and_dtype_checks_always_run():
    with checks.disabled():
        with pytest.raises(mvsgeom.ShapeError, match="K"):
            mvsgeom.check_shapes({"K": (torch.eye(3), "B 3 3")})
        with pytest.raises(mvsgeom.DTypeError, match="b: dtype"):
            checks.check_floating(a=torch.zeros(1), b=torch.zeros(1, dtype=torch.float64))


def test_a_wrong_dtype_is_a_dtype_error_naming_the_argument(two_view):
    x = _sweep_inputs(two_view)
    with pytest.raises(mvsgeom.DTypeError, match="^planes: expected a floating-point") as err:
        mvsgeom.plane_sweep(x["src"], x["planes"].long(), x["K_ref"], x["K_src"], x["src_T_ref"])
    assert isinstance(err.value, TypeError) and not isinstance(err.value, mvsgeom.ShapeError)
    with pytest.raises(mvsgeom.DTypeError, match="^src: expected a floating-point"):
        mvsgeom.plane_sweep(x["src"].long(), x["planes"], x["K_ref"], x["K_src"], x["src_T_ref"])


def test_the_value_checks_are_skipped_when_off(two_view):
    x = _sweep_inputs(two_view)
    bad = x["K_src"].clone()
    bad[0, 2, 2] = 3.0
    with pytest.raises(ValueError, match="K_src"):
        mvsgeom.plane_sweep(x["src"], x["planes"], x["K_ref"], bad, x["src_T_ref"])
    with checks.disabled():
        mvsgeom.plane_sweep(x["src"], x["planes"], x["K_ref"], bad, x["src_T_ref"])  # no error
        with pytest.raises(mvsgeom.ShapeError):  # shapes still checked
            mvsgeom.plane_sweep(x["src"], x["planes"][0], x["K_ref"], bad, x["src_T_ref"])


def _syncs(monkeypatch):
    """Count the value checks that run (each is a host sync) through the modules that call them."""
    calls = []

    def counting(fn):
        def wrapper(**tensors):
            calls.append(fn.__name__)
            return fn(**tensors)

        return wrapper

    for module in (
        projection,
        camera,
        mvsgeom.core.hull,
        mvsgeom.core.fusion,
        mvsgeom.core.selfsup,
    ):
        for name in ("check_intrinsics", "check_rigid"):
            if hasattr(module, name):
                monkeypatch.setattr(module, name, counting(getattr(checks, name)))
    return calls


def test_one_validation_per_public_call(two_view, monkeypatch):
    x = _sweep_inputs(two_view)
    calls = _syncs(monkeypatch)
    args = (x["K_ref"], x["K_src"], x["src_T_ref"])
    mvsgeom.geometric_error(x["disparity_ref"], x["disparity_src"], *args)  # was 2 + 2 (rescale)
    assert calls == ["check_intrinsics", "check_rigid"]
    calls.clear()
    mvsgeom.geometric_cost_volume(x["disparity_ref"], x["disparity_src"], x["planes"], *args)
    assert calls == ["check_intrinsics", "check_rigid"]
    calls.clear()
    K = torch.stack([x["K_ref"], x["K_ref"], x["K_ref"]], 1)
    T = torch.eye(4, dtype=K.dtype).expand(1, 3, 4, 4).clone()
    T[:, 1:, 0, 3] = torch.tensor([0.1, -0.1], dtype=K.dtype)
    d = x["disparity_ref"].expand(1, 3, 1, 6, 7)
    mvsgeom.visual_hull(x["planes"], d, K, T)  # was 2 + 3 per source view
    assert calls == ["check_intrinsics", "check_rigid"]
    calls.clear()
    mvsgeom.fuse_depth_maps(1 / d[0], K[0], T[0], min_consistent=1)  # was 2 + 1 per view
    assert calls == ["check_intrinsics", "check_rigid"]
    calls.clear()
    with checks.disabled():
        mvsgeom.geometric_error(x["disparity_ref"], x["disparity_src"], *args)
    assert calls == ["check_intrinsics", "check_rigid"]  # called, returned at once


def _all_ops(x):
    args = (x["K_ref"], x["K_src"], x["src_T_ref"])
    K = torch.stack([x["K_ref"], x["K_src"]], 1)
    T = torch.stack([torch.eye(4, dtype=K.dtype)[None], x["src_T_ref"]], 1)
    maps = torch.stack([x["disparity_ref"], x["disparity_src"]], 1)
    images = torch.stack([x["ref"], x["src"]], 1)[:, :, :1].expand(1, 2, 3, 6, 7)  # (B, V, 3, H, W)
    return {
        "sweep": mvsgeom.plane_sweep(x["src"], x["planes"], *args),
        "project": mvsgeom.project_disparity(x["planes"], *args, size=(6, 7)),
        "warp": mvsgeom.warp_by_disparity(x["src"], x["disparity_ref"], *args),
        "rescale": mvsgeom.rescale_disparity(x["disparity_src"], *args),
        "cost": mvsgeom.geometric_cost_volume(
            x["disparity_ref"], x["disparity_src"], x["planes"], *args, sample_at="plane"
        ),
        "photo": mvsgeom.photometric_error(x["ref"], x["src"], x["disparity_ref"], *args),
        "geo": mvsgeom.geometric_error(x["disparity_ref"], x["disparity_src"], *args),
        "hull": mvsgeom.visual_hull(x["planes"], maps, K, T),
        "pose": mvsgeom.relative_pose(T[:, 0], T[:, 1]),
        "selfsup": tuple(vars(mvsgeom.self_supervised_loss(images, maps, K, T)).values()),
        "fuse": mvsgeom.fuse_depth_maps(
            1 / maps[0].clamp_min(0.1), K[0], T[0], min_consistent=1
        ).points,
    }


def _flat(out):
    if isinstance(out, torch.Tensor):
        return [out]
    return [t for o in out for t in _flat(o)]


def test_results_are_identical_with_the_checks_on_and_off(two_view, monkeypatch):
    x = _sweep_inputs(two_view)
    on = _all_ops(x)
    with checks.disabled():
        off = _all_ops(x)
    monkeypatch.setenv(checks.ENV_VAR, "0")
    env_off = _all_ops(x)
    for name in on:
        for a, b, c in zip(_flat(on[name]), _flat(off[name]), _flat(env_off[name])):
            assert torch.equal(a, b) and torch.equal(a, c), name


def test_model_forward_identical_with_the_checks_on_and_off():
    atvsnet = pytest.importorskip("atvsnet")
    torch.manual_seed(0)
    model = atvsnet.ATVSNet(atvsnet.ATVSNetConfig.tiny()).eval()
    K = torch.tensor([[60.0, 0, 47.5], [0, 60.0, 31.5], [0, 0, 1]]).expand(1, 2, 3, 3)
    T = torch.eye(4).repeat(1, 2, 1, 1)
    T[:, 1, 0, 3] = -0.1
    images = torch.rand(1, 2, 3, 64, 96)
    planes = mvsgeom.disparity_planes(0.1, 0.02, 32)
    with torch.no_grad():
        on = model(images, K, T, planes)
        with checks.disabled():
            off = model(images, K, T, planes)
    assert torch.equal(on.disparity, off.disparity) and torch.equal(on.confidence, off.confidence)
