"""``atvsnet train --loss self-supervised | mixed``: trains on scene folders without depth, lowers
the self-supervised loss, resumes bit-identically; ``--loss supervised`` refuses data without depth."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import torch

import mvsgeom
from atvsnet.pipelines import checkpoint as ckpt_io
from atvsnet.pipelines.data import SceneDataset, collate
from atvsnet.pipelines.train import TrainOptions, train

FAST = dict(
    config="tiny",
    height=32,
    width=64,
    num_planes=8,
    batch_size=2,
    log_every=1,
    progress=False,
    precision="fp32",
)


def _scenes_without_depth(root: Path, n: int = 2, *, height: int = 32, width: int = 64) -> Path:
    """MVSNet folders of synthetic scenes with their depth maps deleted (cameras and images only)."""
    from mvsgeom.io import write_mvsnet
    from mvsgeom.synthetic import synthetic_scene

    for i in range(n):
        write_mvsnet(
            root / f"scan{i}",
            synthetic_scene(
                20 + i, views=3, height=height, width=width, natural_textures=0, num_objects=(1, 2)
            ),
        )
        shutil.rmtree(root / f"scan{i}" / "depths")
    return root


def _rows(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]


def _mean_selfsup(model, data: Path, num_planes: int) -> float:
    """Mean self-supervised loss of the final disparity over every two-view sample of ``data``."""
    ds = SceneDataset(sorted(data.iterdir()), num_views=2)
    model.eval()
    values = []
    with torch.no_grad():
        for i in range(len(ds)):
            b = collate([mvsgeom.resize_scene(ds[i], (64, 96))], num_planes)
            out = model(b.images, b.K, b.cam_T_world, b.planes, intermediates=False)
            values.append(
                float(
                    mvsgeom.self_supervised_loss(
                        b.rgb, out.disparity[:, None], b.K, b.cam_T_world
                    ).total
                )
            )
    return sum(values) / len(values)


def test_the_data_pipeline_accepts_scenes_without_depth(tmp_path):
    data = _scenes_without_depth(tmp_path / "scenes")
    ds = SceneDataset(sorted(data.iterdir()), num_views=2)
    scene = ds[0]
    assert scene.depth is None and scene.disparity_range is not None
    b = collate([scene], 8)
    assert b.depth is None and b.disparity is None
    assert b.rgb.shape == b.images.shape and 0 <= float(b.rgb.min()) and float(b.rgb.max()) <= 1


def test_self_supervised_training_without_depth_lowers_the_loss(tmp_path):
    """Fine-tuning the shipped model for a few steps on depth-less folders lowers the
    self-supervised loss measured on every sample of those folders (eval mode, fixed inputs)."""
    data = _scenes_without_depth(tmp_path / "scenes", height=64, width=96)
    shipped, config, _ = ckpt_io.load_model("tiny-synthetic")
    before = _mean_selfsup(shipped, data, config.num_planes)
    out = tmp_path / "run"
    summary = train(
        TrainOptions(
            **{**FAST, "height": 64, "width": 96, "num_planes": None},
            data=str(data),
            init="tiny-synthetic",
            loss="self-supervised",
            optimizer="adam",
            lr=3e-4,
            augment=False,
            steps=8,
            out=str(out),
        )
    )
    assert summary["steps"] == 8
    rows = _rows(out)
    assert all(r["l1_disparity"] is None and "loss_supervised" not in r for r in rows)
    assert all(r["loss"] == r["loss_self_supervised"] for r in rows)
    model, _, _ = ckpt_io.load_model(out)
    after = _mean_selfsup(model, data, config.num_planes)
    assert after < 0.95 * before, (before, after)


@pytest.mark.parametrize("loss", ["self-supervised", "mixed"])
def test_resume_is_bit_identical(tmp_path, loss):
    """N steps, then --resume to N + M, gives exactly the losses and weights of N + M in one go."""
    data = "synthetic" if loss == "mixed" else str(_scenes_without_depth(tmp_path / "scenes"))
    opts = dict(
        FAST, data=data, loss=loss, synthetic={"num_objects": (1, 2)} if loss == "mixed" else {}
    )
    straight, split = tmp_path / "straight", tmp_path / "split"
    train(TrainOptions(**opts, steps=4, out=str(straight)))
    train(TrainOptions(**opts, steps=2, out=str(split)))
    summary = train(TrainOptions(**opts, steps=4, out=str(split), resume=True))
    assert summary["steps_this_run"] == 2
    a, b = _rows(straight), _rows(split)
    assert [r["step"] for r in b] == [1, 2, 3, 4]
    assert [r["loss"] for r in a] == [r["loss"] for r in b]
    wa, wb = ckpt_io.load_checkpoint(straight)["model"], ckpt_io.load_checkpoint(split)["model"]
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    if loss == "mixed":  # total = supervised + weight (default 1) x self-supervised
        for r in a:
            assert r["loss"] == pytest.approx(
                r["loss_supervised"] + r["loss_self_supervised"], rel=1e-5
            )


def test_mixed_weight_and_resume_refuses_another_loss(tmp_path):
    data = str(_scenes_without_depth(tmp_path / "scenes"))
    train(
        TrainOptions(**FAST, data=data, loss="self-supervised", steps=1, out=str(tmp_path / "run"))
    )
    with pytest.raises(ValueError, match="--loss 'self-supervised' \\(now 'mixed'\\)"):
        train(
            TrainOptions(
                **FAST, data=data, loss="mixed", steps=2, resume=True, out=str(tmp_path / "run")
            )
        )
    with pytest.raises(ValueError, match="--self-supervised-weight"):
        TrainOptions(**FAST, loss="mixed", self_supervised_weight=-1.0, out=str(tmp_path / "x"))
    with pytest.raises(ValueError, match="--loss must be one of"):
        TrainOptions(**FAST, loss="photometric", out=str(tmp_path / "x"))


@pytest.mark.parametrize("loss", ["supervised", "mixed"])
def test_a_loss_that_needs_depth_refuses_data_without_it(tmp_path, loss):
    data = str(_scenes_without_depth(tmp_path / "scenes"))
    with pytest.raises(
        ValueError,
        match=f"--loss {loss}: .* no ground-truth depth; train with --loss self-supervised",
    ):
        train(TrainOptions(**FAST, data=data, loss=loss, steps=1, out=str(tmp_path / "run")))


def test_torchrun_two_processes_self_supervised_without_depth(tmp_path):
    """DDP (gloo, two CPU ranks) on depth-less folders: the stage-1 intermediate maps, which the
    self-supervised loss does not read, are not computed (DDP would wait for their gradients)."""
    import os
    import subprocess
    import sys

    data = _scenes_without_depth(tmp_path / "scenes")
    out = tmp_path / "ddp"
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nproc_per_node",
        "2",
        "-m",
        "atvsnet",
        "train",
        "--data",
        str(data),
        "--loss",
        "self-supervised",
        "--steps",
        "2",
        "--size",
        "32x64",
        "--num-planes",
        "8",
        "--batch-size",
        "1",
        "--log-every",
        "1",
        "--device",
        "cpu",
        "--no-progress",
        "--out",
        str(out),
    ]
    proc = subprocess.run(
        cmd, capture_output=True, text=True, timeout=240, env={**os.environ, "OMP_NUM_THREADS": "1"}
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    ckpt = ckpt_io.load_checkpoint(out)
    assert (
        ckpt["step"] == 2
        and ckpt["train"]["world_size"] == 2
        and ckpt["train"]["loss"] == "self-supervised"
    )
    rows = _rows(out)
    assert [r["step"] for r in rows] == [1, 2] and all(r["l1_disparity"] is None for r in rows)
