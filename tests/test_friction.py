"""First-run friction points, each checked: hints in errors, errors before progress bars, fuse on two views."""

from __future__ import annotations

import pytest

from atvsnet.cli import main
from mvsgeom.io import write_mvsnet, write_pfm
from mvsgeom.synthetic import synthetic_scene


@pytest.fixture(scope="module")
def scene_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("scene")
    write_mvsnet(
        d, synthetic_scene(0, views=2, height=32, width=64, natural_textures=0).replace(extras={})
    )
    return d


def test_no_camera_depth_range_suggests_planes(tmp_path, capsys):
    d = tmp_path / "norange"
    s = synthetic_scene(0, views=2, height=32, width=64, natural_textures=0)
    write_mvsnet(d, s.replace(disparity_range=None, extras={}))
    rc = main(
        [
            "predict",
            "--checkpoint",
            "tiny-synthetic",
            "--scene",
            str(d),
            "--views",
            "2",
            "--out",
            str(tmp_path / "p"),
            "--no-progress",
        ]
    )
    err = capsys.readouterr().err
    assert rc == 2 and "no camera depth range" in err and "--planes" in err


@pytest.mark.parametrize("command", ["predict", "evaluate"])
def test_bad_size_fails_before_any_progress_bar(command, scene_dir, tmp_path, capsys):
    args = ["--checkpoint", "tiny-synthetic", "--views", "2", "--size", "100x100"]
    if command == "predict":
        args += ["--scene", str(scene_dir), "--out", str(tmp_path / "p")]
    else:
        args += ["--data", "synthetic", "--count", "1"]
    rc = main([command, *args])
    err = capsys.readouterr().err
    assert rc == 2 and "multiples of 32" in err
    assert "view/s" not in err and "it/s" not in err and "%|" not in err  # no tqdm bar was drawn
    assert not (tmp_path / "p" / "depth").exists() or not any((tmp_path / "p" / "depth").iterdir())


def test_fuse_on_two_views_is_not_silently_empty(scene_dir, tmp_path, capsys):
    from mvsgeom.io import read_mvsnet

    s = read_mvsnet(scene_dir)
    for i, n in enumerate(s.names):
        write_pfm(tmp_path / "pred" / "depth" / f"{n}.pfm", s.depth[i, 0].numpy())
    with pytest.warns(UserWarning, match="min_consistent=1"):
        rc = main(
            [
                "fuse",
                "--pred",
                str(tmp_path / "pred"),
                "--scene",
                str(scene_dir),
                "--out",
                str(tmp_path / "c.ply"),
            ]
        )
    out = capsys.readouterr().out
    assert rc == 0 and "into 0 points" not in out and "rejections:" in out and "pair_depth" in out


def test_predict_without_checkpoint_uses_the_shipped_default(scene_dir, tmp_path):
    """``--checkpoint`` left out is ``atvsnet.weights.DEFAULT``: the same depth maps, bit for bit."""
    from atvsnet import weights
    from mvsgeom.io import read_pfm

    common = ["--scene", str(scene_dir), "--views", "2", "--no-progress"]
    assert main(["predict", *common, "--out", str(tmp_path / "default")]) == 0
    assert (
        main(
            ["predict", *common, "--checkpoint", weights.DEFAULT, "--out", str(tmp_path / "named")]
        )
        == 0
    )
    names = sorted(p.name for p in (tmp_path / "named" / "depth").glob("*.pfm"))
    assert names and names == sorted(p.name for p in (tmp_path / "default" / "depth").glob("*.pfm"))
    for n in names:
        assert (
            read_pfm(tmp_path / "default" / "depth" / n)
            == read_pfm(tmp_path / "named" / "depth" / n)
        ).all()
