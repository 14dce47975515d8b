"""Training: a few tiny steps, atomic checkpoints, exact resume, stage 2 freezing, options."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from atvsnet.pipelines import checkpoint as ckpt_io
from atvsnet.pipelines.train import TrainOptions, parse_overrides, train
from conftest import DEMON_PAIRS

# tiny everything: 32x64 images, D = 8, batch 2 -> a step takes a fraction of a second
FAST = dict(
    config="tiny",
    height=32,
    width=64,
    num_planes=8,
    batch_size=2,
    log_every=1,
    progress=False,
    synthetic={"num_objects": (1, 2)},
)


def _losses(out: Path) -> list[tuple[int, float]]:
    return [
        (r["step"], r["loss"])
        for r in map(json.loads, (out / "metrics.jsonl").read_text().splitlines())
    ]


def test_train_writes_checkpoint_and_metrics(tmp_path):
    summary = train(TrainOptions(**FAST, steps=3, checkpoint_every=2, out=str(tmp_path / "run")))
    out = tmp_path / "run"
    assert summary["steps"] == 3
    ckpt = ckpt_io.load_checkpoint(out)
    assert ckpt["step"] == 3 and ckpt["sampler"]["position"] == 3 * 2
    assert {"model", "optimizer", "scheduler", "rng", "config", "train"} <= set(ckpt)
    steps = [s for s, _ in _losses(out)]
    assert steps == [1, 2, 3]
    assert all(torch.isfinite(torch.tensor(v)) for _, v in _losses(out))
    assert sorted(p.name for p in out.iterdir()) == [
        "checkpoint-last.pt",
        "metrics.jsonl",
        "options.json",
    ]
    model, config, _ = ckpt_io.load_model(out)  # the weights load back into the stored config
    assert config.crm_channels == 4 and not model.training


def test_resume_equals_uninterrupted(tmp_path):
    """N steps, then --resume to N + M steps, gives the losses of N + M steps in one run."""
    straight, split = tmp_path / "straight", tmp_path / "split"
    train(TrainOptions(**FAST, steps=4, out=str(straight)))
    train(TrainOptions(**FAST, steps=2, out=str(split)))
    summary = train(TrainOptions(**FAST, steps=4, out=str(split), resume=True))
    assert summary["steps_this_run"] == 2
    a, b = _losses(straight), _losses(split)
    assert [s for s, _ in b] == [1, 2, 3, 4]
    torch.testing.assert_close(
        torch.tensor([v for _, v in b]), torch.tensor([v for _, v in a]), rtol=1e-5, atol=1e-7
    )
    wa = ckpt_io.load_checkpoint(straight)["model"]
    wb = ckpt_io.load_checkpoint(split)["model"]
    for k in wa:
        torch.testing.assert_close(wb[k], wa[k], rtol=1e-5, atol=1e-6)
    sa, sb = (
        ckpt_io.load_checkpoint(straight)["scheduler"],
        ckpt_io.load_checkpoint(split)["scheduler"],
    )
    assert sa["last_epoch"] == sb["last_epoch"] == 4


def test_resume_drops_metrics_past_the_checkpoint(tmp_path):
    out = tmp_path / "run"
    train(TrainOptions(**FAST, steps=2, out=str(out)))
    with open(
        out / "metrics.jsonl", "a"
    ) as f:  # a crashed run logged step 3 but never checkpointed it
        f.write(json.dumps({"step": 3, "loss": 123.0}) + "\n")
    train(TrainOptions(**FAST, steps=3, out=str(out), resume=True))
    losses = _losses(out)
    assert [s for s, _ in losses] == [1, 2, 3] and losses[-1][1] != 123.0


def test_refuses_to_overwrite_without_resume(tmp_path):
    train(TrainOptions(**FAST, steps=1, out=str(tmp_path)))
    with pytest.raises(FileExistsError, match="--resume"):
        train(TrainOptions(**FAST, steps=2, out=str(tmp_path)))


def test_atomic_write_survives_a_crash(tmp_path, monkeypatch):
    path = tmp_path / "checkpoint-last.pt"
    ckpt_io.save_atomic({"step": 1}, path)

    def broken_save(obj, f, *a, **k):
        f.write(b"half a checkpoint")
        raise RuntimeError("disk full")

    monkeypatch.setattr(torch, "save", broken_save)
    with pytest.raises(RuntimeError, match="disk full"):
        ckpt_io.save_atomic({"step": 2}, path)
    monkeypatch.undo()
    assert torch.load(path)["step"] == 1  # the previous checkpoint is intact
    assert [p.name for p in tmp_path.iterdir()] == ["checkpoint-last.pt"]  # no temporary file left


def test_stage2_trains_only_the_aggregation(tmp_path):
    stage1 = tmp_path / "s1"
    train(TrainOptions(**FAST, steps=1, out=str(stage1)))
    out = tmp_path / "s2"
    train(
        TrainOptions(**{**FAST, "batch_size": 1}, stage=2, steps=2, out=str(out), init=str(stage1))
    )
    before = ckpt_io.load_checkpoint(stage1)["model"]
    after = ckpt_io.load_checkpoint(out)
    assert after["train"]["views"] == 3
    changed = {k for k in before if not torch.equal(before[k], after["model"][k])}
    assert changed and all(k.startswith(("aam1.", "aam2.")) for k in changed), changed


def test_stage2_needs_init(tmp_path):
    with pytest.raises(ValueError, match="--init"):
        train(TrainOptions(**FAST, stage=2, steps=1, out=str(tmp_path)))


def test_options_are_checked():
    with pytest.raises(ValueError, match="multiples of 32"):
        TrainOptions(height=50)
    with pytest.raises(ValueError, match="--stage"):
        TrainOptions(stage=3)
    assert TrainOptions(stage=2).views == 3 and TrainOptions().views == 2


def test_parse_overrides():
    assert parse_overrides(
        ["aggregation=mean", "refine=false", "refine_inputs=V_p,e_p", "hull_temperature=0.5"]
    ) == {
        "aggregation": "mean",
        "refine": False,
        "refine_inputs": ("V_p", "e_p"),
        "hull_temperature": 0.5,
    }
    with pytest.raises(ValueError, match="not an ATVSNetConfig field"):
        parse_overrides(["nope=1"])
    with pytest.raises(ValueError, match="key=value"):
        parse_overrides(["refine"])


def test_train_from_stored_scenes(tmp_path):
    """--data FORMAT:PATH: an MVSNet folder (sources by pair.txt) resized to the training size."""
    from mvsgeom.io import write_mvsnet
    from mvsgeom.synthetic import synthetic_scene

    scenes = tmp_path / "scenes"
    for i in range(2):
        write_mvsnet(
            scenes / f"scan{i}",
            synthetic_scene(
                10 + i, views=3, height=40, width=56, natural_textures=0, num_objects=(1, 2)
            ),
        )
    out = tmp_path / "run"
    summary = train(TrainOptions(**FAST, data=f"mvsnet:{scenes}", steps=2, out=str(out)))
    assert summary["steps"] == 2 and len(_losses(out)) == 2


@pytest.mark.skipif(not DEMON_PAIRS.is_dir(), reason=f"real data not found at {DEMON_PAIRS}")
def test_train_on_demon_pairs_with_a_gt_plane_protocol(tmp_path):
    out = tmp_path / "run"
    train(
        TrainOptions(
            **{**FAST, "batch_size": 1},
            data=f"demon_pairs:{DEMON_PAIRS}",
            planes="demon_gt",
            steps=1,
            out=str(out),
        )
    )
    assert ckpt_io.load_checkpoint(out)["step"] == 1


def test_amp_trains_under_autocast(tmp_path):
    """--precision bf16 (bfloat16 autocast; here on the CPU): the model is autocast-safe, so it trains under
    autocast with finite losses."""
    from atvsnet.pipelines.precision import cpu_has_native_bf16

    try:
        summary = train(TrainOptions(**FAST, steps=2, precision="bf16", out=str(tmp_path)))
    except FloatingPointError as e:  # the trainer refused to save non-finite weights
        if "weights became non-finite" in str(e) and not cpu_has_native_bf16():
            pytest.xfail(
                "bf16 on a CPU without AMX: sporadic non-finite weights seen under xdist "
                "(why `auto` is fp32 there, atvsnet.pipelines.precision)"
            )
        raise
    assert summary["steps"] == 2 and summary["amp"] and all(v == v for _, v in _losses(tmp_path))


def test_stage1_init_fine_tunes_every_weight_from_the_checkpoint(tmp_path):
    """Stage 1 with --init (the recipe's fine-tuning at a larger size): the run starts from the
    checkpoint's weights, not from its own seed, and trains the two-view network too."""
    from atvsnet.pipelines.distributed import setup
    from atvsnet.pipelines.train import Trainer

    first = tmp_path / "s1"
    train(TrainOptions(**FAST, steps=1, out=str(first)))
    before = ckpt_io.load_checkpoint(first)["model"]
    opts = TrainOptions(
        **{**FAST, "width": 96}, seed=1, steps=1, out=str(tmp_path / "ft"), init=str(first)
    )
    trainer = Trainer(opts, setup("cpu"))
    trainer.build(None)
    assert all(torch.equal(before[k], v) for k, v in trainer.model.state_dict().items())
    train(opts)
    after = ckpt_io.load_checkpoint(tmp_path / "ft")
    changed = {k for k in before if not torch.equal(before[k], after["model"][k])}
    assert any(k.startswith("features.") for k in changed), sorted(changed)[:5]
    assert after["train"]["width"] == 96


def test_also_size_cycles_the_batches_through_the_training_sizes(tmp_path, monkeypatch):
    """--also-size: step s trains on one batch at size s mod n of [--size, --also-size ...]; a resume
    must keep the sizes; a size that is no multiple of 32 is refused naming the flag."""
    from atvsnet.nn.model import ATVSNet

    seen, forward = [], ATVSNet.forward

    def recording(self, images, *args, **kwargs):
        seen.append(tuple(images.shape[-2:]))
        return forward(self, images, *args, **kwargs)

    monkeypatch.setattr(ATVSNet, "forward", recording)
    out = tmp_path / "run"
    train(TrainOptions(**FAST, also_sizes=["64x32"], steps=4, out=str(out)))
    assert seen == [(32, 64), (64, 32), (32, 64), (64, 32)]
    with pytest.raises(ValueError, match="--also-size"):
        train(TrainOptions(**FAST, steps=5, out=str(out), resume=True))
    with pytest.raises(ValueError, match="--also-size.*32"):
        TrainOptions(also_sizes=["64x50"])
