"""Probe suite: every bad input of issue 10 gets a correct masked result or an error naming the argument.

One parametrized case per listed item; each asserts the decision documented in the op's
docstring and in docs/conventions.md ("Invalid inputs").
"""

from __future__ import annotations

import dataclasses
import struct
import zlib

import numpy as np
import pytest
import torch

import mvsgeom
import mvsgeom.io
from atvsnet.nn.config import ATVSNetConfig
from atvsnet.nn.model import ATVSNet

F64 = torch.float64
NAN, INF = float("nan"), float("inf")


# -- a small exact two-view setup ---------------------------------------------------------------


def _K(B=1, dtype=F64):
    return (
        torch.tensor([[40.0, 0, 15.5], [0, 40.0, 11.5], [0, 0, 1]], dtype=dtype)
        .expand(B, 3, 3)
        .clone()
    )


def _T(B=1, dtype=F64):
    T = torch.eye(4, dtype=dtype).repeat(B, 1, 1)
    T[:, 0, 3] = -0.1  # source 0.1 to the right
    return T


def _disp(B=1, dtype=F64):
    return torch.full((B, 1, 24, 32), 0.5, dtype=dtype)


# -- non-finite planes: masked in mvsgeom, refused by ATVSNet -----------------------------------

BAD_PLANES = {"nan": NAN, "inf": INF, "-inf": -INF, "negative": -0.2}


@pytest.mark.parametrize("bad", list(BAD_PLANES))
@pytest.mark.parametrize("sample_at", ["estimate", "plane"])
def test_geometric_cost_volume_masks_invalid_planes(bad, sample_at):
    planes = torch.tensor([[0.2, 0.5, 0.8]], dtype=F64)
    broken = planes.clone()
    broken[0, 1] = BAD_PLANES[bad]
    args = (_disp(), _disp(), broken, _K(), _K(), _T())
    vol, mask = mvsgeom.geometric_cost_volume(*args, sample_at=sample_at)
    ref_vol, ref_mask = mvsgeom.geometric_cost_volume(
        _disp(), _disp(), planes, _K(), _K(), _T(), sample_at=sample_at
    )
    assert torch.isfinite(vol).all()
    assert not mask[:, :, 1].any() and (vol[:, :, 1] == 0).all()
    keep = [0, 2]  # the other planes are untouched
    assert torch.equal(vol[:, :, keep], ref_vol[:, :, keep]) and torch.equal(
        mask[:, :, keep], ref_mask[:, :, keep]
    )
    # gradients stay finite too
    p = broken.clone().requires_grad_()
    d = _disp().requires_grad_()
    mvsgeom.geometric_cost_volume(d, _disp(), p, _K(), _K(), _T(), sample_at=sample_at)[
        0
    ].sum().backward()
    assert torch.isfinite(p.grad).all() and torch.isfinite(d.grad).all()


@pytest.mark.parametrize("bad", list(BAD_PLANES))
def test_plane_sweep_masks_invalid_planes(bad):
    planes = torch.tensor([[0.2, BAD_PLANES[bad], 0.8]], dtype=F64)
    warped, mask = mvsgeom.plane_sweep(
        torch.rand(1, 2, 24, 32, dtype=F64), planes, _K(), _K(), _T()
    )
    assert torch.isfinite(warped).all() and not mask[:, 1].any() and (warped[:, :, 1] == 0).all()
    assert mask[:, 0].any()


@pytest.mark.parametrize("bad", list(BAD_PLANES))
def test_visual_hull_gives_zero_for_invalid_planes(bad):
    K = _K().expand(1, 2, 3, 3)
    T = torch.stack([torch.eye(4, dtype=F64), _T()[0]])[None]
    maps = torch.full((1, 2, 1, 24, 32), 0.5, dtype=F64)
    planes = torch.tensor([[0.2, BAD_PLANES[bad], 0.8]], dtype=F64)
    hull = mvsgeom.visual_hull(planes, maps, K, T)
    good = mvsgeom.visual_hull(planes[:, [0, 2]], maps, K, T)
    assert torch.isfinite(hull).all() and (hull[:, :, 1] == 0).all()
    assert torch.equal(hull[:, :, [0, 2]], good)


