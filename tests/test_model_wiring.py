"""Which cameras each geometric call of ATVSNet gets.

Every view has its own intrinsics and pose (the reference is not at the origin), so a
swapped K, a pose in the wrong direction or another pair's camera shows. The mvsgeom
functions are wrapped as atvsnet sees them (the ``mvsgeom`` module attribute) and every call
is recorded; each must get its own pair's cameras in the documented roles
``(..., K_ref, K_src, src_T_ref)``, computed here independently of the model: the
1/4-resolution intrinsics by the area rule ``f / 4``, ``(c + 0.5) / 4 - 0.5``, and
``src_T_ref = src_T_world @ inverse(ref_T_world)``.
"""

from __future__ import annotations

import dataclasses

import pytest
import torch
from scipy.spatial.transform import Rotation

import mvsgeom
from atvsnet.nn.config import ATVSNetConfig
from atvsnet.nn.model import ATVSNet

V, H, W, D = 3, 64, 96, 8
WRAPPED = (
    "plane_sweep",
    "photometric_error",
    "geometric_cost_volume",
    "geometric_error",
    "visual_hull",
    "expected_disparity",
)


def _cameras():
    """Distinct intrinsics per view, poses rotated about all axes, reference away from the origin."""
    K = torch.tensor(
        [
            [[80.0, 0, 47.5], [0, 82.0, 31.5], [0, 0, 1]],
            [[70.0, 0, 45.0], [0, 74.0, 33.0], [0, 0, 1]],
            [[92.0, 0, 50.25], [0, 88.0, 29.75], [0, 0, 1]],
        ],
        dtype=torch.float64,
    )
    rotvecs = [[0.02, -0.03, 0.01], [-0.04, 0.05, 0.02], [0.03, 0.04, -0.05]]
    cam_T_world = torch.eye(4, dtype=torch.float64).repeat(V, 1, 1)
    cam_T_world[:, :3, :3] = torch.from_numpy(Rotation.from_rotvec(rotvecs).as_matrix())
    cam_T_world[:, :3, 3] = torch.tensor(
        [[0.1, -0.05, 0.2], [-0.15, 0.02, 0.1], [0.12, 0.08, 0.25]]
    )
    return K, cam_T_world


def _expected():
    K, cam_T_world = _cameras()
    K4 = K.clone()
    K4[:, :2, :2] /= 4
    K4[:, :2, 2] = (K[:, :2, 2] + 0.5) / 4 - 0.5
    src_T_ref = {n: cam_T_world[n] @ torch.linalg.inv(cam_T_world[0]) for n in range(1, V)}
    return K4, src_T_ref


def _same(a, b):
    return a.shape[-2:] == b.shape[-2:] and torch.allclose(
        a.double().squeeze(0), b, atol=1e-5, rtol=1e-5
    )


@pytest.fixture
def record(monkeypatch):
    """Run the model once with every geometric call recorded: ``(calls, features)``."""

    def run(config):
        calls = []
        for name in WRAPPED:
            original = getattr(mvsgeom, name)

            def wrapper(*args, _name=name, _original=original, **kwargs):
                out = _original(*args, **kwargs)
                calls.append((_name, args, kwargs, out))
                return out

            monkeypatch.setattr(mvsgeom, name, wrapper)
        torch.manual_seed(0)
        model = ATVSNet(config).eval()
        features = []
        model.features.register_forward_hook(lambda mod, inp, out: features.append(out))
        K, cam_T_world = _cameras()
        planes = mvsgeom.disparity_planes(0.15, 0.05, D).reshape(1, D)
        images = torch.rand(1, V, 3, H, W, generator=torch.Generator().manual_seed(0))
        with torch.no_grad():
            model(images, K[None].float(), cam_T_world[None].float(), planes)
        return calls, features

    return run


