"""plane_sweep against the loop reference, Kornia's homography warp, and its own properties."""

from __future__ import annotations

import pytest
import reference as R
import torch
from conftest import assert_close, camera_leaves, cameras_from, grads_of, weighted_sum
from hypothesis import given, settings
from hypothesis import strategies as st
from kornia.geometry.transform import warp_perspective

import mvsgeom
import mvsgeom.testing as mt
from mvsgeom import plane_sweep

F64 = torch.float64


def _to(device, *tensors):
    return [x.to(device) for x in tensors]


def _cpu(out):
    return tuple(x.cpu() for x in out)


def _check(got, want, tol=1e-9):
    (w, m), (wr, mr) = got, want
    assert m.dtype == torch.bool
    assert torch.equal(m, mr), f"masks differ at {(m != mr).nonzero()[:5].tolist()}"
    assert_close(w, wr, tol, "warped")
    assert (w.permute(0, 2, 3, 4, 1)[~m] == 0).all(), "masked entries must be exactly 0"


class TestPlaneSweep:
    def test_smoke(self, two_view, device, dtype):
        s = two_view(0, src_size=(6, 8), dtype=dtype, device=device)
        w, m = plane_sweep(
            s["src"], s["planes"], s["K_ref"], s["K_src"], s["src_T_ref"], ref_size=(5, 6)
        )
        assert w.shape == (1, 2, 3, 5, 6) and m.shape == (1, 3, 5, 6) and m.dtype == torch.bool
        assert w.dtype == dtype and w.device == m.device == s["src"].device
        assert w.is_contiguous()
        assert m.float().mean() > 0.5

    @pytest.mark.parametrize("B,C,D,size,src_size", [
        (1, 1, 1, (1, 1), (1, 1)), (2, 3, 4, (4, 5), (4, 5)), (1, 2, 3, (3, 7), (6, 2)), (3, 1, 2, (5, 1), (2, 3)),
    ])  # fmt: skip
    @pytest.mark.parametrize("chunk", [None, 1, 3])
    def test_cardinality(self, two_view, B, C, D, size, src_size, chunk, device):
        s = two_view(2, batch=B, size=size, src_size=src_size, num_planes=D, device=device)
        src = torch.randn(B, C, *src_size, dtype=F64, device=device)
        w, m = plane_sweep(
            src, s["planes"], s["K_ref"], s["K_src"], s["src_T_ref"], ref_size=size, chunk=chunk
        )
        assert w.shape == (B, C, D, *size) and m.shape == (B, D, *size)

    @pytest.mark.parametrize(
        "size,src_size", [((3, 4), (1, 5)), ((3, 4), (4, 1)), ((2, 3), (1, 1))]
    )
    @pytest.mark.parametrize("mode", ["bilinear", "nearest"])
    def test_one_pixel_wide_source_matches_reference(self, two_view, size, src_size, mode, device):
        """A 1-pixel-wide source only contains the sample x = 0 (bilinear) / x in [-0.5, 0.5) (nearest)."""
        s = two_view(5, size=size, src_size=src_size, num_planes=3)
        args = (s["src"], s["planes"], s["K_ref"], s["K_src"], s["src_T_ref"])
        _check(
            _cpu(plane_sweep(*_to(device, *args), ref_size=size, mode=mode)),
            R.plane_sweep(*args, ref_size=size, mode=mode),
        )

    def test_exception(self, two_view, device):
        s = two_view(0, device=device)
        src, p, K, Ks, T = s["src"], s["planes"], s["K_ref"], s["K_src"], s["src_T_ref"]
        for name, call in {
            "src": lambda: plane_sweep(src[0], p, K, Ks, T),
            "planes": lambda: plane_sweep(src, p[0], K, Ks, T),
            "K_ref": lambda: plane_sweep(src, p, K[0], Ks, T),
            "K_src": lambda: plane_sweep(src, p, K, Ks[:, :, :2], T),
            "src_T_ref": lambda: plane_sweep(src, p, K, Ks, torch.cat([T, T])),
            "ref_size": lambda: plane_sweep(src, p, K, Ks, T, ref_size=(0, 4)),
            "chunk": lambda: plane_sweep(src, p, K, Ks, T, chunk=0),
            "mode": lambda: plane_sweep(src, p, K, Ks, T, mode="bicubic"),
        }.items():
            with pytest.raises(ValueError, match=name):
                call()
        with pytest.raises(ValueError, match="src"):
            plane_sweep(src.long(), p, K, Ks, T)
        with pytest.raises(mvsgeom.ShapeError, match=r"planes"):
            plane_sweep(src, torch.cat([p, p]), K, Ks, T)

    @settings(max_examples=25)
    @given(
        rig=mt.camera_rigs(batch_size=2, different_sizes=True, max_side=7),
        D=st.integers(1, 3), C=st.integers(1, 2), mode=st.sampled_from(["bilinear", "nearest"]), data=st.data(),
    )  # fmt: skip
    def test_matches_reference(self, rig, D, C, mode, data, device):
        K_ref, K_src, T = rig.pair(1)
        src = data.draw(mt.images(2, C, rig.sizes[1]))
        planes = torch.cat(
            [torch.zeros(2, 1, dtype=F64), rig.planes(D, margin=1.5)], 1
        )  # d = 0 included
        chunk = data.draw(st.sampled_from([None, 1, 2]))
        args = (src, planes, K_ref, K_src, T)
        _check(
            _cpu(plane_sweep(*_to(device, *args), ref_size=rig.sizes[0], chunk=chunk, mode=mode)),
            R.plane_sweep(*args, ref_size=rig.sizes[0], mode=mode),
        )

    @settings(max_examples=10)
    @given(rig=mt.camera_rigs(different_sizes=True, max_side=6), data=st.data())
    def test_gradients_match_reference(self, rig, data):
        K_ref, K_src, T = rig.pair(1)
        leaves = camera_leaves(K_ref, K_src, T)
        leaves["src"] = data.draw(mt.images(1, 2, rig.sizes[1])).requires_grad_()
        leaves["planes"] = rig.planes(3).requires_grad_()
        g = []
        for fn in (plane_sweep, R.plane_sweep):
            w, _ = fn(leaves["src"], leaves["planes"], *cameras_from(leaves), ref_size=rig.sizes[0])
            g.append(grads_of(weighted_sum(w), leaves))
        for name in leaves:
            assert_close(g[0][name], g[1][name], 1e-8, name)

    def test_gradcheck(self, two_view, device):
        s = two_view(7, size=(3, 4), src_size=(4, 5), num_planes=2, device=device)
        src = s["src"].clone().requires_grad_()
        planes = s["planes"].clone().requires_grad_()
        Kr, Ks, T = (s[k].clone().requires_grad_() for k in ("K_ref", "K_src", "src_T_ref"))

        def f(src, planes, Kr, Ks, T):
            return plane_sweep(src, planes, Kr, Ks, T, ref_size=(3, 4), chunk=1)[0]

        assert torch.autograd.gradcheck(f, (src, planes, Kr, Ks, T))

    def test_chunk_is_exact_and_float32_close(self, two_view, device):
        s = two_view(4, size=(6, 7), src_size=(8, 9), num_planes=5, device=device)
        args = (s["src"], s["planes"], s["K_ref"], s["K_src"], s["src_T_ref"])
        full = plane_sweep(*args, ref_size=(6, 7))
        for chunk in (1, 2, 4, 5, 99):
            part = plane_sweep(*args, ref_size=(6, 7), chunk=chunk)
            assert torch.equal(full[0], part[0]) and torch.equal(full[1], part[1])
        w32, m32 = plane_sweep(*(a.float() for a in args), ref_size=(6, 7))
        assert w32.dtype == torch.float32
        both = m32 & full[1]
        assert (m32 != full[1]).float().mean() < 0.05
        assert_close(
            w32.double().permute(0, 2, 3, 4, 1)[both], full[0].permute(0, 2, 3, 4, 1)[both], 1e-4
        )

    @settings(max_examples=30)
    @given(
        rig=mt.near_identity_rigs(max_perturbation=0.0, batch_size=2),
        C=st.integers(1, 3),
        data=st.data(),
    )
    def test_identity_pose_same_K_returns_input_on_every_plane(self, rig, C, data, device):
        K_ref, K_src, T = _to(device, *rig.pair(1))
        src = data.draw(mt.images(2, C, rig.sizes[0])).to(device)
        planes = torch.cat([torch.zeros(2, 1, dtype=F64), rig.planes(3)], 1).to(device)
        for mode in ("bilinear", "nearest"):
            w, m = plane_sweep(src, planes, K_ref, K_src, T, mode=mode)
            assert m.all(), f"{mode}: {int((~m).sum())} identity samples masked (border rounding?)"
            assert_close(w, src[:, :, None].expand_as(w), 1e-12, mode)

    @settings(max_examples=15)
    @given(rig=mt.near_identity_rigs(max_perturbation=0.0), data=st.data())
    def test_identity_float32(self, rig, data, device):
        K_ref, K_src, T = (x.float().to(device) for x in rig.pair(1))
        src = data.draw(mt.images(1, 2, rig.sizes[0])).float().to(device)
        w, m = plane_sweep(src, rig.planes(3).float().to(device), K_ref, K_src, T)
        assert m[:, :, 1:-1, 1:-1].all()
        assert_close(
            w.permute(0, 2, 3, 4, 1)[m],
            src[:, :, None].expand_as(w).permute(0, 2, 3, 4, 1)[m],
            1e-5,
        )

    @settings(max_examples=30)
    @given(rig=mt.camera_rigs(batch_size=2, different_sizes=True, max_side=10), data=st.data())
    def test_plane_at_infinity_is_rotation_only_homography(self, rig, data):
        """d = 0 equals Kornia's warp_perspective with H = K_src R K_ref^-1 (translation ignored)."""
        K_ref, K_src, T = rig.pair(1)
        src = data.draw(mt.images(2, 2, rig.sizes[1]))
        w, m = plane_sweep(
            src, torch.zeros(2, 1, dtype=F64), K_ref, K_src, T, ref_size=rig.sizes[0]
        )
        Hmat = K_src @ T[:, :3, :3] @ torch.linalg.inv(K_ref)  # ref pixel -> src pixel
        kw = warp_perspective(src, torch.linalg.inv(Hmat), rig.sizes[0], align_corners=True)
        mm = m[:, 0, None].expand_as(kw)
        assert_close(w[:, :, 0][mm], kw[mm], 1e-9, "vs kornia.warp_perspective")
        # and the translation is irrelevant at d = 0
        T2 = T.clone()
        T2[:, :3, 3] *= 7.0
        w2, m2 = plane_sweep(
            src, torch.zeros(2, 1, dtype=F64), K_ref, K_src, T2, ref_size=rig.sizes[0]
        )
        assert torch.equal(m, m2)
        assert_close(w2, w, 1e-9)

    @settings(max_examples=20)
    @given(rig=mt.degenerate_rigs("pure_rotation"), data=st.data())
    def test_pure_rotation_same_warp_on_every_plane(self, rig, data, device):
        K_ref, K_src, T = _to(device, *rig.pair(1))
        src = data.draw(mt.images(1, 2, rig.sizes[1])).to(device)
        w, m = plane_sweep(src, rig.planes(4).to(device), K_ref, K_src, T)
        assert (m == m[:, :1]).all()
        assert_close(w, w[:, :, :1].expand_as(w), 1e-9)

    @settings(max_examples=20)
    @given(rig=mt.camera_rigs(different_sizes=True, max_side=8), data=st.data())
    def test_nearest_reads_source_pixels(self, rig, data):
        K_ref, K_src, T = rig.pair(1)
        src = data.draw(mt.images(1, 1, rig.sizes[1]))
        w, m = plane_sweep(
            src, rig.planes(3), K_ref, K_src, T, ref_size=rig.sizes[0], mode="nearest"
        )
        values = set(src.flatten().tolist()) | {0.0}
        assert set(w.flatten().tolist()) <= values

    def test_negative_and_nonfinite_planes_masked(self, two_view, device, dtype):
        s = two_view(0, num_planes=1, dtype=dtype, device=device)
        planes = torch.tensor(
            [[0.3, -0.2, float("nan"), float("inf")]],
            dtype=dtype,
            device=device,
            requires_grad=True,
        )
        src = s["src"].clone().requires_grad_()
        w, m = plane_sweep(src, planes, s["K_ref"], s["K_src"], s["src_T_ref"])
        assert m[:, 0].any() and not m[:, 1:].any()
        assert (w[:, :, 1:] == 0).all()
        w.sum().backward()
        assert torch.isfinite(planes.grad).all() and torch.isfinite(src.grad).all()
        assert (planes.grad[:, 1:] == 0).all()


