"""Samples landing exactly on the image border, in every op that samples.

Identity pose, reference principal point integer, source principal point shifted by
``dx`` (``dy``): reference pixel ``x`` samples the source at exactly ``x + dx``. Focal lengths
are powers of two, so the projection is exact in binary and the sample lands *on* the border.
The rule (docs/conventions.md): a nearest sample is in bounds for ``-0.5 <= x < W - 0.5``, a
bilinear one for ``0 <= x <= W - 1``; an in-bounds sample is never 0 (the source is > 0).
"""

import pytest
import torch

import mvsgeom

SIZES = [(4, 6), (5, 10), (6, 14), (4, 21), (8, 32), (3, 7)]
DTYPES = [torch.float32, torch.float64]


def _cams(H, W, dx, dy, dtype, f=32.0):
    K_ref = torch.tensor([[[f, 0, W // 2], [0, f, H // 2], [0, 0, 1]]], dtype=dtype)
    K_src = K_ref.clone()
    K_src[0, 0, 2] += dx
    K_src[0, 1, 2] += dy
    return K_ref, K_src, torch.eye(4, dtype=dtype)[None]


def _expected(H, W, dx, dy, mode):
    """The in-bounds rule applied to the exact sample positions ``(x + dx, y + dy)``."""
    y, x = torch.meshgrid(torch.arange(H) + dy, torch.arange(W) + dx, indexing="ij")
    if mode == "nearest":
        return (x >= -0.5) & (x < W - 0.5) & (y >= -0.5) & (y < H - 0.5)
    return (x >= 0) & (x <= W - 1) & (y >= 0) & (y <= H - 1)


SHIFTS = [(0.5, 0.0), (-0.5, 0.0), (0.0, 0.5), (0.0, -0.5), (0.5, 0.5), (1.0, 0.0), (0.0, -1.0)]


def _check(mask, values, expected):
    """``mask`` ``(..., H, W)`` equals ``expected`` everywhere; masked-in values are > 0, others 0."""
    mask = mask.expand(values.shape)
    assert torch.equal(mask, expected.expand(mask.shape))
    assert bool((values[mask] > 0).all()), "an in-bounds sample returned 0"
    assert bool((values[~mask] == 0).all())


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("H, W", SIZES)
@pytest.mark.parametrize("mode", ["nearest", "bilinear"])
def test_plane_sweep_border(H, W, mode, dtype):
    src = torch.rand(1, 2, H, W, dtype=dtype, generator=torch.Generator().manual_seed(W)) + 1
    planes = torch.tensor([[0.0, 0.25, 0.5, 1.0]], dtype=dtype)
    for dx, dy in SHIFTS:
        K_ref, K_src, T = _cams(H, W, dx, dy, dtype)
        for chunk in (None, 3):
            warped, mask = mvsgeom.plane_sweep(src, planes, K_ref, K_src, T, mode=mode, chunk=chunk)
            _check(mask[:, None], warped, _expected(H, W, dx, dy, mode))


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("H, W", SIZES)
@pytest.mark.parametrize("mode", ["nearest", "bilinear"])
def test_warp_by_disparity_border(H, W, mode, dtype):
    src = torch.rand(1, 2, H, W, dtype=dtype, generator=torch.Generator().manual_seed(W)) + 1
    disparity = torch.full((1, 1, H, W), 0.5, dtype=dtype)
    for dx, dy in SHIFTS:
        K_ref, K_src, T = _cams(H, W, dx, dy, dtype)
        warped, mask = mvsgeom.warp_by_disparity(src, disparity, K_ref, K_src, T, mode=mode)
        _check(mask, warped, _expected(H, W, dx, dy, mode))


@pytest.mark.parametrize("H, W", SIZES)
def test_plane_sweep_agrees_with_warp_by_disparity_at_the_border(H, W):
    """The same sample (one plane, a constant map) gets the same mask and value from both."""
    src = torch.rand(1, 1, H, W, generator=torch.Generator().manual_seed(W)) + 1
    for dx, dy in SHIFTS:
        K_ref, K_src, T = _cams(H, W, dx, dy, torch.float32, f=37.0)
        swept, m_sweep = mvsgeom.plane_sweep(
            src, torch.tensor([[0.5]]), K_ref, K_src, T, mode="nearest"
        )
        warped, m_warp = mvsgeom.warp_by_disparity(
            src, torch.full((1, 1, H, W), 0.5), K_ref, K_src, T, mode="nearest"
        )
        assert torch.equal(m_sweep[:, 0], m_warp[:, 0])
        assert torch.equal(swept[:, :, 0], warped)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("H, W", SIZES)
@pytest.mark.parametrize("mode", ["nearest", "bilinear"])
@pytest.mark.parametrize("sample_at", ["estimate", "plane"])
def test_geometric_cost_volume_border(H, W, mode, sample_at, dtype):
    d_ref = torch.full((1, 1, H, W), 0.5, dtype=dtype)
    d_src = torch.full((1, 1, H, W), 0.25, dtype=dtype)
    planes = torch.tensor([[0.5, 1.0]], dtype=dtype)  # |0.25 - d_i| > 0 on every plane
    for dx, dy in SHIFTS:
        K_ref, K_src, T = _cams(H, W, dx, dy, dtype)
        volume, mask = mvsgeom.geometric_cost_volume(
            d_ref, d_src, planes, K_ref, K_src, T, sample_at=sample_at, mode=mode
        )
        _check(mask[:, 1], volume[:, 1], _expected(H, W, dx, dy, mode))


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("H, W", SIZES)
@pytest.mark.parametrize("mode", ["nearest", "bilinear"])
def test_geometric_error_border(H, W, mode, dtype):
    d_ref = torch.full((1, 1, H, W), 0.5, dtype=dtype)
    d_src = torch.full((1, 1, H, W), 0.25, dtype=dtype)
    for dx, dy in SHIFTS:
        K_ref, K_src, T = _cams(H, W, dx, dy, dtype)
        error, mask = mvsgeom.geometric_error(d_ref, d_src, K_ref, K_src, T, mode=mode)
        _check(mask, error, _expected(H, W, dx, dy, mode))


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("H, W", SIZES)
@pytest.mark.parametrize("mode", ["nearest", "bilinear"])
def test_visual_hull_border(H, W, mode, dtype):
    """Reference on/behind its surface (1), source in front of its surface (0): where the source
    sees the voxel the hull is 1/2, where it does not (past the border) 1 ("ignore")."""
    maps = torch.stack([torch.full((1, H, W), 0.5), torch.full((1, H, W), 0.25)])[None].to(dtype)
    planes = torch.tensor([[0.375]], dtype=dtype)
    for dx, dy in SHIFTS:
        K_ref, K_src, _ = _cams(H, W, dx, dy, dtype)
        K = torch.cat([K_ref, K_src])[None]
        hull = mvsgeom.visual_hull(
            planes, maps, K, torch.eye(4, dtype=dtype).expand(1, 2, 4, 4), mode=mode
        )
        seen = _expected(H, W, dx, dy, mode)
        assert torch.equal(hull[0, 0, 0], torch.where(seen, 0.5, 1.0).to(dtype))
