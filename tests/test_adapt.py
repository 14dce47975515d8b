"""Test-time adaptation (atvsnet.pipelines.adapt) and its command line (atvsnet adapt, predict --adapt)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from mvsgeom import self_supervised_loss

from atvsnet.pipelines.adapt import adapt_scene, adaptable_parameters
from atvsnet.pipelines.checkpoint import FORMAT, config_to_dict, load_model, save_atomic
from atvsnet.cli import main
from atvsnet.nn.config import ATVSNetConfig
from atvsnet.pipelines.data import collate
from mvsgeom.io import read_pfm
from mvsgeom.synthetic import synthetic_scene
from atvsnet.nn.model import ATVSNet


# the property tests below adapt without gradient checkpointing: the same losses and weights to
# rounding (test_gradient_checkpointing_changes_nothing_but_memory), in 1/2 to 2/3 of the time
NO_RECOMPUTE = dict(gradient_checkpointing=False)


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return ATVSNet(ATVSNetConfig.tiny()).eval()


@pytest.fixture(scope="module")
def scene():
    return synthetic_scene(5, views=3, height=32, width=64, natural_textures=0, num_objects=(1, 2))


def _loss_of(model, scene, D=8):
    """The self-supervised loss of ``model`` on (reference 0, sources 1, 2): one fixed sample."""
    orders = [[0, 1, 2], [1, 0, 2], [2, 0, 1]]
    batch = collate([scene.select(o) for o in orders], D)
    with torch.no_grad():
        out = model(batch.images, batch.K, batch.cam_T_world, batch.planes, intermediates=False)
    return float(
        self_supervised_loss(
            scene.images[None], out.disparity[None], scene.K[None], scene.cam_T_world[None]
        ).total
    )


def _params(m):
    return {k: v.detach().clone() for k, v in m.named_parameters()}


@pytest.mark.parametrize("trainable", ["all", "heads"])
def test_only_the_chosen_parameters_move_and_the_input_model_stays(model, scene, trainable):
    before = _params(model)
    r = adapt_scene(
        model, scene, steps=2, num_planes=8, trainable=trainable, lr=1e-2, progress=False
    )
    chosen = {
        n
        for n, p in r.model.named_parameters()
        if any(p is q for q in adaptable_parameters(r.model, trainable))
    }
    after = _params(r.model)
    assert all(
        torch.equal(before[k], v) for k, v in _params(model).items()
    )  # the input is untouched
    moved = {k for k in before if not torch.equal(before[k], after[k])}
    assert moved and moved <= chosen
    if trainable == "heads":
        assert all("head" in k for k in chosen) and len(chosen) == 4
    assert not r.model.training and all(p.requires_grad for p in r.model.parameters())


@pytest.mark.parametrize("norm", ["batch", "instance", "group"])
def test_norm_selects_the_affine_norm_parameters_or_says_there_are_none(norm):
    m = ATVSNet(dataclasses.replace(ATVSNetConfig.tiny(), norm=norm))
    kinds = (torch.nn.modules.batchnorm._NormBase, torch.nn.GroupNorm)
    want = {
        id(p)
        for mod in m.modules()
        if isinstance(mod, kinds)
        for p in mod.parameters(recurse=False)
    }
    if want:
        assert {id(p) for p in adaptable_parameters(m, "norm")} == want
    else:
        with pytest.raises(ValueError, match="trainable='norm'"):
            adaptable_parameters(m, "norm")


def test_adaptation_lowers_the_self_supervised_loss(model, scene):
    start = _loss_of(model, scene)
    r = adapt_scene(model, scene, steps=12, num_planes=8, lr=3e-3, progress=False, **NO_RECOMPUTE)
    end = _loss_of(r.model, scene)
    assert end < start, (start, end)
    assert [h["reference"] for h in r.history[:4]] == [
        0,
        1,
        2,
        0,
    ]  # every view in turn the reference
    assert all(np.isfinite(h["loss"]) for h in r.history)


def test_budgets(model, scene):
    r = adapt_scene(model, scene, steps=50, max_seconds=1e-3, num_planes=8, progress=False)
    assert r.steps == 1 and len(r.history) == 1
    r0 = adapt_scene(model, scene, steps=0, num_planes=8, progress=False)
    assert r0.steps == 0 and all(
        torch.equal(a, b)
        for a, b in zip(model.state_dict().values(), r0.model.state_dict().values())
    )


def test_bad_options_are_named(model, scene):
    with pytest.raises(ValueError, match="steps"):
        adapt_scene(model, scene, steps=-1, progress=False)
    with pytest.raises(ValueError, match="max_seconds"):
        adapt_scene(model, scene, max_seconds=0, progress=False)
    with pytest.raises(ValueError, match="views"):
        adapt_scene(model, scene, views=4, progress=False)
    with pytest.raises(ValueError, match="trainable"):
        adapt_scene(model, scene, trainable="decoder", progress=False)
    with pytest.raises(ValueError, match="outlier_percentile"):
        adapt_scene(model, scene, outlier_percentile=120.0, progress=False)
    with pytest.raises(ValueError, match="prior_weight"):
        adapt_scene(model, scene, prior_weight=-1.0, progress=False)
    with pytest.raises(ValueError, match="at least 2"):
        adapt_scene(model, scene.select([0]), progress=False)


def _disparities(model, scene, D=8):
    orders = [[0, 1, 2], [1, 0, 2], [2, 0, 1]]
    batch = collate([scene.select(o) for o in orders], D)
    with torch.no_grad():
        return model(
            batch.images, batch.K, batch.cam_T_world, batch.planes, intermediates=False
        ).disparity


def test_prior_keeps_the_disparity_near_the_start_and_robust_mask_runs(model, scene):
    start = _disparities(model, scene)
    kw = dict(steps=6, num_planes=8, lr=1e-2, progress=False, **NO_RECOMPUTE)
    free = adapt_scene(model, scene, **kw)
    held = adapt_scene(model, scene, prior_weight=100.0, **kw)

    def move(r):
        return float((_disparities(r.model, scene) - start).abs().mean())

    assert move(held) < 0.5 * move(free), (move(held), move(free))
    before = _params(model)
    robust = adapt_scene(
        model,
        scene,
        steps=4,
        num_planes=8,
        lr=1e-2,
        outlier_percentile=80.0,
        loss_options={"outlier_prior_weight": 1.0},
        progress=False,
        **NO_RECOMPUTE,
    )
    assert all(np.isfinite(h["loss"]) for h in robust.history) and move(robust) > 0
    assert all(torch.equal(before[k], v) for k, v in _params(model).items()) and not model.training


@pytest.fixture(scope="module")
def checkpoint(model, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("ckpt") / "tiny.pt"
    save_atomic(
        {
            "format": FORMAT,
            "config": config_to_dict(model.config),
            "model": model.state_dict(),
            "step": 0,
            "train": {"num_planes": 8},
        },
        path,
    )
    return path


@pytest.fixture(scope="module")
def scene_dir(tmp_path_factory) -> Path:
    from mvsgeom.io import write_mvsnet

    root = tmp_path_factory.mktemp("scene")
    write_mvsnet(
        root,
        synthetic_scene(7, views=3, height=40, width=56, natural_textures=0, num_objects=(1, 2)),
    )
    return root


def test_cli_adapt_writes_weights_predictions_and_record(checkpoint, scene_dir, tmp_path, capsys):
    out = tmp_path / "adapted"
    assert (
        main(
            [
                "adapt",
                "--checkpoint",
                str(checkpoint),
                "--scene",
                str(scene_dir),
                "--views",
                "2",
                "--steps",
                "2",
                "--trainable",
                "heads",
                "--out",
                str(out),
                "--no-progress",
            ]
        )
        == 0
    )
    assert "adapted 2 steps" in capsys.readouterr().out
    names = sorted(p.stem for p in (scene_dir / "images").iterdir())
    assert sorted(p.stem for p in (out / "depth").glob("*.pfm")) == names
    assert read_pfm(out / "depth" / f"{names[0]}.pfm").shape == (40, 56)
    rec = json.loads((out / "adapt.json").read_text())
    assert rec["steps"] == 2 and len(rec["history"]) == 2 and rec["trainable"] == "heads"
    assert sorted(json.loads((out / "predictions.json").read_text())["predictions"]) == names
    adapted, _, _ = load_model(out / "adapted.pt")
    original, _, _ = load_model(checkpoint)
    changed = [
        k for k, v in adapted.state_dict().items() if not torch.equal(v, original.state_dict()[k])
    ]
    assert changed and all("head" in k for k in changed)


def test_cli_predict_adapt_shortcut(checkpoint, scene_dir, tmp_path):
    out = tmp_path / "pred"
    assert (
        main(
            [
                "predict",
                "--checkpoint",
                str(checkpoint),
                "--scene",
                str(scene_dir),
                "--views",
                "2",
                "--adapt",
                "1",
                "--out",
                str(out),
                "--no-progress",
            ]
        )
        == 0
    )
    assert (out / "adapted.pt").is_file() and json.loads((out / "adapt.json").read_text())[
        "steps"
    ] == 1
    assert len(list((out / "depth").glob("*.pfm"))) == 3


def test_default_adaptation_keeps_a_synthetic_scene_the_model_gets_right():
    """Synthetic test scene 2 with the shipped model (docs/training.md, "geometric term"): with the
    loss's geometric-consistency term on (weight 0.5) 20 steps made its L1_rel 16 % worse; the
    default (``ADAPT_LOSS``, the term off) must not worsen it by more than 2 %. The pseudo-label
    term is off here (``pseudo_weight=0``): it pulls towards classical_mvs's labels, which at
    64x96 are worse than this model's (with it on, measured 0.218 -> 0.244; docs/training.md)."""
    import mvsgeom
    from atvsnet.pipelines.adapt import ADAPT_LOSS
    from atvsnet.pipelines.checkpoint import load_pretrained
    from atvsnet.pipelines.data import open_source
    from atvsnet.pipelines.predict import predict_scene

    shipped = load_pretrained()
    scene = open_source(
        "synthetic:test", views=2, size=(64, 96), synthetic_options={"natural_textures": 0}
    ).scene(2)

    def l1_rel(net):  # each view once the reference, as benchmarks/bench_adapt.py
        values = []
        for ref in (0, 1):
            sample = scene.select([ref, 1 - ref])
            pred = predict_scene(
                net, sample, num_planes=32, size=(64, 96), protocol="camera", precision="fp32"
            )
            gt = sample.depth[:1]
            values.append(float(mvsgeom.depth_metrics(pred.depth, gt, gt > 0)["L1_rel"][0]))
        return sum(values) / 2

    assert ADAPT_LOSS["geometric_weight"] == 0
    before = l1_rel(shipped)
    after = l1_rel(
        adapt_scene(
            shipped,
            scene,
            steps=20,
            views=2,
            size=(64, 96),
            pseudo_weight=0.0,
            **NO_RECOMPUTE,
            progress=False,
        ).model
    )
    assert after <= 1.02 * before, (before, after)


