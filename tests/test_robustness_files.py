"""Issue 23, files family: a run lock never written through a link, pair files that name their
line, and sample folders written whole (docs/cli.md, "Files and folders")."""

from __future__ import annotations

import os
import socket

import pytest
import torch

from mvsgeom.io import SceneFormatError, read_scene, write_mvsnet
from mvsgeom.io.mvsnet import read_pair
import atvsnet.pipelines.rundir as rundir
from atvsnet.pipelines.rundir import LOCK, lock_run

PRECIOUS = "precious data\n"


# -- the run lock ----------------------------------------------------------------------------------


def _refused(folder, *needles):
    with pytest.raises(ValueError) as e:
        lock_run(folder)
    assert isinstance(e.value, getattr(rundir, "RunFolderError", ValueError))
    msg = str(e.value)
    assert str(folder) in msg and all(n in msg for n in needles), msg
    return msg


def test_lock_symlink_to_a_file_is_refused_and_the_file_untouched(tmp_path):
    run, victim = tmp_path / "R", tmp_path / "SOMEFILE"
    run.mkdir()
    victim.write_text(PRECIOUS)
    (run / LOCK).symlink_to(victim)
    _refused(run, "symlink")
    assert victim.read_text() == PRECIOUS and (run / LOCK).is_symlink()


def test_lock_dangling_symlink_creates_nothing(tmp_path):
    run = tmp_path / "R"
    run.mkdir()
    target = tmp_path / "would-be-created"
    (run / LOCK).symlink_to(target)
    _refused(run, "symlink")
    assert not target.exists()


def test_lock_symlink_to_a_folder_is_refused(tmp_path):
    run, other = tmp_path / "R", tmp_path / "other"
    run.mkdir()
    other.mkdir()
    (run / LOCK).symlink_to(other)
    _refused(run, "symlink")
    assert list(other.iterdir()) == []


def test_lock_that_is_a_folder_is_a_clear_error(tmp_path):
    run = tmp_path / "R"
    (run / LOCK).mkdir(parents=True)
    _refused(run, "is a folder")


def test_lock_hard_linked_to_another_file_is_refused(tmp_path):
    run, victim = tmp_path / "R", tmp_path / "SOMEFILE"
    run.mkdir()
    victim.write_text(PRECIOUS)
    os.link(victim, run / LOCK)
    _refused(run, "hard links")
    assert victim.read_text() == PRECIOUS


def test_lock_that_is_a_fifo_is_refused_without_blocking(tmp_path):
    run = tmp_path / "R"
    run.mkdir()
    os.mkfifo(run / LOCK)
    _refused(run, "not a plain file")


def test_a_stale_lock_file_of_a_dead_run_is_taken_over(tmp_path):
    run = tmp_path / "R"
    run.mkdir()
    (run / LOCK).write_text("pid 999999 on host gone\n")
    with lock_run(run):
        assert (run / LOCK).read_text() == f"pid {os.getpid()} on host {socket.gethostname()}\n"
    assert not (run / LOCK).exists()


def test_train_with_a_symlinked_lock_exits_2_and_overwrites_nothing(tmp_path, capsys):
    from atvsnet.cli import main

    run, victim = tmp_path / "R", tmp_path / "SOMEFILE"
    run.mkdir()
    victim.write_text(PRECIOUS)
    (run / LOCK).symlink_to(victim)
    argv = [
        "train",
        "--out",
        str(run),
        "--steps",
        "1",
        "--size",
        "32x64",
        "--num-planes",
        "8",
        "--batch-size",
        "1",
        "--synthetic",
        "num_objects=1,2",
        "--no-progress",
    ]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "symlink" in err and "Traceback" not in err, err
    assert victim.read_text() == PRECIOUS


# -- pair.txt --------------------------------------------------------------------------------------

PAIRS = {
    "own source": ("1\n0\n1 0 9.0\n", "line 3: view 0 is listed as its own source"),
    "own source, second view": (
        "2\n0\n1 1 5.0\n1\n2 0 4.0 1 3.0\n",
        "line 5: view 1 is listed as its own source",
    ),
    "source twice": (
        "2\n0\n2 1 5.0 1 4.0\n1\n1 0 3.0\n",
        "line 3: source 1 is listed twice for view 0",
    ),
    "negative source": ("2\n0\n1 -1 5.0\n1\n0\n", "line 3: source id of view 0 -1 is negative"),
    "float id": ("2\n0\n1 1.5 5.0\n1\n0\n", "line 3: source id of view 0 '1.5' is not an integer"),
    "nan score": ("2\n0\n1 1 nan\n1\n0\n", "line 3: non-finite score"),
    "word score": ("2\n0\n1 1 high\n1\n0\n", "line 3: score 'high' of view 0 is not a number"),
    "trailing tokens": ("1\n0\n1 1 5.0\n7 7\n", "line 4: 2 unexpected tokens"),
}