# -- cameras: NaN/inf, non-pinhole K, non-rigid poses refused by name, in every op ------------


def _corrupt_K(kind):
    K = _K()
    if kind == "nan":
        K[0, 0, 2] = NAN
    elif kind == "inf":
        K[0, 1, 1] = INF
    elif kind == "singular":
        K[0, :2, :2] = torch.tensor([[40.0, 40.0], [40.0, 40.0]])
    elif kind == "zero":
        K[0] = 0
    elif kind == "last_row":
        K[0, 2] = torch.tensor([0.0, 0.1, 1.0])
    elif kind == "negative_focal":
        K[0, 0, 0] = -40.0
    return K


def _corrupt_T(kind):
    T = _T()
    if kind == "nan":
        T[0, 1, 3] = NAN
    elif kind == "inf":
        T[0, 0, 0] = INF
    elif kind == "bottom_row":
        T[0, 3] = torch.tensor([0.0, 0.0, 0.5, 1.0])
    elif kind == "scaled":
        T[0, :3, :3] *= 4.0
    elif kind == "sheared":
        T[0, 0, 1] = 0.2
    elif kind == "reflection":
        T[0, 0, 0] = -1.0
    return T


def _two_view_ops():
    img, d = torch.rand(1, 3, 24, 32, dtype=F64), _disp()
    planes = torch.tensor([[0.2, 0.5, 0.8]], dtype=F64)
    return {
        "project_disparity": lambda Kr, Ks, T: mvsgeom.project_disparity(
            planes, Kr, Ks, T, size=(24, 32)
        ),
        "warp_by_disparity": lambda Kr, Ks, T: mvsgeom.warp_by_disparity(img, d, Kr, Ks, T),
        "rescale_disparity": lambda Kr, Ks, T: mvsgeom.rescale_disparity(d, Kr, Ks, T),
        "plane_sweep": lambda Kr, Ks, T: mvsgeom.plane_sweep(img, planes, Kr, Ks, T),
        "geometric_cost_volume": lambda Kr, Ks, T: mvsgeom.geometric_cost_volume(
            d, d, planes, Kr, Ks, T
        ),
        "photometric_error": lambda Kr, Ks, T: mvsgeom.photometric_error(img, img, d, Kr, Ks, T),
        "geometric_error": lambda Kr, Ks, T: mvsgeom.geometric_error(d, d, Kr, Ks, T),
    }


def _multi_view_ops():
    def views(K_src, T_src):
        K = torch.cat([_K(), K_src])  # (2, 3, 3): view 0 good, view 1 possibly corrupted
        T = torch.cat([torch.eye(4, dtype=F64)[None], T_src])
        return K, T

    planes = torch.tensor([[0.2, 0.5, 0.8]], dtype=F64)
    maps = torch.full((1, 2, 1, 24, 32), 0.5, dtype=F64)
    images = torch.rand(2, 3, 24, 32, dtype=F64)
    return {
        "visual_hull": lambda K, T: mvsgeom.visual_hull(
            planes, maps, *(x[None] for x in views(K, T))
        ),
        "fuse_depth_maps": lambda K, T: mvsgeom.fuse_depth_maps(
            torch.full((2, 1, 24, 32), 2.0, dtype=F64), *views(K, T)
        ),
        "classical_mvs": lambda K, T: mvsgeom.classical_mvs(
            images, *views(K, T), planes[0], scale=1.0, aggregation="none"
        ),
        "relative_pose": lambda K, T: mvsgeom.relative_pose(torch.eye(4, dtype=F64)[None], T),
    }


