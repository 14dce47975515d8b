"""Issue 23, command-line family: sizes that cannot fit are refused before any allocation with the
estimate and the flag, `sample` writes whole folders, and an allocator failure past the
estimates is still one line (docs/cli.md, "Size limits")."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

import atvsnet.cli
from atvsnet.cli import main


def _one_line_error(capsys, argv: list[str], *needles: str) -> str:
    assert main(argv) == 2
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert len(err.splitlines()) == 1 and err.startswith(f"atvsnet {argv[0]}: error:"), err
    assert "Traceback" not in err and all(n in err for n in needles), err
    return err


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> Path:
    from mvsgeom.io import write_mvsnet
    from mvsgeom.synthetic import synthetic_scene

    path = tmp_path_factory.mktemp("scene") / "scene"
    write_mvsnet(
        path,
        synthetic_scene(3, views=2, height=32, width=64, natural_textures=0, num_objects=(1, 2)),
    )
    return path


# -- sample ---------------------------------------------------------------------------------------


def test_sample_30000_squared_is_refused_with_the_estimate(tmp_path, capsys):
    out = tmp_path / "s"
    _one_line_error(
        capsys,
        ["sample", "--out", str(out), "--size", "30000x30000"],
        "--size",
        "needs about",
        "TiB",
    )
    assert not out.exists()


def test_sample_into_a_non_empty_folder_is_refused_and_keeps_the_old_sample(tmp_path, capsys):
    out = tmp_path / "D"
    assert main(["sample", "--out", str(out), "--views", "3", "--size", "16x16"]) == 0
    capsys.readouterr()
    before = sorted(p.name for p in (out / "photos").iterdir())
    _one_line_error(
        capsys,
        ["sample", "--out", str(out), "--views", "2", "--seed", "4", "--size", "16x16"],
        "is not empty",
    )
    assert (
        sorted(p.name for p in (out / "photos").iterdir())
        == before
        == [f"view_{i:03d}.jpg" for i in range(3)]
    )


@pytest.mark.parametrize(
    "argv, needles",
    [
        (["--views", "1"], ["--views"]),
        (["--views", "0"], ["--views"]),
        (["--seed", "-2"], ["--seed"]),
        (["--size", "4x4"], ["--size", "8x8"]),
        (["--size", "16x16", "--views", "100000000"], ["needs about"]),
    ],
)
def test_sample_user_errors(tmp_path, capsys, argv, needles):
    out = tmp_path / "s"
    _one_line_error(capsys, ["sample", "--out", str(out), *argv], *needles)
    assert not out.exists()


def test_sample_300_views_at_16x16_works(tmp_path, capsys):
    out = tmp_path / "many"
    assert main(["sample", "--out", str(out), "--views", "300", "--size", "16x16"]) == 0
    assert len(list((out / "photos").glob("*.jpg"))) == 300
    from mvsgeom.io import read_scene

    s = read_scene(out / "scene", views=["00000000", "00000074", "00000110"])
    assert torch.isfinite(s.depth).all() and (s.depth > 0).all()


# -- the plane count ------------------------------------------------------------------------------


@pytest.mark.parametrize("command", ["evaluate", "predict", "adapt"])
def test_num_planes_100000_is_refused_by_flag(command, scene, tmp_path, capsys):
    extra = [] if command == "evaluate" else ["--scene", str(scene), "--out", str(tmp_path / "o")]
    _one_line_error(
        capsys, [command, "--num-planes", "100000", "--no-progress", *extra], "--num-planes", "4096"
    )


def test_evaluate_planes_that_do_not_fit_are_refused_with_the_estimate(capsys):
    _one_line_error(
        capsys,
        [
            "evaluate",
            "--checkpoint",
            "tiny-synthetic",
            "--num-planes",
            "4096",
            "--size",
            "8192x8192",
            "--count",
            "1",
            "--no-progress",
        ],
        "--num-planes 4096",
        "needs about",
    )


def test_predict_planes_that_do_not_fit_are_refused_with_the_estimate(scene, tmp_path, capsys):
    out = tmp_path / "p"
    _one_line_error(
        capsys,
        [
            "predict",
            "--checkpoint",
            "tiny-synthetic",
            "--scene",
            str(scene),
            "--out",
            str(out),
            "--num-planes",
            "4096",
            "--size",
            "8192x8192",
            "--no-progress",
        ],
        "--num-planes 4096",
        "needs about",
    )
    assert not (out / "depth").exists()


def test_planes_memory_check_passes_what_fits():
    from atvsnet.nn.config import ATVSNetConfig
    from atvsnet.pipelines.predict import check_planes_memory

    check_planes_memory(
        ATVSNetConfig.tiny(), num_planes=32, size=(64, 96), views=3
    )  # a few MiB: no error


# -- an allocator failure past the estimates ----------------------------------------------------------


@pytest.mark.parametrize(
    "error",
    [
        RuntimeError(
            "[enforce fail at alloc_cpu.cpp:121] DefaultCPUAllocator: not enough "
            "memory: you tried to allocate 4000000000000 bytes."
        ),
        torch.OutOfMemoryError("CUDA out of memory. Tried to allocate 20.00 GiB"),
        MemoryError(),
    ],
)
def test_an_allocation_failure_is_one_line(monkeypatch, tmp_path, capsys, error):
    def fail(*args, **kwargs):
        raise error

    monkeypatch.setattr(atvsnet.cli, "write_sample", fail)
    _one_line_error(
        capsys,
        ["sample", "--out", str(tmp_path / "s"), "--size", "16x16"],
        "out of memory",
        "--size",
    )


def test_another_runtime_error_is_not_swallowed(monkeypatch, tmp_path):
    def fail(*args, **kwargs):
        raise RuntimeError("a genuine bug")

    monkeypatch.setattr(atvsnet.cli, "write_sample", fail)
    with pytest.raises(RuntimeError, match="a genuine bug"):
        main(["sample", "--out", str(tmp_path / "s"), "--size", "16x16"])


def test_synthetic_scene_too_large_to_render_is_refused_before_rendering():
    from mvsgeom.synthetic import synthetic_scene

    with pytest.raises(
        ValueError,
        match=r"^synthetic_scene\(views, height, width\): rendering 2 views of "
        r"30000x30000 needs about .*TiB",
    ):
        synthetic_scene(0, views=2, height=30000, width=30000, natural_textures=0)


def test_evaluate_on_synthetic_scenes_too_large_to_render_is_one_line(capsys):
    _one_line_error(
        capsys,
        [
            "evaluate",
            "--baseline",
            "median",
            "--size",
            "30016x30016",
            "--count",
            "1",
            "--no-progress",
        ],
        "rendering 2 views of 30016x30016",
        "needs about",
    )
