"""ATVSNet: shapes for any V, order invariance, V = 2 as the two-view network, gradients,
ablation variants, streaming over pairs, stage-2 freezing. Tiny config, small sizes."""

from __future__ import annotations

import dataclasses
import math
import re
import weakref
from pathlib import Path

import pytest
import torch

import mvsgeom
from atvsnet.nn.config import ATVSNetConfig
from atvsnet.nn.freeze import aggregation_parameters, freeze_two_view, unfreeze
from atvsnet.nn.loss import atvsnet_loss
from atvsnet.nn.model import ATVSNet
from atvsnet.nn.refinement import Refinement
from atvsnet.nn.regularization import CostRegularization

TINY = ATVSNetConfig.tiny()


def make_inputs(
    V: int, *, B: int = 1, H: int = 64, W: int = 96, D: int = 32, seed: int = 0, dtype=torch.float32
) -> dict:
    """Random images, V cameras around a reference at the origin (small baselines and
    rotations, different focal lengths), and D planes over disparities 0.15 .. 0.6."""
    g = torch.Generator().manual_seed(seed)
    images = torch.rand(B, V, 3, H, W, generator=g, dtype=dtype)
    f = W * (0.8 + 0.1 * torch.rand(B, V, generator=g, dtype=dtype))
    K = torch.zeros(B, V, 3, 3, dtype=dtype)
    K[..., 0, 0], K[..., 1, 1] = f, f
    K[..., 0, 2], K[..., 1, 2], K[..., 2, 2] = (W - 1) / 2, (H - 1) / 2, 1
    angle = 0.05 * (torch.rand(B, V, generator=g, dtype=dtype) - 0.5)
    angle[:, 0] = 0
    cam_T_world = torch.eye(4, dtype=dtype).repeat(B, V, 1, 1)
    cam_T_world[..., 0, 0], cam_T_world[..., 0, 2] = torch.cos(angle), torch.sin(angle)
    cam_T_world[..., 2, 0], cam_T_world[..., 2, 2] = -torch.sin(angle), torch.cos(angle)
    cam_T_world[..., :3, 3] = 0.3 * (torch.rand(B, V, 3, generator=g, dtype=dtype) - 0.5)
    cam_T_world[:, 0, :3, 3] = 0
    planes = mvsgeom.disparity_planes(0.15, 0.45 / (D - 1), D).to(dtype).expand(B, D).contiguous()
    return dict(images=images, K=K, cam_T_world=cam_T_world, planes=planes)


def permute_sources(inputs: dict, order: list[int]) -> dict:
    """Reorder the source views (view 0 stays the reference)."""
    idx = [0] + order
    return {k: (v[:, idx] if k != "planes" else v) for k, v in inputs.items()}


def build(config: ATVSNetConfig = TINY, *, seed: int = 0, dtype=torch.float32) -> ATVSNet:
    torch.manual_seed(seed)
    return ATVSNet(config).to(dtype)


# -- config -------------------------------------------------------------------------------------


def test_paper_config_sizes():
    cfg = ATVSNetConfig.paper()
    assert (
        cfg.feature_channels,
        cfg.low_level_channels,
        cfg.crm_channels,
        cfg.refine_channels,
    ) == (32, 16, 8, 8)
    assert (
        cfg.num_planes == 128
        and cfg.aggregation == "aam"
        and cfg.aggregation_points == ("aam1", "aam2")
    )
    assert cfg.refine and cfg.refine_inputs == ("V_p", "e_p", "V_g", "e_g", "H")
    assert cfg == ATVSNetConfig()


@pytest.mark.parametrize(
    "change, message",
    [
        (dict(norm="layer"), "norm must be one of"),
        (dict(aggregation="max"), "aggregation must be one of"),
        (dict(aggregation_points=("aam3",)), "aggregation_points must be drawn from"),
        (dict(aggregation_points="aam1"), "must be a tuple"),
        (dict(refine_inputs=("V_p", "V_p")), "duplicates"),
        (dict(refine_inputs=("V_x",)), "refine_inputs must be drawn from"),
        (dict(num_planes=100), "multiple of 8"),
        (dict(crm_channels=0), "crm_channels must be a positive int"),
        (dict(fem_units=(1, 2, 3)), "fem_units"),
        (dict(sample_at="pixel"), "sample_at must be one of"),
        (dict(hull_invalid="drop"), "hull_invalid must be one of"),
        (dict(hull_temperature=0.0), "hull_temperature"),
    ],
)
def test_config_validation(change, message):
    with pytest.raises(ValueError, match=message):
        dataclasses.replace(TINY, **change)