K_KINDS = ["nan", "inf", "singular", "zero", "last_row", "negative_focal"]
T_KINDS = ["nan", "inf", "bottom_row", "scaled", "sheared", "reflection"]
TWO_VIEW = list(_two_view_ops())
MULTI_VIEW = list(_multi_view_ops())


@pytest.mark.parametrize("kind", K_KINDS)
@pytest.mark.parametrize("op", TWO_VIEW)
def test_two_view_ops_refuse_bad_intrinsics_by_name(op, kind):
    fn = _two_view_ops()[op]
    with pytest.raises(ValueError, match=r"^K_src: .*pinhole"):
        fn(_K(), _corrupt_K(kind), _T())
    with pytest.raises(ValueError, match=r"^K_ref: .*pinhole"):
        fn(_corrupt_K(kind), _K(), _T())


@pytest.mark.parametrize("kind", T_KINDS)
@pytest.mark.parametrize("op", TWO_VIEW)
def test_two_view_ops_refuse_non_rigid_poses_by_name(op, kind):
    with pytest.raises(ValueError, match=r"^src_T_ref: .*rigid"):
        _two_view_ops()[op](_K(), _K(), _corrupt_T(kind))


@pytest.mark.parametrize("kind", K_KINDS)
@pytest.mark.parametrize("op", [o for o in MULTI_VIEW if o != "relative_pose"])
def test_multi_view_ops_refuse_bad_intrinsics_by_name(op, kind):
    with pytest.raises(ValueError, match=r"^K: matrix \((0, )?1,?\) is not a pinhole"):
        _multi_view_ops()[op](_corrupt_K(kind), _T())


@pytest.mark.parametrize("kind", T_KINDS)
@pytest.mark.parametrize("op", MULTI_VIEW)
def test_multi_view_ops_refuse_non_rigid_poses_by_name(op, kind):
    name = "src_T_world" if op == "relative_pose" else "cam_T_world"
    with pytest.raises(ValueError, match=rf"^{name}: .*rigid"):
        _multi_view_ops()[op](_K(), _corrupt_T(kind))


def test_rigid_poses_with_rounded_rotations_pass():
    """A rotation stored with 6 decimals (as in text camera files) is still accepted."""
    a = 0.3
    R = torch.tensor([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]], dtype=F64)
    T = torch.eye(4, dtype=F64)[None].clone()
    T[0, :3, :3] = torch.round(R * 1e6) / 1e6
    mvsgeom.check_rigid(T=T)
    mvsgeom.check_rigid(T=T.float())


# -- empty dimensions -----------------------------------------------------------------------------


PLANE_SWEEP_EMPTY = {  # (B, D, source size, ref_size)
    "B": (0, 3, (24, 32), None),
    "D": (1, 0, (24, 32), None),
    "H": (1, 3, (0, 32), None),  # the reference grid defaults to the (empty) source's
    "W": (1, 3, (24, 0), None),
    "empty source": (1, 3, (0, 32), (24, 32)),  # nothing to sample: all masked zeros
}


@pytest.mark.parametrize("case", list(PLANE_SWEEP_EMPTY))
def test_plane_sweep_empty_dimensions(case):
    B, D, (Hs, Ws), ref_size = PLANE_SWEEP_EMPTY[case]
    src = torch.rand(B, 2, Hs, Ws, dtype=F64)
    planes = torch.rand(B, D, dtype=F64)
    warped, mask = mvsgeom.plane_sweep(src, planes, _K(B), _K(B), _T(B), ref_size=ref_size)
    want = (B, 2, D, *((Hs, Ws) if ref_size is None else ref_size))
    assert warped.shape == want and mask.shape == (want[0], *want[2:])
    assert not mask.any() and (warped == 0).all()