def test_gradient_checkpointing_changes_nothing_but_memory(model, scene):
    """One Adam step with and without recomputation: the same loss and the same weights (float64 rounding)."""
    kept = adapt_scene(
        model, scene, steps=2, num_planes=8, lr=1e-2, gradient_checkpointing=False, progress=False
    )
    redone = adapt_scene(
        model, scene, steps=2, num_planes=8, lr=1e-2, gradient_checkpointing=True, progress=False
    )
    assert [h["loss"] for h in kept.history] == pytest.approx(
        [h["loss"] for h in redone.history], rel=1e-5
    )
    for (k, a), b in zip(kept.model.state_dict().items(), redone.model.state_dict().values()):
        if a.is_floating_point():
            assert torch.allclose(a, b, rtol=1e-4, atol=1e-6), k


@pytest.mark.parametrize("seed", [2, 4])
def test_pseudo_labels_are_classical_depth_where_it_is_consistent(seed):
    """The label is classical_mvs's estimate where the left-right check keeps it: many pixels, and
    clearly better ones than those it drops (median relative depth error at most 3/4 of theirs)."""
    import mvsgeom
    from atvsnet.pipelines.adapt import pseudo_disparity
    from mvsgeom import planes_from_range, with_plane_range

    s = with_plane_range(synthetic_scene(seed, views=2, height=96, width=128), "camera")
    label = pseudo_disparity(s, 32)[0, 0]
    planes = planes_from_range(s.disparity_range[0].double(), 32)[0].float()
    raw = mvsgeom.classical_mvs(s.images, s.K, s.cam_T_world, planes, scale=1.0)[0][0, 0]
    gt = 1 / s.depth[0, 0]
    kept, dropped = label > 0, (label <= 0) & (raw > 0)
    assert torch.equal(label[kept], raw[kept])

    def err(d, m):
        return float(((d - gt).abs() / gt)[m].median())

    assert kept.float().mean() > 0.3 and err(label, kept) < 0.75 * err(raw, dropped), (
        err(label, kept),
        err(raw, dropped),
    )


