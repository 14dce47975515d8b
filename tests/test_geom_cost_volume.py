"""geometric_cost_volume (Eq. 2 and 4), both sample_at variants, against the reference and scenes."""

from __future__ import annotations

import pytest
import reference as R
import torch
from conftest import assert_close, camera_leaves, cameras_from, grads_of, weighted_sum
from hypothesis import assume, given, settings
from hypothesis import strategies as st

import mvsgeom.testing as mt
from mvsgeom import geometric_cost_volume

F64 = torch.float64
SAMPLE_AT = ["estimate", "plane"]
MODES = ["nearest", "bilinear"]


def _maps(rig, data, holes=True):
    lo, hi = rig.planes(2, margin=1.3).unbind(1)
    lo, hi = lo[:, None, None, None], hi[:, None, None, None]
    B = rig.batch_size
    maps = []
    for v in (0, 1):
        m = lo + (hi - lo) * data.draw(mt.images(B, 1, rig.sizes[v], lo=0.0, hi=1.0))
        maps.append(data.draw(mt.holes(m, max_fraction=0.3)) if holes else m)
    return maps


class TestGeometricCostVolume:
    def test_smoke(self, two_view, device, dtype):
        s = two_view(0, src_size=(6, 4), dtype=dtype, device=device)
        vol, m = geometric_cost_volume(
            s["disparity_ref"],
            s["disparity_src"],
            s["planes"],
            s["K_ref"],
            s["K_src"],
            s["src_T_ref"],
        )
        assert vol.shape == (1, 2, 3, 5, 6) and m.shape == (1, 2, 3, 5, 6) and m.dtype == torch.bool
        assert vol.dtype == dtype and vol.device == m.device == s["planes"].device
        assert m[:, 0].all()

    @pytest.mark.parametrize(
        "B,D,size,src_size",
        [(1, 1, (1, 1), (1, 1)), (2, 3, (4, 5), (3, 6)), (1, 4, (2, 7), (2, 7))],
    )
    @pytest.mark.parametrize("sample_at", SAMPLE_AT)
    @pytest.mark.parametrize("mode", MODES)
    def test_cardinality(self, two_view, B, D, size, src_size, sample_at, mode, device):
        s = two_view(3, batch=B, size=size, src_size=src_size, num_planes=D, device=device)
        vol, m = geometric_cost_volume(
            s["disparity_ref"],
            s["disparity_src"],
            s["planes"],
            s["K_ref"],
            s["K_src"],
            s["src_T_ref"],
            sample_at=sample_at,
            mode=mode,
        )
        assert vol.shape == (B, 2, D, *size) and m.shape == (B, 2, D, *size)

    def test_exception(self, two_view, device):
        s = two_view(0, device=device)
        dr, ds, p, K, Ks, T = (
            s[k]
            for k in ("disparity_ref", "disparity_src", "planes", "K_ref", "K_src", "src_T_ref")
        )
        for name, call in {
            "disparity_ref": lambda: geometric_cost_volume(dr[0], ds, p, K, Ks, T),
            "disparity_src": lambda: geometric_cost_volume(dr, ds.expand(1, 3, 5, 6), p, K, Ks, T),
            "planes": lambda: geometric_cost_volume(dr, ds, p[:, :, None], K, Ks, T),
            "K_ref": lambda: geometric_cost_volume(dr, ds, p, K[:, :2], Ks, T),
            "src_T_ref": lambda: geometric_cost_volume(dr, ds, p, K, Ks, T[0]),
            "sample_at": lambda: geometric_cost_volume(dr, ds, p, K, Ks, T, sample_at="ray"),
            "mode": lambda: geometric_cost_volume(dr, ds, p, K, Ks, T, mode="cubic"),
        }.items():
            with pytest.raises(ValueError, match=name):
                call()
        with pytest.raises(ValueError):
            geometric_cost_volume(dr, ds, torch.cat([p, p]), K, Ks, T)

    @settings(max_examples=25)
    @given(
        rig=mt.camera_rigs(batch_size=2, different_sizes=True, max_side=6),
        sample_at=st.sampled_from(SAMPLE_AT), mode=st.sampled_from(MODES), D=st.integers(1, 3), data=st.data(),
    )  # fmt: skip
    def test_matches_reference(self, rig, sample_at, mode, D, data, device):
        K_ref, K_src, T = rig.pair(1)
        d_ref, d_src = _maps(rig, data)
        planes = rig.planes(D, margin=1.3)
        args = (d_ref, d_src, planes, K_ref, K_src, T)
        vol, m = geometric_cost_volume(
            *(x.to(device) for x in args), sample_at=sample_at, mode=mode
        )
        vol, m = vol.cpu(), m.cpu()
        vr, mr = R.geometric_cost_volume(*args, sample_at=sample_at, mode=mode)
        assert torch.equal(m, mr), f"masks differ at {(m != mr).nonzero()[:5].tolist()}"
        assert_close(vol, vr)
        assert (vol[~m] == 0).all()

    @settings(max_examples=10)
    @given(
        rig=mt.camera_rigs(different_sizes=True, max_side=5),
        sample_at=st.sampled_from(SAMPLE_AT),
        mode=st.sampled_from(MODES),
        data=st.data(),
    )
    def test_gradients_match_reference(self, rig, sample_at, mode, data):
        K_ref, K_src, T = rig.pair(1)
        leaves = camera_leaves(K_ref, K_src, T)
        d_ref, d_src = _maps(rig, data, holes=False)
        leaves.update(
            d_ref=d_ref.requires_grad_(),
            d_src=d_src.requires_grad_(),
            planes=rig.planes(3).requires_grad_(),
        )
        g = []
        for fn in (geometric_cost_volume, R.geometric_cost_volume):
            vol, _ = fn(
                leaves["d_ref"],
                leaves["d_src"],
                leaves["planes"],
                *cameras_from(leaves),
                sample_at=sample_at,
                mode=mode,
            )
            g.append(grads_of(weighted_sum(vol), leaves))
        for name in leaves:
            assert_close(g[0][name], g[1][name], 1e-8, name)

    @pytest.mark.parametrize("sample_at", SAMPLE_AT)
    @pytest.mark.parametrize("mode", MODES)
    def test_gradcheck(self, two_view, sample_at, mode, device):
        s = two_view(21, size=(3, 4), src_size=(4, 4), num_planes=2, device=device)
        # keep |d - d_i| away from its kink at 0
        s["planes"] = torch.tensor([[0.05, 0.9]], dtype=F64, device=device)
        args = [
            s[k].clone().requires_grad_()
            for k in ("disparity_ref", "disparity_src", "planes", "K_ref", "K_src", "src_T_ref")
        ]
        assert torch.autograd.gradcheck(
            lambda *a: geometric_cost_volume(*a, sample_at=sample_at, mode=mode)[0], args
        )

    @settings(max_examples=30)
    @given(
        scene=mt.planar_scenes(mt.camera_rigs(batch_size=2, different_sizes=True, max_side=9), fronto_parallel=True),
        sample_at=st.sampled_from(SAMPLE_AT), mode=st.sampled_from(MODES), k=st.integers(0, 4),
    )  # fmt: skip
    def test_source_cost_is_minimal_at_the_true_plane(self, scene, sample_at, mode, k):
        """Fronto-parallel plane at reference disparity c and planes c + (i - k) delta: V_g^src
        is 0 at plane k and positive elsewhere, wherever it is valid."""
        K_ref, K_src, T = scene.rig.pair(1)
        c = scene.disparity[0][:, 0, 0, 0]
        planes = c[:, None] * (1 + 0.15 * (torch.arange(5, dtype=F64) - k))
        vol, m = geometric_cost_volume(
            scene.disparity[0],
            scene.disparity[1],
            planes,
            K_ref,
            K_src,
            T,
            sample_at=sample_at,
            mode=mode,
        )
        v, ok = vol[:, 1], m[:, 1]
        assume(ok[:, k].any())  # a tiny drawn rig may see none of the plane
        assert (v[:, k][ok[:, k]] < 1e-12).all()
        others = torch.ones(5, dtype=torch.bool)
        others[k] = False
        assert (v[:, others][ok[:, others]] > 1e-3 * c.min()).all()
        assert_close(
            vol[:, 0],
            (c[:, None, None, None] - planes[:, :, None, None]).abs().expand_as(vol[:, 0]),
            1e-12,
        )

    @settings(max_examples=25)
    @given(scene=mt.planar_scenes(mt.camera_rigs(batch_size=2, max_side=9)))
    def test_estimate_variant_argmin_follows_the_estimate_on_slanted_planes(self, scene):
        """On an exact slanted plane, argmin_i V_g^src (sample_at="estimate", bilinear) is the
        plane nearest to d_ref(u), except where d_ref(u) is nearly halfway between two planes."""
        K_ref, K_src, T = scene.rig.pair(1)
        d_ref = scene.disparity[0]
        planes = scene.rig.planes(6)
        vol, m = geometric_cost_volume(
            d_ref, scene.disparity[1], planes, K_ref, K_src, T, mode="bilinear"
        )
        ok = m[:, 1].all(1)  # (B, H, W)
        dist = (d_ref - planes[:, :, None, None]).abs()  # (B, D, H, W)
        two = dist.topk(2, dim=1, largest=False).values
        clear = ok & ((two[:, 1] - two[:, 0]) > 1e-2 * (planes[:, 1] - planes[:, 0])[:, None, None])
        assert torch.equal(vol[:, 1].argmin(1)[clear], dist.argmin(1)[clear])