def _pair_of(K_ref, K_src, pose, K4, src_T_ref):
    """``(n, direction)`` of the pair whose cameras these are, or None."""
    for n in range(1, V):
        if _same(K_ref, K4[0]) and _same(K_src, K4[n]) and _same(pose, src_T_ref[n]):
            return n, "ref<-src"
        if (
            _same(K_ref, K4[n])
            and _same(K_src, K4[0])
            and _same(pose, torch.linalg.inv(src_T_ref[n]))
        ):
            return n, "src<-ref"
    return None


CONFIGS = {
    "shared": ATVSNetConfig.tiny(),  # AAM1: one volume for every pair
    "per_pair": dataclasses.replace(ATVSNetConfig.tiny(), aggregation_points=("aam2",)),
}


@pytest.mark.parametrize("name", CONFIGS)
def test_every_geometric_call_gets_its_own_pairs_cameras(record, name):
    calls, features = record(CONFIGS[name])
    K4, src_T_ref = _expected()
    high = [f[0] for f in features]
    low = [f[1] for f in features]
    sweeps = [c for c in calls if c[0] == "plane_sweep"]
    seen = {}
    for _, args, kwargs, _ in sweeps:
        src, _, K_ref, K_src, pose = args
        pair = _pair_of(K_ref, K_src, pose, K4, src_T_ref)
        assert pair is not None, "a plane sweep got cameras of no pair in the documented roles"
        n, direction = pair
        if direction == "ref<-src":  # CRM (high-level) or photometric (low-level) sweep
            kind = "high" if src is high[n] else "low"
            assert src is (high[n] if kind == "high" else low[n])
            ref_size = tuple((high[0] if kind == "high" else low[0]).shape[-2:])
        else:  # source -> reference pass: the reference features warped into view n
            kind = "high"
            assert src is high[0]
            ref_size = tuple(high[n].shape[-2:])
        assert tuple(kwargs["ref_size"]) == ref_size
        seen[n, direction, kind] = seen.get((n, direction, kind), 0) + 1
    expected = {
        (n, d, k): 1
        for n in range(1, V)
        for d, k in (("ref<-src", "high"), ("src<-ref", "high"), ("ref<-src", "low"))
    }
    assert seen == expected

    # the source disparity of pair n: the expectation taken right after its reverse sweep
    disparity_src = {}
    for i, (fn, args, _, _) in enumerate(calls):
        if fn == "plane_sweep" and args[0] is high[0]:
            n, _ = _pair_of(*args[2:5], K4, src_T_ref)
            disparity_src[n] = next(c[3] for c in calls[i + 1 :] if c[0] == "expected_disparity")

    photometric = [c for c in calls if c[0] == "photometric_error"]
    volumes = [c for c in calls if c[0] == "geometric_cost_volume"]
    errors = [c for c in calls if c[0] == "geometric_error"]
    assert len(photometric) == len(volumes) == len(errors) == V - 1
    for n, (p, v, e) in enumerate(zip(photometric, volumes, errors), start=1):
        ref, src, d_ref, *cams = p[1]
        assert ref is low[0] and src is low[n]
        assert _pair_of(*cams, K4, src_T_ref) == (n, "ref<-src")
        v_ref, v_src, _, *cams = v[1]
        assert _pair_of(*cams, K4, src_T_ref) == (n, "ref<-src")
        assert v_src is disparity_src[n] and v_ref is d_ref
        e_ref, e_src, *cams = e[1]
        assert _pair_of(*cams, K4, src_T_ref) == (n, "ref<-src")
        assert e_src is disparity_src[n] and e_ref is d_ref

    hulls = [c for c in calls if c[0] == "visual_hull"]
    assert len(hulls) == (1 if name == "shared" else V - 1)
    K, cam_T_world = _cameras()
    for _, (_, views, K_views, T_views), _, _ in hulls:
        assert _same(K_views[0], K4) and _same(T_views[0], cam_T_world)
        for n in range(1, V):
            assert torch.equal(views[:, n], disparity_src[n])