def test_config_is_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        TINY.norm = "group"


# -- shapes, values, any V ----------------------------------------------------------------------


@pytest.mark.parametrize("V", [2, 3, 4, 5])
def test_shapes_for_any_number_of_views(V):
    inputs = make_inputs(V, B=2 if V == 3 else 1, seed=V)
    model = build()
    out = model(**inputs, intermediates=True)
    B, H, W, D = inputs["images"].shape[0], 64, 96, 32
    for name in ("disparity", "depth", "confidence", "initial_disparity"):
        x = getattr(out, name)
        assert x.shape == (B, 1, H, W), name
        assert torch.isfinite(x).all(), name
    assert len(out.stack_disparities) == 3
    assert all(s.shape == (B, V - 1, 1, H, W) for s in out.stack_disparities)
    assert out.logits.shape == (B, D, H // 4, W // 4)
    lo, hi = inputs["planes"].min(), inputs["planes"].max()
    for d in (out.disparity, out.initial_disparity, *out.stack_disparities):
        assert ((d >= lo - 1e-5) & (d <= hi + 1e-5)).all()  # an expectation over the planes
    torch.testing.assert_close(out.depth, 1 / out.disparity)
    assert ((out.confidence >= 0) & (out.confidence <= 1 + 1e-6)).all()


def test_intermediates_follow_training_mode():
    inputs, model = make_inputs(2, H=32, W=64, D=16), build()
    assert len(model.train()(**inputs).stack_disparities) == 3
    assert model.eval()(**inputs).stack_disparities == ()


def test_float64_and_no_fixed_dtype():
    inputs, model = (
        make_inputs(3, H=32, W=64, D=16, dtype=torch.float64),
        build(dtype=torch.float64),
    )
    out = model(**inputs)
    assert out.disparity.dtype == out.depth.dtype == out.confidence.dtype == torch.float64


def test_input_errors():
    inputs, model = make_inputs(2, H=32, W=64, D=16), build()
    with pytest.raises(mvsgeom.ShapeError, match="V >= 2"):
        model(**{**inputs, "images": inputs["images"][:, :1]})
    with pytest.raises(mvsgeom.ShapeError, match="divisible by 32"):
        model(**{**inputs, "images": inputs["images"][..., :48]})
    with pytest.raises(mvsgeom.ShapeError, match="K: expected"):
        model(**{**inputs, "K": inputs["K"][:, :1]})
    with pytest.raises(mvsgeom.ShapeError, match="planes: expected"):
        model(**{**inputs, "planes": inputs["planes"][:, :12]})


# -- order invariance, two views ----------------------------------------------------------------


def test_output_does_not_depend_on_source_order():
    inputs = make_inputs(4, H=32, W=64, D=16, seed=7, dtype=torch.float64)
    model = build(dtype=torch.float64)
    out = model(**inputs, intermediates=True)
    for order in ([3, 1, 2], [2, 3, 1]):
        other = model(**permute_sources(inputs, order), intermediates=True)
        for name in ("disparity", "confidence", "initial_disparity", "logits"):
            torch.testing.assert_close(
                getattr(other, name), getattr(out, name), rtol=1e-10, atol=1e-10
            )
        for a, b in zip(other.stack_disparities, out.stack_disparities):
            torch.testing.assert_close(a, b[:, [o - 1 for o in order]], rtol=1e-10, atol=1e-10)


def test_order_invariance_in_float32():
    inputs, model = make_inputs(3, H=32, W=64, D=16, seed=3), build()
    a, b = model(**inputs), model(**permute_sources(inputs, [2, 1]))
    torch.testing.assert_close(a.disparity, b.disparity, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("kind", ["attsets", "mean"])
def test_two_views_make_every_aggregation_the_identity(kind):
    """With V = 2, AAM, AttSets and mean pooling give the same network (the two-view one)."""
    inputs = make_inputs(2, H=32, W=64, D=16, seed=1)
    aam = build()
    other = ATVSNet(dataclasses.replace(TINY, aggregation=kind))
    missing, unexpected = other.load_state_dict(aam.state_dict(), strict=False)
    assert not missing and all(k.startswith(("aam1.", "aam2.")) for k in unexpected)
    a, b = aam(**inputs, intermediates=True), other(**inputs, intermediates=True)
    assert torch.equal(a.disparity, b.disparity) and torch.equal(
        a.initial_disparity, b.initial_disparity
    )
    torch.testing.assert_close(
        a.initial_disparity, a.stack_disparities[2][:, 0]
    )  # d~_ref is stack 3's


# -- gradients ----------------------------------------------------------------------------------


def _gt(inputs: dict, seed: int = 0) -> torch.Tensor:
    B, _, _, H, W = inputs["images"].shape
    g = torch.Generator().manual_seed(seed)
    gt = 0.2 + 0.3 * torch.rand(B, 1, H, W, generator=g, dtype=inputs["images"].dtype)
    gt[..., : H // 4, :] = 0  # some invalid ground truth
    return gt


def _grads(model: ATVSNet, inputs: dict) -> dict:
    model.zero_grad(set_to_none=True)
    out = model.train()(**inputs)
    atvsnet_loss(out, _gt(inputs)).backward()
    return {name: p.grad for name, p in model.named_parameters()}


def test_every_parameter_gets_a_finite_gradient_with_three_views():
    grads = _grads(build(), make_inputs(3, seed=2))
    missing = [n for n, g in grads.items() if g is None]
    assert not missing, missing
    bad = [n for n, g in grads.items() if not torch.isfinite(g).all()]
    assert not bad, bad
    zero = [n for n, g in grads.items() if g.abs().sum() == 0]
    assert not zero, zero


def test_with_two_views_only_the_aggregation_modules_are_unused():
    grads = _grads(build(), make_inputs(2, seed=2))
    unused = sorted(n for n, g in grads.items() if g is None)
    assert unused == [
        "aam1.w_others.weight",
        "aam1.w_self.weight",
        "aam2.w_others.weight",
        "aam2.w_self.weight",
    ]
    assert all(torch.isfinite(g).all() for g in grads.values() if g is not None)


def test_paper_config_trains_with_three_views():
    """The full-width network at a small size: every parameter gets a finite, non-zero gradient."""
    grads = _grads(build(ATVSNetConfig.paper()), make_inputs(3, H=64, W=96, D=16, seed=8))
    bad = [
        n
        for n, g in grads.items()
        if g is None or not torch.isfinite(g).all() or g.abs().sum() == 0
    ]
    assert not bad, bad


# -- ablation variants (paper Tables 3 and 4) and other config switches -------------------------

VARIANTS = {
    **TINY.ablations(),
    "aam1 only": dataclasses.replace(TINY, aggregation_points=("aam1",)),
    "no aggregation point": dataclasses.replace(TINY, aggregation_points=()),
    "no refinement, aam2 only": dataclasses.replace(
        TINY, refine=False, aggregation_points=("aam2",)
    ),
    "refine with H only": dataclasses.replace(TINY, refine_inputs=("H",)),
    "refine with logits only": dataclasses.replace(TINY, refine_inputs=()),
    "V_p and e_g": dataclasses.replace(TINY, refine_inputs=("V_p", "e_g")),
    "instance norm": dataclasses.replace(TINY, norm="instance"),
    "group norm": dataclasses.replace(TINY, norm="group"),
    "release geometry": dataclasses.replace(TINY, sample_at="plane", hull_invalid="carve"),
    "soft hull": dataclasses.replace(TINY, hull_temperature=0.01),
    "plane chunks": dataclasses.replace(TINY, sweep_chunk=5),
}


def _expected_unused(cfg: ATVSNetConfig) -> set[str]:
    """Modules that get no gradient at V = 3 by design."""
    if not cfg.refine and "aam1" in cfg.aggregation_points:
        return {"aam2"}  # AAM2 then sees the single AAM1 volume: the identity
    return set()


@pytest.mark.parametrize("name", list(VARIANTS))
def test_variant_builds_runs_and_trains(name):
    cfg = VARIANTS[name]
    inputs = make_inputs(3, H=32, W=64, D=16, seed=4)
    grads = _grads(build(cfg), inputs)
    unused = {n.split(".")[0] for n, g in grads.items() if g is None}
    assert unused == _expected_unused(cfg), name
    assert all(torch.isfinite(g).all() for g in grads.values() if g is not None)


def test_ablations_are_one_change_away():
    base = ATVSNetConfig.paper()
    for name, cfg in base.ablations().items():
        changed = {
            f.name for f in dataclasses.fields(cfg) if getattr(cfg, f.name) != getattr(base, f.name)
        }
        assert len(changed) <= 2, (name, changed)  # Table 4 moves kind and location together


def test_sweep_chunk_changes_nothing():
    inputs = make_inputs(3, H=32, W=64, D=16, seed=5)
    a = build()(**inputs).disparity
    b = build(dataclasses.replace(TINY, sweep_chunk=3))(**inputs).disparity
    torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)


def test_no_refinement_means_final_is_initial():
    out = build(dataclasses.replace(TINY, refine=False))(**make_inputs(3, H=32, W=64, D=16))
    torch.testing.assert_close(out.disparity, out.initial_disparity)


@pytest.mark.parametrize(
    "inputs, stems",
    [
        (
            ("V_p", "e_p", "V_g", "e_g", "H"),
            {"photometric": 12, "geometric": 4, "logits": 1, "hull": 1},
        ),
        (("V_p", "e_p"), {"photometric": 12, "logits": 1}),
        (("e_p", "V_g"), {"photometric": 8, "geometric": 3, "logits": 1}),
        (("e_g", "H"), {"geometric": 2, "logits": 1, "hull": 1}),
        ((), {"logits": 1}),
    ],
)
def test_refinement_stems_follow_refine_inputs(inputs, stems):
    ref = Refinement(dataclasses.replace(TINY, refine_inputs=inputs))
    assert {k: s[0].in_channels for k, s in ref.stems.items()} == stems
    assert ref.unet.enc1[0].in_channels == len(stems) * TINY.refine_channels


def test_refinement_rejects_inputs_it_was_not_built_for():
    ref = Refinement(dataclasses.replace(TINY, refine_inputs=("V_p",)))
    volume, logits = torch.zeros(1, 4, 8, 8, 8), torch.zeros(1, 8, 8, 8)
    with pytest.raises(ValueError, match="needs the 'photometric'"):
        ref(volume, logits)
    with pytest.raises(ValueError, match="without the 'hull'"):
        ref(volume, logits, photometric=torch.zeros(1, 8, 8, 8, 8), hull=torch.zeros(1, 1, 8, 8, 8))


# -- streaming and geometry-freedom -------------------------------------------------------------


def test_inference_streams_over_pairs(monkeypatch):
    """At most one pair's concatenation volume is alive when the CRM starts on the next one
    (the one it reads: mvsgeom's volume, or its channels-last copy, which replaces it)."""
    alive: list[weakref.ref] = []
    concat, crm_forward = mvsgeom.concat_volume, CostRegularization.forward

    def counting_concat(*args, **kwargs):
        cost = concat(*args, **kwargs)
        alive.append(weakref.ref(cost))
        return cost

    def checking_forward(self, cost, **kwargs):
        living = [r for r in alive if r() is not None]
        assert len(living) <= 1 and all(r() is cost for r in living), (
            f"{len(living)} cost volumes alive"
        )
        alive.append(weakref.ref(cost))
        return crm_forward(self, cost, **kwargs)

    monkeypatch.setattr(mvsgeom, "concat_volume", counting_concat)
    monkeypatch.setattr(CostRegularization, "forward", checking_forward)
    with torch.inference_mode():
        build().eval()(**make_inputs(4, H=32, W=64, D=16))
    assert len(alive) == 12  # 3 pairs, both directions: mvsgeom's volume and what the CRM read


def test_atvsnet_does_no_geometry_itself():
    root = Path(__file__).resolve().parents[1] / "atvsnet"
    pattern = re.compile(r"grid_sample|linalg\.inv|homograph")
    hits = [
        f"{p.name}:{i}"
        for p in root.glob("*.py")
        for i, line in enumerate(p.read_text().splitlines(), 1)
        if pattern.search(line)
    ]
    assert not hits, hits


# -- stage-2 freezing ---------------------------------------------------------------------------


def test_stage2_trains_only_the_aggregation_modules():
    model, inputs = build(), make_inputs(3, H=32, W=64, D=16, seed=6)
    trainable = freeze_two_view(model)
    assert {id(p) for p in trainable} == {id(p) for p in aggregation_parameters(model)}
    assert len(trainable) == 4
    out = model.train()(**inputs)
    atvsnet_loss(out, _gt(inputs), intermediate=False).backward()
    for name, p in model.named_parameters():
        if name.startswith(("aam1.", "aam2.")):
            assert p.grad is not None and torch.isfinite(p.grad).all() and p.grad.abs().sum() > 0, (
                name
            )
        else:
            assert p.grad is None, name
    unfreeze(model)
    assert all(p.requires_grad for p in model.parameters())


def test_depth_is_a_safe_inverse():
    from mvsgeom import depth_to_disparity  # what the model's depth is

    d = torch.tensor([0.5, 0.0, -1.0, 1e-30]).requires_grad_()
    depth = depth_to_disparity(d)[0]
    depth.sum().backward()
    assert depth[:3].tolist() == [2.0, 0.0, 0.0] and math.isfinite(depth[3].item())
    assert torch.isfinite(d.grad).all()


# -- memory format -------------------------------------------------------------------------------


def test_channels_last_is_the_default_and_matches_contiguous_to_rounding():
    """The 3-D networks run channels_last_3d (weights set once, volumes converted as they are
    built) and give the contiguous layout's outputs and gradients to float32 rounding."""
    inputs = make_inputs(3, H=32, W=64, D=16, seed=5)
    cl = build(seed=1)
    plain = build(seed=1).set_volume_format(torch.contiguous_format)
    w = next(m.weight for m in cl.modules() if isinstance(m, torch.nn.Conv3d))
    assert w.is_contiguous(memory_format=torch.channels_last_3d) and not w.is_contiguous()
    assert all(m.weight.is_contiguous() for m in plain.modules() if isinstance(m, torch.nn.Conv3d))
    a, b = cl.train()(**inputs), plain.train()(**inputs)
    for name in ("disparity", "confidence", "initial_disparity", "logits"):
        torch.testing.assert_close(getattr(a, name), getattr(b, name), rtol=1e-4, atol=1e-5)
    atvsnet_loss(
        a, inputs["planes"][:, :1, None, None].expand(1, 1, 32, 64), intermediate=True
    ).backward()
    atvsnet_loss(
        b, inputs["planes"][:, :1, None, None].expand(1, 1, 32, 64), intermediate=True
    ).backward()
    for (n, p), q in zip(cl.named_parameters(), plain.parameters()):
        torch.testing.assert_close(p.grad, q.grad, rtol=1e-3, atol=1e-5, msg=n)


def test_volume_format_rejects_others():
    with pytest.raises(ValueError, match="memory_format"):
        build().set_volume_format(torch.channels_last)


def test_2d_features_run_nchw_whatever_the_image_strides():
    """Scenes store images channels-last; the 2-D feature networks must still see NCHW tensors.
    oneDNN's channels-last backward of a strided 1x1 convolution with 3 or 4 input channels
    (the low-level unit's and the tiny FEM's projections) corrupts memory on AVX2-only CPUs with
    torch 2.13's CPU build, so a channels-last input there crashed training on such machines."""
    model = build(seed=2)
    inputs = make_inputs(2, H=32, W=64, D=8, seed=3)
    images = inputs["images"]
    inputs["images"] = (
        images.permute(0, 1, 3, 4, 2).contiguous().permute(0, 1, 4, 2, 3)
    )  # same values, NHWC strides
    assert not inputs["images"].is_contiguous()
    seen = []
    hooks = [
        m.register_forward_pre_hook(lambda m, args: seen.append(args[0].is_contiguous()))
        for m in model.modules()
        if isinstance(m, torch.nn.Conv2d)
    ]
    out = model.train()(**inputs)
    for h in hooks:
        h.remove()
    assert seen and all(seen)
    out.disparity.mean().backward()  # the path that crashed
    reference = build(seed=2).train()(**{**inputs, "images": images})
    torch.testing.assert_close(out.disparity, reference.disparity)