def test_pseudo_label_term_pulls_towards_the_label(model, scene):
    from atvsnet.pipelines.adapt import pseudo_disparity
    from mvsgeom import resize_scene, with_plane_range

    sample = with_plane_range(scene, "camera")
    label = pseudo_disparity(resize_scene(sample, (32, 64)), 8)[0, 0]
    kept = label > 0

    def gap(r):
        return float((_disparities(r.model, scene)[0, 0] - label).abs()[kept].mean())

    kw = dict(steps=6, num_planes=8, lr=1e-2, views=3, progress=False, **NO_RECOMPUTE)
    free = adapt_scene(model, scene, **kw)
    pulled = adapt_scene(model, scene, pseudo_weight=10.0, **kw)
    assert kept.any() and gap(pulled) < gap(free), (gap(pulled), gap(free))


@pytest.mark.parametrize("lr", [1e30, 1e12])
def test_divergence_stops_and_keeps_the_last_finite_weights(model, scene, lr):
    from atvsnet.pipelines.adapt import AdaptDiverged

    with pytest.raises(AdaptDiverged, match="diverged at step") as e:
        adapt_scene(model, scene, steps=20, num_planes=8, lr=lr, progress=False)
    kept = e.value.result.model
    assert all(torch.isfinite(v).all() for v in kept.state_dict().values() if v.is_floating_point())


