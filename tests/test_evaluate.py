"""evaluate: metrics table and JSON, protocol, baselines, config overrides reaching the model."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

import mvsgeom
from atvsnet.pipelines.checkpoint import FORMAT, config_to_dict, save_atomic
from atvsnet.cli import main
from atvsnet.nn.config import ATVSNetConfig
from atvsnet.pipelines.evaluate import evaluate, median_depth
from atvsnet.nn.model import ATVSNet
from atvsnet.pipelines.data import open_source

KEYS = ["L1", "L1_inv", "L1_rel", "sc_inv", "inlier_1", "inlier_3", "inlier_5", "inlier_10"]
SYNTH = ["--synthetic", "num_objects=1,2", "--synthetic", "natural_textures=0"]


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    torch.manual_seed(1)
    model = ATVSNet(ATVSNetConfig.tiny())
    path = tmp_path_factory.mktemp("ckpt") / "tiny.pt"
    save_atomic(
        {
            "format": FORMAT,
            "config": config_to_dict(model.config),
            "model": model.state_dict(),
            "step": 0,
            "train": {"num_planes": 8, "height": 32, "width": 64},
        },
        path,
    )
    return path


def _run(capsys, *args) -> tuple[dict, str]:
    out_json = None
    if "--out" in args:
        out_json = Path(args[args.index("--out") + 1])
    assert main(["evaluate", "--no-progress", *args]) == 0
    text = capsys.readouterr().out
    return (json.loads(out_json.read_text()) if out_json else {}), text


def test_json_and_table(checkpoint, tmp_path, capsys):
    result, text = _run(
        capsys,
        "--checkpoint",
        str(checkpoint),
        "--data",
        "synthetic",
        "--views",
        "2",
        "--count",
        "2",
        "--out",
        str(tmp_path / "e.json"),
        *SYNTH,
    )
    assert set(KEYS) <= set(result) and result["count"] == 2 and len(result["per_image"]) == 2
    for k in KEYS:
        assert result[k] == pytest.approx(sum(r[k] for r in result["per_image"]) / 2)
    # the protocol is printed with the numbers and stored with them
    assert "protocol:" in text and "planes 'camera'" in text and "D = 8" in text and "mean" in text
    # the split's own size, not the checkpoint's training size (32x64): one split for every model
    assert "input 64x96 -> network 64x96" in text and "[[" not in text  # sizes read as HxW
    p = result["protocol"]
    assert p["input_sizes"] == [[64, 96]] and p["num_planes"] == 8 and "mask" in p
    assert "test" in p["source"]  # synthetic means the test split


def test_the_synthetic_split_does_not_depend_on_what_the_checkpoint_trained_on(
    checkpoint, tmp_path, capsys
):
    """Same weights, but trained (says the checkpoint) photo-style at 128x160: the same scenes, the same numbers."""
    from atvsnet.pipelines.checkpoint import load_checkpoint

    ckpt = load_checkpoint(checkpoint)
    other = tmp_path / "photo.pt"
    save_atomic(
        {
            **{k: ckpt[k] for k in ("format", "config", "model", "step")},
            "train": {
                "num_planes": 8,
                "height": 128,
                "width": 160,
                "synthetic": {"style": "photo"},
            },
        },
        other,
    )
    args = ["--data", "synthetic", "--views", "2", "--count", "1", *SYNTH]
    a, _ = _run(capsys, "--checkpoint", str(checkpoint), *args, "--out", str(tmp_path / "a.json"))
    b, _ = _run(capsys, "--checkpoint", str(other), *args, "--out", str(tmp_path / "b.json"))
    assert a["per_image"] == b["per_image"] and b["protocol"]["input_sizes"] == [[64, 96]]


def test_median_baseline_matches_a_direct_computation(tmp_path, capsys):
    result, _ = _run(
        capsys,
        "--baseline",
        "median",
        "--data",
        "synthetic",
        "--views",
        "2",
        "--count",
        "2",
        "--size",
        "32x64",
        "--out",
        str(tmp_path / "m.json"),
        *SYNTH,
    )
    source = open_source(
        "synthetic:test",
        views=2,
        size=(32, 64),
        synthetic_options={"num_objects": (1, 2), "natural_textures": 0},
    )
    vals = []
    for i in range(2):
        gt = source.scene(i).depth[:1]
        vals.append(mvsgeom.depth_metrics(median_depth(gt), gt, gt > 0)["L1_rel"])
    assert result["L1_rel"] == pytest.approx(float(torch.cat(vals).mean()), rel=1e-5)


def test_images_without_valid_pixels_are_left_out():
    class Source:
        def __len__(self):
            return 2

        def scene(self, i):
            from mvsgeom.synthetic import synthetic_scene

            s = synthetic_scene(
                3, views=2, height=32, width=64, natural_textures=0, num_objects=(1, 2)
            )
            return s if i == 0 else s.replace(depth=torch.zeros_like(s.depth))

    r = evaluate(None, Source(), baseline="median", progress=False)
    assert r.protocol["images_with_valid_pixels"] == 1
    assert r.per_image[1]["valid_pixels"] == 0 and r.mean["L1"] == r.per_image[0]["L1"]


def test_overrides_reach_the_model_config(checkpoint, tmp_path, capsys):
    base, _ = _run(
        capsys,
        "--checkpoint",
        str(checkpoint),
        "--views",
        "2",
        "--count",
        "1",
        "--out",
        str(tmp_path / "a.json"),
        *SYNTH,
    )
    ablated, _ = _run(
        capsys,
        "--checkpoint",
        str(checkpoint),
        "--views",
        "2",
        "--count",
        "1",
        "--set",
        "refine=false",
        "--out",
        str(tmp_path / "b.json"),
        *SYNTH,
    )
    assert ablated["protocol"]["overrides"] == ["refine=false"]
    assert ablated["L1"] != base["L1"]  # the refinement module was really switched off
    from atvsnet.pipelines.inference import load_for_inference

    model, config, _, _ = load_for_inference(
        str(checkpoint), overrides=["aggregation=mean", "refine=false"]
    )
    assert config.aggregation == "mean" and not config.refine and model.refinement is None


def test_untrained_baseline_differs_from_the_checkpoint(checkpoint, tmp_path, capsys):
    a, _ = _run(
        capsys,
        "--checkpoint",
        str(checkpoint),
        "--count",
        "1",
        "--out",
        str(tmp_path / "a.json"),
        *SYNTH,
    )
    b, _ = _run(
        capsys,
        "--checkpoint",
        str(checkpoint),
        "--count",
        "1",
        "--baseline",
        "untrained",
        "--seed",
        "5",
        "--out",
        str(tmp_path / "b.json"),
        *SYNTH,
    )
    assert b["protocol"]["baseline"] == "untrained" and a["L1"] != b["L1"]


def test_bad_override_is_a_clear_error(checkpoint, capsys):
    assert main(["evaluate", "--checkpoint", str(checkpoint), "--set", "nonsense=1"]) == 2
    assert "nonsense" in capsys.readouterr().err