@pytest.mark.parametrize("empty", ["B", "H", "W"])
def test_depth_metrics_empty_dimensions(empty):
    shape = {"B": (0, 1, 4, 4), "H": (2, 1, 0, 4), "W": (2, 1, 4, 0)}[empty]
    m = mvsgeom.depth_metrics(
        torch.ones(shape), torch.ones(shape), torch.ones(shape, dtype=torch.bool)
    )
    for name in (*mvsgeom.METRIC_NAMES, "valid_pixels"):
        assert m[name].shape == (shape[0],) and (m[name] == 0).all()


@pytest.mark.parametrize("empty", ["H", "W", "D"])
def test_classical_mvs_refuses_empty_dimensions(empty):
    H, W, D = (0 if empty == "H" else 24), (0 if empty == "W" else 32), (0 if empty == "D" else 3)
    images = torch.rand(2, 1, H, W, dtype=F64)
    K = torch.cat([_K(), _K()])
    T = torch.cat([torch.eye(4, dtype=F64)[None], _T()])
    arg = {"H": "images: H", "W": "images: W", "D": "planes: D"}[empty]
    with pytest.raises(mvsgeom.ShapeError, match=f"^{arg}"):
        mvsgeom.classical_mvs(images, K, T, torch.linspace(0.2, 0.8, D, dtype=F64))


# -- soft argmax and metrics ----------------------------------------------------------------------


@pytest.mark.parametrize("bad", ["all_-inf", "nan", "+inf"])
def test_expected_disparity_without_a_distribution_is_zero(bad):
    logits = torch.randn(1, 4, 2, 3, dtype=F64)
    if bad == "all_-inf":
        logits[0, :, 0, 0] = -INF
    else:
        logits[0, 2, 0, 0] = NAN if bad == "nan" else INF
    logits[0, 1, 1, 1] = -INF  # some -inf planes: a valid zero probability
    logits.requires_grad_()
    planes = torch.tensor([[0.1, 0.2, 0.3, 0.4]], dtype=F64)
    d, p = mvsgeom.expected_disparity(logits, planes, return_probability=True)
    assert torch.isfinite(d).all() and torch.isfinite(p).all()
    assert d[0, 0, 0, 0] == 0 and (p[0, :, 0, 0] == 0).all()
    assert p[0, 1, 1, 1] == 0 and torch.allclose(p[0, :, 1, 1].sum(), torch.tensor(1.0, dtype=F64))
    clean = logits.detach().clone()
    clean[0, :, 0, 0] = 0
    want = (clean.softmax(1) * planes[:, :, None, None]).sum(1, keepdim=True)
    assert torch.allclose(d[0, 0].flatten()[1:], want[0, 0].flatten()[1:])
    d.sum().backward()
    assert torch.isfinite(logits.grad).all() and (logits.grad[0, :, 0, 0] == 0).all()


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_depth_metrics_in_half_precision_are_computed_in_float32(dtype):
    g = torch.Generator().manual_seed(0)
    gt = 500 + 100 * torch.rand(2, 1, 200, 200, generator=g)  # squares and sums overflow float16
    pred = gt * (1 + 0.05 * torch.randn(2, 1, 200, 200, generator=g))
    half = mvsgeom.depth_metrics(pred.to(dtype), gt.to(dtype))
    full = mvsgeom.depth_metrics(pred.to(dtype).float(), gt.to(dtype).float())
    for name, value in full.items():
        assert half[name].dtype == torch.float32 and torch.isfinite(half[name]).all()
        assert torch.equal(half[name], value), name


# -- ATVSNet ------------------------------------------------------------------------------------

TINY = ATVSNetConfig.tiny()


def _net(norm="batch", dtype=torch.float32):
    torch.manual_seed(0)
    return ATVSNet(dataclasses.replace(TINY, norm=norm)).to(dtype).eval()