def test_non_finite_images_do_not_leave_non_finite_weights(model, scene):
    from atvsnet.pipelines.adapt import AdaptDiverged

    images = scene.images.clone()
    images[1, :, 3, 4] = float("nan")
    try:
        r = adapt_scene(model, scene.replace(images=images), steps=2, num_planes=8, progress=False)
    except AdaptDiverged as e:
        r = e.result
    assert all(
        torch.isfinite(v).all() for v in r.model.state_dict().values() if v.is_floating_point()
    )


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"steps": 2.5}, "steps: expected an int"),
        ({"lr": float("inf")}, "lr"),
        ({"lr": 0.0}, "lr"),
        ({"pseudo_weight": -1.0}, "pseudo_weight"),
    ],
)
def test_bad_numbers_are_named(model, scene, kw, match):
    with pytest.raises(ValueError, match=match):
        adapt_scene(model, scene, progress=False, **kw)


def test_cli_adapt_precision_fp32_runs_in_float32(checkpoint, scene_dir, tmp_path, monkeypatch):
    """``adapt --precision fp32``: no autocast in adaptation nor in the prediction after it."""
    import atvsnet.pipelines.precision as precision

    seen = []
    real = precision.resolve
    monkeypatch.setattr(precision, "resolve", lambda p, d: seen.append(p) or real(p, d))
    out = tmp_path / "a"
    assert (
        main(
            [
                "adapt",
                "--checkpoint",
                str(checkpoint),
                "--scene",
                str(scene_dir),
                "--views",
                "2",
                "--steps",
                "1",
                "--precision",
                "fp32",
                "--out",
                str(out),
                "--no-progress",
            ]
        )
        == 0
    )
    assert seen and set(seen) == {"fp32"}, seen
    assert json.loads((out / "adapt.json").read_text())["precision"] == "fp32"
