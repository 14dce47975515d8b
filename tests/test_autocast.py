"""Under torch.autocast, mvsgeom's geometry stays in the inputs' precision and the model runs."""

from __future__ import annotations

import torch

import mvsgeom
from atvsnet import ATVSNet, ATVSNetConfig


def _cameras():
    K = torch.tensor([[[60.0, 0, 47.5], [0, 60.0, 31.5], [0, 0, 1]]])
    T = torch.eye(4)[None].clone()
    T[0, 0, 3] = -0.1
    return K, T


def test_geometry_ignores_autocast():
    K, T = _cameras()
    src = torch.rand(1, 4, 64, 96)
    planes = torch.linspace(0.1, 0.7, 8)[None]
    want_K = mvsgeom.scale_intrinsics(K, 0.25)
    want, want_mask = mvsgeom.plane_sweep(src, planes, K, K, T)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        K4 = mvsgeom.scale_intrinsics(K, 0.25)
        pose = mvsgeom.relative_pose(T, T)
        got, mask = mvsgeom.plane_sweep(src, planes, K, K, T)
    assert K4.dtype == pose.dtype == got.dtype == torch.float32
    assert torch.equal(K4, want_K) and torch.equal(got, want) and torch.equal(mask, want_mask)


def test_half_logits_are_normalised_in_the_planes_precision():
    logits = torch.randn(1, 8, 3, 3)
    planes = torch.linspace(0.1, 0.8, 8, dtype=torch.float64)[None]
    d = mvsgeom.expected_disparity(logits.to(torch.bfloat16), planes)
    assert d.dtype == torch.float64
    assert torch.allclose(d, mvsgeom.expected_disparity(logits.to(torch.bfloat16).double(), planes))


def test_tiny_model_under_cpu_autocast():
    torch.manual_seed(0)
    model = ATVSNet(ATVSNetConfig.tiny())
    K, T = _cameras()
    K, T = K.expand(1, 3, 3, 3), T.repeat(1, 3, 1, 1)
    T[:, 2, 0, 3] = 0.1
    planes = mvsgeom.disparity_planes(0.1, 0.02, 32)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = model(torch.rand(1, 3, 3, 64, 96), K, T, planes)
    assert out.disparity.dtype == torch.float32
    assert torch.isfinite(out.disparity).all()
    assert ((out.disparity >= planes.min() - 1e-4) & (out.disparity <= planes.max() + 1e-4)).all()