@pytest.mark.slow
@settings(max_examples=60)
@given(
    rig=mt.camera_rigs(batch_size=2, different_sizes=True, min_side=8, max_side=14), data=st.data()
)
def test_slow_larger_rigs_match_reference(rig, data):
    K_ref, K_src, T = rig.pair(1)
    src = data.draw(mt.images(2, 3, rig.sizes[1]))
    planes = torch.cat([torch.zeros(2, 1, dtype=F64), rig.planes(5, margin=1.5)], 1)
    for mode in ("bilinear", "nearest"):
        _check(
            plane_sweep(src, planes, K_ref, K_src, T, ref_size=rig.sizes[0], chunk=2, mode=mode),
            R.plane_sweep(src, planes, K_ref, K_src, T, ref_size=rig.sizes[0], mode=mode),
        )


@pytest.mark.dtypes(torch.float16, torch.bfloat16)
def test_half_precision_features(two_view, device, dtype):
    """Half / bfloat16 features with float32 geometry: same dtype out, close to float32."""
    s = two_view(4, size=(6, 7), src_size=(8, 9), num_planes=4, device=device)
    geo = [s[k].float() for k in ("planes", "K_ref", "K_src", "src_T_ref")]
    w32, m32 = plane_sweep(s["src"].float(), *geo, ref_size=(6, 7))
    w, m = plane_sweep(s["src"].to(dtype), *geo, ref_size=(6, 7))
    assert w.dtype == dtype and torch.equal(m, m32)
    assert (w.float() - w32).abs().max() < 0.05
