"""Every option spelled once, the CLI's claims true, and each command one pipeline call
(issue 21): shared flags declared once, ``--precision`` exactly where the network runs (and
docs/cli.md says so), reconstruct's keyword API checks before any work, JSON outputs atomic, a
refused run lock still tears down."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import pytest

import atvsnet.pipelines.reconstruct
import atvsnet.pipelines.train
from atvsnet.cli import build_parser, main
from atvsnet.pipelines import options
from atvsnet.pipelines.rundir import RunLockedError

ROOT = Path(__file__).resolve().parents[1]
NETWORK_COMMANDS = {"train", "evaluate", "predict", "adapt", "demo", "reconstruct"}


def _subparsers():
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    return sub.choices


def _flags(parser) -> set[str]:
    return {s for a in parser._actions for s in a.option_strings}


@pytest.mark.parametrize("name", ["device", "checkpoint", "precision", "threads"])
def test_each_shared_option_is_declared_once(name):
    """One field declaration in all of atvsnet (a base class the commands share), no hand-added
    ``add_argument("--name")``, and one dataclass that declares it."""
    source = "\n".join(p.read_text() for p in (ROOT / "atvsnet").rglob("*.py"))
    fields = re.findall(rf"^\s+{name}: [^=\n]+= _opt\(", source, flags=re.M)
    flags = re.findall(rf"add_argument\(\s*\"--{name}\"", source)
    assert len(fields) == 1 and not flags, (fields, flags)
    owners = {
        cls.__name__
        for cls in vars(options).values()
        if isinstance(cls, type) and dataclasses.is_dataclass(cls) and name in cls.__annotations__
    }
    assert len(owners) == 1, owners


def test_precision_exactly_where_the_network_runs_and_docs_say_so():
    have = {name for name, p in _subparsers().items() if "--precision" in _flags(p)}
    assert have == NETWORK_COMMANDS
    text = (ROOT / "docs" / "cli.md").read_text()
    claim = re.search(r"`--precision auto` \(default; (.*?) have it", text, flags=re.S)
    assert claim, "docs/cli.md names the subcommands that have --precision"
    assert set(re.findall(r"`(\w+)`", claim.group(1))) == NETWORK_COMMANDS
    for name, p in _subparsers().items():  # and every command has --threads
        assert "--threads" in _flags(p), name


def test_fuse_has_no_precision(tmp_path, capsys):
    """``fuse`` runs no network: ``--precision`` is not accepted (it was, and did nothing)."""
    with pytest.raises(SystemExit) as e:
        main(["fuse", "--pred", str(tmp_path), "--scene", str(tmp_path), "--out", "x.ply",
              "--precision", "fp32"])  # fmt: skip
    assert e.value.code == 2 and "--precision" in capsys.readouterr().err


def test_reconstruct_takes_keywords_and_refuses_num_planes_before_sfm(tmp_path, monkeypatch):
    """``reconstruct(photos, out, method="atvsnet", num_planes=20)``: refused naming the flag,
    before structure from motion and before ``out`` exists."""

    def no_sfm(*a, **k):
        raise AssertionError("structure from motion ran")

    monkeypatch.setattr(atvsnet.pipelines.reconstruct, "photo_cameras", no_sfm)
    with pytest.raises(ValueError, match="--num-planes.*multiple of 8"):
        atvsnet.pipelines.reconstruct.reconstruct(
            tmp_path, tmp_path / "out", method="atvsnet", num_planes=20
        )
    assert not (tmp_path / "out").exists()


def _crash_on_plain_json_writes(monkeypatch):
    """``Path.write_text`` of a JSON file truncates it and dies, as a killed process would."""
    real = Path.write_text

    def write_text(self, data, *a, **k):
        if self.suffix == ".json":
            real(self, data[: len(data) // 2])
            raise KeyboardInterrupt("killed mid-write")
        return real(self, data, *a, **k)

    monkeypatch.setattr(Path, "write_text", write_text)


def test_predict_and_demo_write_their_json_atomically(tmp_path, monkeypatch):
    from mvsgeom.io import write_mvsnet
    from mvsgeom.synthetic import synthetic_scene

    scene = tmp_path / "scene"
    write_mvsnet(scene, synthetic_scene(1, views=2, height=32, width=64, natural_textures=0))
    _crash_on_plain_json_writes(monkeypatch)
    args = ["--checkpoint", "tiny-synthetic", "--size", "32x64", "--no-progress"]
    assert main(["predict", "--scene", str(scene), "--out", str(tmp_path / "p"), *args]) == 0
    assert (tmp_path / "p" / "predictions.json").read_text().endswith("}\n")
    demo = ["demo", "--out", str(tmp_path / "d"), "--scenes", "1", "--checkpoint", "tiny-synthetic"]
    assert main([*demo, "--no-progress"]) == 0
    assert (tmp_path / "d" / "metrics.json").read_text().endswith("}\n")


def test_a_refused_run_lock_still_tears_down_and_leaves_no_folder(tmp_path, monkeypatch):
    torn = []

    def locked(folder):
        raise RunLockedError(f"--out {folder} is in use by pid 1")

    monkeypatch.setattr(atvsnet.pipelines.train, "lock_run", locked)
    monkeypatch.setattr(atvsnet.pipelines.train, "teardown", torn.append)
    with pytest.raises(RunLockedError):
        atvsnet.pipelines.train.train(out=str(tmp_path / "new"), steps=1)
    assert len(torn) == 1 and not (tmp_path / "new").exists()


def test_no_depth_is_computed_by_a_function_named_depth_to_disparity():
    """Depth from a disparity goes through ``mvsgeom.disparity_to_depth`` (the honest name), whose
    body is the one call of the self-inverse ``depth_to_disparity`` on a disparity."""
    calls = r"depth_to_disparity\((disparity|view\.disparity)"
    source = "\n".join(p.read_text() for p in (ROOT / "atvsnet").rglob("*.py"))
    assert re.findall(calls, source) == []
    library = "\n".join(p.read_text() for p in (ROOT / "mvsgeom").rglob("*.py"))
    assert len(re.findall(calls, library)) == 1 and "def disparity_to_depth(" in library


def test_reconstruct_precision_reaches_the_network_and_the_maps_record(tmp_path, monkeypatch):
    """``reconstruct --method atvsnet --precision fp32``: the network runs at fp32, and the maps'
    record says so (maps made at another precision are not reused)."""
    import torch

    from atvsnet.pipelines import checkpoint
    from atvsnet.pipelines.predict import Prediction
    from atvsnet.pipelines.reconstruct import ReconstructOptions, _estimate, map_record
    from mvsgeom.synthetic import synthetic_scene

    seen = []

    def spy(model, scene, **kw):
        seen.append(kw["precision"])
        z = torch.zeros(1, 1, *scene.size)
        return Prediction(z, z, z, scene.size, (0.1, 1.0))

    monkeypatch.setattr(atvsnet.pipelines.reconstruct, "predict_scene", spy)
    opts = ReconstructOptions(method="atvsnet", precision="fp32", num_planes=16, device="cpu")
    view = synthetic_scene(0, views=2, height=16, width=16, natural_textures=0)
    _estimate(view, object(), opts)
    assert seen == ["fp32"]
    (tmp_path / "scene").mkdir()
    ckpt = checkpoint.load_checkpoint("tiny-synthetic")
    assert map_record(tmp_path / "scene", ckpt, opts)["precision"] == "fp32"
