"""Checkpoints are data: a pickled payload is refused by every loader (it never runs), and
weights that do not fit their config or are not finite are refused naming file and tensor."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

from atvsnet.pipelines import checkpoint as ckpt_io
from atvsnet import weights
from atvsnet.cli import main
from atvsnet.nn.config import ATVSNetConfig
from atvsnet.nn.model import ATVSNet


class _Payload:
    """Pickles as "call os.system('touch MARKER')": what an attacker's checkpoint would carry."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def _tiny_checkpoint(**extra) -> dict:
    torch.manual_seed(0)
    model = ATVSNet(ATVSNetConfig.tiny())
    return {
        "format": ckpt_io.FORMAT,
        "config": ckpt_io.config_to_dict(model.config),
        "model": model.state_dict(),
        "step": 0,
        "train": {"num_planes": 8, "height": 32, "width": 64},
        **extra,
    }


@pytest.fixture
def evil(tmp_path) -> tuple[Path, Path]:
    """(a checkpoint carrying a __reduce__ payload, the marker file the payload would create)."""
    marker = tmp_path / "PAYLOAD_RAN"
    path = tmp_path / "evil.pt"
    torch.save(_tiny_checkpoint(extra=_Payload(marker)), path)
    assert not marker.exists()
    return path, marker


def test_the_payload_is_real(evil):
    """The fixture is a genuine exploit: unrestricted unpickling runs it."""
    path, marker = evil
    torch.load(path, weights_only=False)
    assert marker.exists()


def test_load_checkpoint_refuses_the_payload(evil):
    path, marker = evil
    with pytest.raises(ckpt_io.CheckpointError, match="not plain data") as e:
        ckpt_io.load_checkpoint(path)
    assert str(path) in str(e.value) and not marker.exists()
    with pytest.raises(ckpt_io.CheckpointError):
        ckpt_io.load_model(path)
    assert not marker.exists()


def test_load_pretrained_refuses_the_payload(evil, monkeypatch):
    path, marker = evil
    monkeypatch.setattr(weights, "path", lambda name: path)
    with pytest.raises(ckpt_io.CheckpointError) as e:
        ckpt_io.load_pretrained("evil")
    assert str(path) in str(e.value) and not marker.exists()


def _refused(capsys, argv: list[str], path: Path, marker: Path) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert str(path) in err and len(err.splitlines()) == 1, err
    assert not marker.exists()


def test_evaluate_predict_demo_refuse_the_payload(evil, tmp_path, capsys):
    from mvsgeom.io import write_mvsnet
    from mvsgeom.synthetic import synthetic_scene

    path, marker = evil
    scene = tmp_path / "scene"
    write_mvsnet(
        scene,
        synthetic_scene(3, views=2, height=32, width=32, natural_textures=0, num_objects=(1, 2)),
    )
    _refused(
        capsys,
        ["evaluate", "--checkpoint", str(path), "--count", "1", "--no-progress"],
        path,
        marker,
    )
    _refused(
        capsys,
        [
            "predict",
            "--checkpoint",
            str(path),
            "--scene",
            str(scene),
            "--out",
            str(tmp_path / "p"),
            "--no-progress",
        ],
        path,
        marker,
    )
    _refused(
        capsys,
        ["demo", "--checkpoint", str(path), "--out", str(tmp_path / "d"), "--no-progress"],
        path,
        marker,
    )
    assert not (tmp_path / "p").exists() and not (tmp_path / "d").exists()


def test_train_init_and_resume_refuse_the_payload(evil, tmp_path, capsys):
    path, marker = evil
    fast = [
        "--size",
        "32x64",
        "--num-planes",
        "8",
        "--batch-size",
        "1",
        "--steps",
        "1",
        "--no-progress",
    ]
    _refused(
        capsys,
        ["train", "--stage", "2", "--init", str(path), "--out", str(tmp_path / "s2"), *fast],
        path,
        marker,
    )
    run = tmp_path / "run"
    run.mkdir()
    planted = run / ckpt_io.LAST
    planted.write_bytes(path.read_bytes())
    _refused(capsys, ["train", "--resume", "--out", str(run), *fast], planted, marker)
    assert sorted(p.name for p in run.iterdir()) == [
        ckpt_io.LAST
    ]  # nothing recorded, lock released


def test_subprocess_evaluate_refuses_the_payload(evil):
    import subprocess
    import sys

    path, marker = evil
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [sys.executable, "-m", "atvsnet", "evaluate", "--checkpoint", str(path), "--count", "1"],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
    )
    assert (
        proc.returncode == 2
        and str(path) in proc.stderr
        and len(proc.stderr.strip().splitlines()) == 1
    )
    assert not marker.exists()