def _net_inputs(B=1, H=32, W=64, D=8, dtype=torch.float32, seed=0):
    g = torch.Generator().manual_seed(seed)
    V = 2
    K = (
        torch.tensor([[0.8 * W, 0, (W - 1) / 2], [0, 0.8 * W, (H - 1) / 2], [0, 0, 1]], dtype=dtype)
        .expand(B, V, 3, 3)
        .clone()
    )
    T = torch.eye(4, dtype=dtype).repeat(B, V, 1, 1)
    T[:, 1, 0, 3] = -0.1
    planes = mvsgeom.disparity_planes(0.15, 0.05, D).to(dtype).expand(B, D).clone()
    return dict(
        images=torch.rand(B, V, 3, H, W, generator=g, dtype=dtype),
        K=K,
        cam_T_world=T,
        planes=planes,
    )


def _with(inputs, **changes):
    return {**inputs, **changes}


ATVSNET_REFUSALS = {
    "B=0": (
        lambda x: _with(
            x,
            images=x["images"][:0],
            K=x["K"][:0],
            cam_T_world=x["cam_T_world"][:0],
            planes=x["planes"][:0],
        ),
        mvsgeom.ShapeError,
        "^images: batch size",
    ),
    "H=0": (
        lambda x: _with(x, images=x["images"][..., :0, :]),
        mvsgeom.ShapeError,
        "^images: H and W",
    ),
    "W=0": (
        lambda x: _with(x, images=x["images"][..., :0]),
        mvsgeom.ShapeError,
        "^images: H and W",
    ),
    "D=0": (
        lambda x: _with(x, planes=x["planes"][:, :0]),
        mvsgeom.ShapeError,
        "^planes: .*positive multiple of 8",
    ),
    "32x32": (
        lambda x: _with(x, images=x["images"][..., :32]),
        mvsgeom.ShapeError,
        "^images: 32x32 is below the minimum size 32x64",
    ),
    "uint8 images": (
        lambda x: _with(x, images=(x["images"] * 255).to(torch.uint8)),
        mvsgeom.ShapeError,
        "^images: expected floating-point",
    ),
    "int planes": (
        lambda x: _with(x, planes=x["planes"].long()),
        mvsgeom.DTypeError,  # a dtype, not a shape (mvsgeom's DTypeError, a ValueError too)
        "^planes: expected a floating-point",
    ),
    "float64 K": (lambda x: _with(x, K=x["K"].double()), mvsgeom.DTypeError, "^cam_T_world: dtype"),
    "nan plane": (
        lambda x: _with(x, planes=x["planes"].index_fill(1, torch.tensor([3]), NAN)),
        ValueError,
        "^planes: expected finite",
    ),
    "inf plane": (
        lambda x: _with(x, planes=x["planes"].index_fill(1, torch.tensor([3]), INF)),
        ValueError,
        "^planes: expected finite",
    ),
    "nan K": (
        lambda x: _with(x, K=x["K"].index_fill(3, torch.tensor([2]), NAN)),
        ValueError,
        "^K: .*NaN or inf",
    ),
    "singular K": (
        lambda x: _with(x, K=x["K"] * torch.tensor([0.0, 1, 1])[:, None]),
        ValueError,
        "^K: .*pinhole",
    ),
    "nan pose": (
        lambda x: _with(x, cam_T_world=x["cam_T_world"].index_fill(3, torch.tensor([3]), NAN)),
        ValueError,
        "^cam_T_world: .*NaN or inf",
    ),
    "scaled pose": (
        lambda x: _with(x, cam_T_world=x["cam_T_world"] * torch.tensor([2.0, 2, 2, 1])[:, None]),
        ValueError,
        "^cam_T_world: .*rigid",
    ),
}


@pytest.mark.parametrize("case", list(ATVSNET_REFUSALS))
def test_atvsnet_refuses_bad_inputs_by_name(case):
    make, error, pattern = ATVSNET_REFUSALS[case]
    with pytest.raises(error, match=pattern):
        _net()(**make(_net_inputs()))


