"""The atvsnet command line: --help everywhere, python -m, clear errors, fuse."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from atvsnet.cli import build_parser, main

COMMANDS = [
    "train",
    "evaluate",
    "predict",
    "adapt",
    "fuse",
    "demo",
    "reconstruct",
    "sample",
    "blend",
]


@pytest.mark.parametrize("command", COMMANDS)
def test_help_of_every_subcommand(command, capsys):
    with pytest.raises(SystemExit) as e:
        main([command, "--help"])
    assert e.value.code == 0
    assert f"atvsnet {command}" in capsys.readouterr().out


def test_python_dash_m_and_console_script():
    proc = subprocess.run(
        [sys.executable, "-m", "atvsnet", "--help"], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0 and all(c in proc.stdout for c in COMMANDS)
    script = Path(sys.executable).parent / "atvsnet"
    if script.exists():  # installed with pip install -e .
        proc = subprocess.run(
            [str(script), "demo", "--help"], capture_output=True, text=True, timeout=60
        )
        assert proc.returncode == 0 and "--out" in proc.stdout


def test_parser_knows_every_command():
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert sorted(sub.choices) == sorted(COMMANDS)


def test_missing_checkpoint_is_named(tmp_path, capsys):
    missing = tmp_path / "nope.pt"
    assert main(["evaluate", "--checkpoint", str(missing), "--count", "1"]) == 2
    err = capsys.readouterr().err
    assert str(missing) in err and "tiny-synthetic" in err


def test_unknown_data_format_is_named(tmp_path, capsys):
    assert (
        main(
            [
                "train",
                "--data",
                f"nosuchformat:{tmp_path}",
                "--steps",
                "1",
                "--out",
                str(tmp_path / "r"),
            ]
        )
        == 2
    )
    assert "nosuchformat" in capsys.readouterr().err


def test_train_cli_two_steps(tmp_path):
    out = tmp_path / "run"
    assert (
        main(
            [
                "train",
                "--config",
                "tiny",
                "--data",
                "synthetic",
                "--stage",
                "1",
                "--steps",
                "2",
                "--size",
                "32x64",
                "--num-planes",
                "8",
                "--batch-size",
                "1",
                "--synthetic",
                "num_objects=1,2",
                "--no-progress",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    assert (out / "checkpoint-last.pt").is_file() and len(
        (out / "metrics.jsonl").read_text().splitlines()
    ) == 1


def test_train_cli_photo_fields_are_stored_and_resumed(tmp_path):
    """``--synthetic photo.KEY=VALUE`` reaches the renderer as a mapping, is stored as JSON in
    options.json, and the run resumes from it (the renderer reads the stored mapping back)."""
    out = tmp_path / "run"
    argv = [
        "train",
        "--config",
        "tiny",
        "--data",
        "synthetic",
        "--stage",
        "1",
        "--size",
        "32x64",
        "--num-planes",
        "8",
        "--batch-size",
        "1",
        "--synthetic",
        "style=photo",
        "--synthetic",
        "photo.lights=none",
        "--synthetic",
        "photo.sensor=none",
        "--synthetic",
        "photo.texture_scale=0.5,1",
        "--no-progress",
        "--out",
        str(out),
    ]
    assert main([*argv, "--steps", "1"]) == 0
    stored = json.loads((out / "options.json").read_text())["synthetic"]
    assert stored == {
        "style": "photo",
        "photo": {"lights": None, "sensor": None, "texture_scale": [0.5, 1]},
    }
    assert main([*argv, "--steps", "2", "--resume"]) == 0
    assert len((out / "metrics.jsonl").read_text().splitlines()) == 2


def test_fuse_ground_truth_depths(tmp_path, capsys):
    """Fusing exact depth maps of 3 views through the CLI keeps most pixels."""
    from mvsgeom.io import read_ply

    from mvsgeom.io import write_mvsnet
    from mvsgeom.synthetic import synthetic_scene

    scene_dir, pred = tmp_path / "scene", tmp_path / "pred"
    write_mvsnet(
        scene_dir,
        synthetic_scene(4, views=3, height=32, width=48, natural_textures=0, num_objects=(1, 2)),
    )
    shutil.copytree(scene_dir / "depths", pred / "depth")  # "predictions" = the ground truth
    ply = tmp_path / "cloud.ply"
    assert (
        main(
            [
                "fuse",
                "--pred",
                str(pred),
                "--scene",
                str(scene_dir),
                "--out",
                str(ply),
                "--min-consistent",
                "1",
            ]
        )
        == 0
    )
    points, colors = read_ply(ply)
    assert points.shape[0] > 0.4 * 3 * 32 * 48 and colors is not None
    assert "fused 3 depth maps" in capsys.readouterr().out


def test_version_flag_prints_both_packages(capsys):
    import atvsnet
    import mvsgeom
    from atvsnet.cli import main

    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert (
        capsys.readouterr().out.strip()
        == f"atvsnet {atvsnet.__version__} (mvsgeom {mvsgeom.__version__})"
    )


def test_every_flag_is_spelled_with_hyphens():
    import argparse

    from atvsnet.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    flags = [s for name, p in sub.choices.items() for a in p._actions for s in a.option_strings]
    assert "--no-refine-intrinsics" in flags
    assert not [f for f in flags if "_" in f], [f for f in flags if "_" in f]