@pytest.mark.parametrize("case", list(PAIRS))
def test_read_pair_names_the_file_and_line(tmp_path, case):
    text, needle = PAIRS[case]
    path = tmp_path / "pair.txt"
    path.write_text(text)
    with pytest.raises(SceneFormatError) as e:
        read_pair(path)
    assert str(e.value).startswith(f"{path}: ") and needle in str(e.value), str(e.value)


def test_read_pair_still_reads_a_good_file(tmp_path):
    path = tmp_path / "pair.txt"
    path.write_text("2\n0\n1 1 5.0\n1\n1 0 5.0\n")
    assert read_pair(path) == {0: [(1, 5.0)], 1: [(0, 5.0)]}


def test_read_scene_refuses_a_scene_whose_pair_lists_a_view_as_its_own_source(tmp_path):
    from mvsgeom.synthetic import synthetic_scene

    scene = tmp_path / "scene"
    write_mvsnet(
        scene,
        synthetic_scene(1, views=2, height=16, width=16, natural_textures=0, num_objects=(1, 1)),
    )
    (scene / "pair.txt").write_text("2\n0\n1 0 9.0\n1\n1 0 9.0\n")
    with pytest.raises(SceneFormatError, match="view 0 is listed as its own source"):
        read_scene(scene, views=["0"])


# -- sample folders --------------------------------------------------------------------------------


def _check(out, **kw):
    from atvsnet.pipelines.sample import check_sample

    return check_sample(out, **kw)


def test_write_sample_refuses_a_non_empty_folder_and_touches_nothing(tmp_path):
    from atvsnet.pipelines.sample import write_sample

    out = tmp_path / "D"
    write_sample(out, views=2, height=16, width=16, seed=1)
    before = {p: p.stat().st_mtime_ns for p in out.rglob("*")}
    with pytest.raises(ValueError, match=r"^--out .*D: is not empty"):
        write_sample(out, views=3, height=16, width=16, seed=4)
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*")} == before
    assert len(list((out / "photos").glob("*.jpg"))) == 2


def test_write_sample_into_an_empty_existing_folder(tmp_path):
    from atvsnet.pipelines.sample import write_sample

    info = write_sample(tmp_path, views=2, height=16, width=16)
    assert len(list((tmp_path / "photos").glob("*.jpg"))) == 2 and info["views"] == 2


@pytest.mark.parametrize(
    "kw, pattern",
    [
        (dict(views=2.5), r"^--views must be an int >= 2, got 2.5"),
        (dict(views=True), r"^--views must be an int >= 2, got True"),
        (dict(views=1), r"^--views must be an int >= 2"),
        (dict(seed=-1), r"^--seed must be an int >= 0, got -1"),
        (dict(height=7, width=8), r"^--size must be at least 8x8, got 7x8"),
        (
            dict(height=30000, width=30000),
            r"^--size / --views: rendering 12 views of 30000x30000 needs about .*TiB",
        ),
        (
            dict(views=10**7, height=64, width=64),
            r"^--size / --views: rendering 10000000 views of 64x64 needs about",
        ),
        (dict(jpeg_quality=0), r"^jpeg_quality must be an int >= 1"),
    ],
)
def test_check_sample_refuses_by_flag(tmp_path, kw, pattern):
    with pytest.raises(ValueError, match=pattern):
        _check(tmp_path / "new", **kw)
    assert not (tmp_path / "new").exists()


def test_check_sample_refuses_a_file_as_out(tmp_path):
    f = tmp_path / "f"
    f.write_text("x")
    with pytest.raises(ValueError, match="is a file"):
        _check(f)


def test_three_hundred_views_render_and_keep_the_views_that_fit():
    """Views drawn outside the room are drawn again, the others stay as a smaller scene has them."""
    from mvsgeom.synthetic import synthetic_scene
    from atvsnet.pipelines.sample import SAMPLE_OPTIONS

    many = synthetic_scene(3, views=300, height=16, width=16, dtype=torch.float64, **SAMPLE_OPTIONS)
    few = synthetic_scene(3, views=12, height=16, width=16, dtype=torch.float64, **SAMPLE_OPTIONS)
    assert torch.isfinite(many.depth).all() and (many.depth > 0).all()
    # (the images depend on every view: textures are band-limited for the worst footprint of all views)
    assert torch.equal(many.cam_T_world[:12], few.cam_T_world) and torch.equal(
        many.depth[:12], few.depth
    )


def test_check_sample_refuses_a_dangling_symlink_as_out(tmp_path):
    (tmp_path / "dangling").symlink_to(tmp_path / "nowhere")
    with pytest.raises(ValueError, match="dangling symlink"):
        _check(tmp_path / "dangling")
    assert not (tmp_path / "nowhere").exists()


def test_sample_cli_refuses_a_dangling_symlink_with_one_line(tmp_path, capsys):
    from atvsnet.cli import main

    (tmp_path / "dangling").symlink_to(tmp_path / "nowhere")
    assert (
        main(["sample", "--out", str(tmp_path / "dangling"), "--size", "8x8", "--views", "2"]) == 2
    )
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "dangling symlink" in err