def test_atvsnet_group_norm_takes_32x32():
    out = _net("group")(**_net_inputs(H=32, W=32))
    assert out.disparity.shape == (1, 1, 32, 32) and torch.isfinite(out.disparity).all()


def test_atvsnet_casts_float64_images_to_the_model_dtype():
    x = _net_inputs()
    net = _net()
    with torch.no_grad():
        a = net(**x).disparity
        b = net(**_with(x, images=x["images"].double())).disparity
    assert b.dtype == torch.float32 and torch.equal(a, b)


@pytest.mark.parametrize("norm", ["batch", "instance", "group"])
def test_atvsnet_items_do_not_influence_each_other_at_inference(norm):
    """Sample 0 alone and in a batch with a NaN (or just different) sample 1: same output."""
    net = _net(norm, dtype=F64)  # float64: batched and single convolutions agree to rounding
    x = _net_inputs(B=2, seed=1, dtype=F64)
    with torch.no_grad():
        alone = net(**{k: v[:1] for k, v in x.items()})
        x["images"][1, 0, 1, 5, 7] = NAN
        x["images"][1, 1] *= 50.0
        both = net(**x)
    for field in ("disparity", "depth", "confidence", "initial_disparity", "logits"):
        a, b = getattr(alone, field), getattr(both, field)[:1]
        assert torch.isfinite(b).all(), field
        torch.testing.assert_close(b, a, rtol=1e-9, atol=1e-10)


def test_batch_norm_still_uses_batch_statistics_in_training():
    """Training behaviour is unchanged: norm="batch" in train mode mixes the batch."""
    from atvsnet.nn.blocks import make_norm

    norm = make_norm("batch", 4, dims=2, affine=False)
    x = torch.randn(3, 4, 5, 5)
    torch.testing.assert_close(
        norm.train()(x), torch.nn.functional.batch_norm(x, None, None, training=True)
    )
    torch.testing.assert_close(
        norm.eval()(x), torch.cat([norm.train()(x[i : i + 1]) for i in range(3)])
    )


# -- point clouds ---------------------------------------------------------------------------------


@pytest.mark.parametrize("which", ["points", "gt_points"])
@pytest.mark.parametrize("bad", [NAN, INF])
def test_pointcloud_metrics_refuses_non_finite_points(which, bad):
    pts = {"points": torch.rand(10, 3), "gt_points": torch.rand(12, 3)}
    pts[which][3, 1] = bad
    with pytest.raises(ValueError, match=f"^{which}: 1 of"):
        mvsgeom.pointcloud_metrics(pts["points"], pts["gt_points"], (0.1,))
    with pytest.raises(ValueError, match="^query: 1 of"):
        mvsgeom.nearest_distances(pts[which], torch.rand(4, 3))


# -- PLY ------------------------------------------------------------------------------------------

_HEAD = "ply\nformat ascii 1.0\n"
PLY_CASES = {
    "negative count": _HEAD
    + "element vertex -3\nproperty float x\nproperty float y\nproperty float z\nend_header\n",
    "non-numeric count": _HEAD
    + "element vertex lots\nproperty float x\nproperty float y\nproperty float z\nend_header\n",
    "fractional count": _HEAD
    + "element vertex 1.5\nproperty float x\nproperty float y\nproperty float z\nend_header\n",
    "short element line": _HEAD
    + "element vertex\nproperty float x\nproperty float y\nproperty float z\nend_header\n",
    "short property line": _HEAD
    + "element vertex 1\nproperty float\nproperty float y\nproperty float z\nend_header\n0 0 0\n",
    "short list property": _HEAD
    + "element vertex 1\nproperty float x\nproperty float y\nproperty float z\n"
    "element face 0\nproperty list uchar\nend_header\n0 0 0\n",
    "non-numeric value": _HEAD
    + "element vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 zero 0\n",
    "short vertex line": _HEAD
    + "element vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n1 1\n",
    "uchar colour 300": _HEAD
    + "element vertex 1\nproperty float x\nproperty float y\nproperty float z\n"
    "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n0 0 0 300 0 0\n",
    "negative colour": _HEAD
    + "element vertex 1\nproperty float x\nproperty float y\nproperty float z\n"
    "property int red\nproperty int green\nproperty int blue\nend_header\n0 0 0 -1 0 0\n",
    "float colour 2.0": _HEAD
    + "element vertex 1\nproperty float x\nproperty float y\nproperty float z\n"
    "property float red\nproperty float green\nproperty float blue\nend_header\n0 0 0 2.0 0 0\n",
    "not a ply": "hello\n",
    "no end_header": _HEAD + "element vertex 1\n",
}