@pytest.mark.parametrize("content", [b"", b"not a checkpoint at all\n", b"PK\x03\x04broken zip"])
def test_garbage_files_are_refused_naming_the_file(tmp_path, content):
    path = tmp_path / "garbage.pt"
    path.write_bytes(content)
    with pytest.raises(ckpt_io.CheckpointError, match=str(path)):
        ckpt_io.load_checkpoint(path)


def test_plain_data_that_is_no_checkpoint_is_refused(tmp_path):
    for obj, what in (
        ([1, 2], "not an atvsnet checkpoint"),
        ({"format": ckpt_io.FORMAT}, "'config'"),
        ({**_tiny_checkpoint(), "config": {"nonsense": 1}}, "unknown keys"),
    ):
        path = tmp_path / "x.pt"
        ckpt_io.save_atomic(obj, path)
        with pytest.raises(ckpt_io.CheckpointError, match=what) as e:
            ckpt_io.load_checkpoint(path)
        assert str(path) in str(e.value)


def test_wrong_shapes_and_non_finite_weights_are_refused(tmp_path):
    ckpt = _tiny_checkpoint()
    key = next(k for k, v in ckpt["model"].items() if v.dim() == 4)
    path = tmp_path / "bad.pt"
    shrunk = {**ckpt["model"], key: ckpt["model"][key][:1]}
    ckpt_io.save_atomic({**ckpt, "model": shrunk}, path)
    with pytest.raises(ckpt_io.CheckpointError, match="shape") as e:
        ckpt_io.load_checkpoint(path)
    assert str(path) in str(e.value) and key in str(e.value)
    for bad in (float("nan"), float("inf")):
        ckpt_io.save_atomic(
            {
                **ckpt,
                "model": {
                    k: torch.full_like(v, bad) if v.is_floating_point() else v
                    for k, v in ckpt["model"].items()
                },
            },
            path,
        )
        with pytest.raises(ckpt_io.CheckpointError, match="non-finite") as e:
            ckpt_io.load_checkpoint(path)
        assert str(path) in str(e.value)


def test_an_override_that_changes_shapes_is_refused(tmp_path):
    path = tmp_path / "ok.pt"
    ckpt_io.save_atomic(_tiny_checkpoint(), path)
    ckpt = ckpt_io.load_checkpoint(path)
    with pytest.raises(ckpt_io.CheckpointError, match="shape"):
        ckpt_io.model_from_checkpoint(ckpt, overrides={"crm_channels": 8})


@pytest.mark.parametrize("name", weights.available())
def test_the_shipped_weights_are_plain_data_and_load(name):
    path = weights.path(name)
    raw = torch.load(path, weights_only=True)  # the restricted unpickler accepts it
    assert raw["format"] == ckpt_io.FORMAT and set(raw) == {
        "format",
        "config",
        "model",
        "step",
        "train",
        "note",
    }
    model = ckpt_io.load_pretrained(name)
    for k, v in model.state_dict().items():
        assert torch.equal(v, raw["model"][k])


def test_export_keeps_the_weights_and_sets_max_side(tmp_path):
    torch.manual_seed(0)
    model = ATVSNet(ATVSNetConfig.tiny())
    src = ckpt_io.save_weights(model.config, model.state_dict(), tmp_path / "w.pt", step=7)
    out = ckpt_io.export_weights(src, tmp_path / "shipped.pt", max_side=320, note="n")
    loaded, config, raw = ckpt_io.load_model(out)
    assert config.max_side == 320 and raw["step"] == 7 and raw["note"] == "n"
    assert ckpt_io.load_model(ckpt_io.export_weights(src, tmp_path / "same.pt"))[1].max_side is None
    for k, v in model.state_dict().items():
        assert torch.equal(v, loaded.state_dict()[k])


def test_a_training_checkpoint_is_plain_data(tmp_path):
    from atvsnet.pipelines.train import TrainOptions, train

    train(
        TrainOptions(
            config="tiny",
            height=32,
            width=64,
            num_planes=8,
            batch_size=1,
            steps=1,
            progress=False,
            synthetic={"num_objects": (1, 2)},
            out=str(tmp_path),
        )
    )
    raw = torch.load(tmp_path / ckpt_io.LAST, weights_only=True)
    assert {"optimizer", "scheduler", "rng", "sampler", "train"} <= set(raw)
    assert isinstance(raw["rng"][0]["numpy"]["keys"], list)