@pytest.mark.parametrize("case", list(PLY_CASES))
def test_read_ply_errors_name_the_file(tmp_path, case):
    path = tmp_path / "bad.ply"
    path.write_text(PLY_CASES[case])
    with pytest.raises(mvsgeom.io.PLYError) as info:
        mvsgeom.io.read_ply(path)
    assert str(info.value).startswith(str(path) + ": ")


def test_read_ply_binary_ushort_colours_out_of_range(tmp_path):
    path = tmp_path / "wide.ply"
    head = (
        "ply\nformat binary_little_endian 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
        "property float z\nproperty ushort red\nproperty ushort green\nproperty ushort blue\nend_header\n"
    )
    path.write_bytes(head.encode() + struct.pack("<3f3H", 0, 0, 0, 300, 0, 0))
    with pytest.raises(mvsgeom.io.PLYError, match=f"^{path}: colour 'red'"):
        mvsgeom.io.read_ply(path)


def test_read_ply_float_colours_in_unit_range_are_scaled(tmp_path):
    path = tmp_path / "float.ply"
    path.write_text(
        _HEAD + "element vertex 1\nproperty float x\nproperty float y\nproperty float z\n"
        "property float red\nproperty float green\nproperty float blue\nend_header\n1 2 3 0 0.5 1\n"
    )
    points, colors = mvsgeom.io.read_ply(path)
    assert points.tolist() == [[1.0, 2.0, 3.0]] and colors.tolist() == [[0, 128, 255]]


# -- images: decompression bombs ------------------------------------------------------------------


def _png_header_only(width: int, height: int) -> bytes:
    def chunk(kind: bytes, data: bytes) -> bytes:
        return (
            struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
        )

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", ihdr)
        + chunk(b"IDAT", zlib.compress(b""))
        + chunk(b"IEND", b"")
    )


def test_png_declaring_30000_squared_is_refused_naming_the_file(tmp_path):
    from mvsgeom.io import SceneFormatError, read_image
    from mvsgeom.io._common import decode_image_bytes

    path = tmp_path / "bomb.png"
    path.write_bytes(_png_header_only(30000, 30000))
    with pytest.raises(SceneFormatError, match=f"^{path}: image too large"):
        read_image(path)
    with pytest.raises(SceneFormatError, match="^inside.h5: image too large"):
        decode_image_bytes(path.read_bytes(), "inside.h5")


def test_camera_checks_are_exact_under_autocast():
    """A valid pose passes under bfloat16 autocast (the check's R^T R is not computed in bf16)."""
    a = torch.tensor(0.7)
    T = torch.eye(4)[None].clone()
    T[0, :3, :3] = torch.tensor(
        [[a.cos(), -a.sin(), 0], [a.sin(), a.cos(), 0], [0, 0, 1]]
    ) @ torch.tensor([[1, 0, 0], [0, a.cos(), -a.sin()], [0, a.sin(), a.cos()]])
    with torch.autocast("cpu", dtype=torch.bfloat16):
        mvsgeom.check_rigid(T=T)
        mvsgeom.check_intrinsics(K=_K(dtype=torch.float32))
