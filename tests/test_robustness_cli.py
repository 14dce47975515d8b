"""Probes of the run side as an adversarial user tries it: every user error is one line on stderr
with status 2 before any work; one trainer per run folder; resume refuses changed settings and
records nothing; metrics.jsonl survives kill -9 (also during a resume's rewrite) and torn lines."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import warnings
from pathlib import Path

import pytest
import torch

from atvsnet.pipelines import checkpoint as ckpt_io
from atvsnet.cli import main
from atvsnet.pipelines.rundir import LOCK, RunLockedError, lock_run
from atvsnet.pipelines.trainlog import MetricsError, keep_metrics, read_metrics
from atvsnet.pipelines.train import TrainOptions, train

ENV = {**os.environ, "OMP_NUM_THREADS": "1"}
TINY = [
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
FAST = dict(
    config="tiny",
    height=32,
    width=64,
    num_planes=8,
    batch_size=1,
    log_every=1,
    progress=False,
    synthetic={"num_objects": (1, 2)},
)


def _one_line_error(capsys, argv: list[str], *needles: str) -> str:
    assert main(argv) == 2
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert len(err.splitlines()) == 1 and err.startswith(f"atvsnet {argv[0]}: error:"), err
    for n in needles:
        assert n in err, (n, err)
    assert "Traceback" not in err and captured.out == ""  # nothing ran, nothing printed
    return err


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    torch.manual_seed(0)
    from atvsnet.nn.config import ATVSNetConfig
    from atvsnet.nn.model import ATVSNet

    model = ATVSNet(ATVSNetConfig.tiny())
    path = tmp_path_factory.mktemp("ckpt") / "tiny.pt"
    ckpt_io.save_atomic(
        {
            "format": ckpt_io.FORMAT,
            "config": ckpt_io.config_to_dict(model.config),
            "model": model.state_dict(),
            "step": 0,
            "train": {"num_planes": 8, "height": 32, "width": 64},
        },
        path,
    )
    return path


@pytest.fixture
def a_file(tmp_path) -> Path:
    f = tmp_path / "a_file"
    f.write_text("x")
    return f


# -- one-line errors, before any work -------------------------------------------------------------


@pytest.mark.parametrize(
    "argv, needles",
    [
        (["--synthetic", "foo=1"], ["--synthetic foo=1", "unknown option"]),
        (["--read", "foo=1"], ["--read foo=1", "unknown option"]),
        (["--synthetic", "photo.light=none"], ["--synthetic photo.*", "'light'"]),
        (["--synthetic", "photo.lights=0,1"], ["--synthetic photo.*", "lights"]),
        (["--synthetic", "style.photo=1"], ["--synthetic 'style.photo=1'", "photo.FIELD"]),
        (["--device", "bogus"], ["--device bogus"]),
        (["--lr", "1e30"], ["--lr", "1e+30"]),
        (["--lr", "nan"], ["--lr"]),
        (["--lr", "0"], ["--lr"]),
        (["--num-planes", "0"], ["--num-planes", "0"]),
        (["--num-planes", "12"], ["--num-planes", "12"]),
        (["--size", "abc"], ["size", "abc"]),
        (["--size", "0x64"], ["size"]),
        (["--size", "33x64"], ["32"]),
        (["--steps", "0"], ["--steps"]),
        (["--views", "1"], ["--views"]),
        (["--lr-decay", "2"], ["--lr-decay"]),
    ],
)
def test_train_user_errors(argv, needles, tmp_path, capsys):
    out = tmp_path / "run"
    _one_line_error(capsys, ["train", "--out", str(out), "--steps", "1", *argv], *needles)
    assert not out.exists()  # refused before the run folder was made


def test_train_num_planes_zero_is_not_silently_the_default(capsys, tmp_path):
    with pytest.raises(ValueError, match="--num-planes"):
        TrainOptions(num_planes=0, out=str(tmp_path))


def test_train_out_of_the_wrong_kind(a_file, capsys):
    _one_line_error(capsys, ["train", "--out", str(a_file), *TINY], str(a_file), "is a file")
    _one_line_error(
        capsys, ["train", "--out", str(a_file / "run"), *TINY], str(a_file), "is a file"
    )


def test_evaluate_user_errors(checkpoint, a_file, tmp_path, capsys):
    base = ["evaluate", "--checkpoint", str(checkpoint), "--no-progress"]
    _one_line_error(capsys, [*base, "--count", "0"], "--count", "0")
    _one_line_error(capsys, [*base, "--views", "1"], "--views")
    _one_line_error(capsys, [*base, "--num-planes", "0"], "--num-planes")
    _one_line_error(capsys, [*base, "--size", "64by96"], "64by96")
    _one_line_error(capsys, [*base, "--device", "bogus"], "--device bogus")
    _one_line_error(capsys, [*base, "--synthetic", "foo=1"], "--synthetic foo=1")
    _one_line_error(capsys, [*base, "--read", "foo=1"], "--read foo=1")
    _one_line_error(
        capsys, [*base, "--out", str(tmp_path)], str(tmp_path), "is a folder"
    )  # before evaluating
    _one_line_error(capsys, [*base, "--out", str(a_file / "m.json")], str(a_file), "is a file")


def test_predict_user_errors(checkpoint, a_file, tmp_path, capsys):
    from mvsgeom.io import write_mvsnet
    from mvsgeom.synthetic import synthetic_scene

    scene = tmp_path / "scene"
    write_mvsnet(
        scene,
        synthetic_scene(3, views=2, height=32, width=32, natural_textures=0, num_objects=(1, 2)),
    )
    base = ["predict", "--checkpoint", str(checkpoint), "--scene", str(scene), "--no-progress"]
    _one_line_error(capsys, [*base, "--out", str(a_file)], str(a_file), "is a file")
    _one_line_error(capsys, [*base, "--out", str(a_file / "pred")], str(a_file), "is a file")
    out = str(tmp_path / "pred")
    _one_line_error(capsys, [*base, "--out", out, "--read", "foo=1"], "--read foo=1")
    _one_line_error(capsys, [*base, "--out", out, "--device", "bogus"], "--device bogus")
    _one_line_error(capsys, [*base, "--out", out, "--views", "0"], "--views")
    _one_line_error(capsys, [*base, "--out", out, "--size", "x"], "size")
    assert not (tmp_path / "pred").exists()


@pytest.mark.parametrize("scenes", ["0", "-1"])
def test_demo_needs_a_scene(scenes, tmp_path, capsys):
    _one_line_error(
        capsys, ["demo", "--out", str(tmp_path / "d"), "--scenes", scenes], "--scenes", scenes
    )
    assert not (tmp_path / "d").exists()


def test_demo_and_fuse_out_of_the_wrong_kind(a_file, tmp_path, capsys):
    _one_line_error(capsys, ["demo", "--out", str(a_file)], "is a file")
    _one_line_error(
        capsys,
        ["fuse", "--pred", str(tmp_path), "--scene", str(tmp_path), "--out", str(tmp_path)],
        "is a folder",
    )


# -- one run per folder ---------------------------------------------------------------------------


def test_a_locked_run_folder_is_refused_naming_the_holder(tmp_path, capsys):
    out = tmp_path / "run"
    with lock_run(out):
        err = _one_line_error(
            capsys,
            ["train", "--out", str(out), "--steps", "1", *TINY],
            f"pid {os.getpid()}",
            socket.gethostname(),
        )
        assert "in use" in err
        assert sorted(p.name for p in out.iterdir()) == [LOCK]  # the second trainer wrote nothing
        with pytest.raises(RunLockedError):
            lock_run(out)
    assert not (out / LOCK).exists()


def test_two_processes_one_folder(tmp_path):
    """A live holder (another process) makes `atvsnet train` exit 2 at once, naming its pid; once
    the holder is killed -9 its lock is gone with it and the next trainer runs."""
    out = tmp_path / "run"
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time; from atvsnet.pipelines.rundir import lock_run; "
            f"lock = lock_run({str(out)!r}); print('locked', flush=True); time.sleep(120)",
        ],
        stdout=subprocess.PIPE,
        text=True,
        env=ENV,
    )
    try:
        assert holder.stdout.readline().strip() == "locked"
        t0 = time.perf_counter()
        proc = subprocess.run(
            [sys.executable, "-m", "atvsnet", "train", "--out", str(out), "--steps", "1", *TINY],
            capture_output=True,
            text=True,
            timeout=120,
            env=ENV,
        )
        assert proc.returncode == 2 and f"pid {holder.pid}" in proc.stderr, proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1 and time.perf_counter() - t0 < 60
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    assert (out / LOCK).exists()  # left by the killed holder, but no longer locked
    assert main(["train", "--out", str(out), "--steps", "1", *TINY]) == 0
    assert sorted(p.name for p in out.iterdir()) == [
        "checkpoint-last.pt",
        "metrics.jsonl",
        "options.json",
    ]


def test_stale_temporaries_are_removed_on_start(tmp_path):
    out = tmp_path / "run"
    train(TrainOptions(**FAST, steps=1, out=str(out)))
    stale = [
        out / ".checkpoint-last.pt.abc123.tmp",
        out / ".metrics.jsonl.xyz.tmp",
        out / ".options.json.q.tmp",
    ]
    for p in stale:
        p.write_bytes(b"half a file")
    train(TrainOptions(**FAST, steps=2, out=str(out), resume=True))
    assert sorted(p.name for p in out.iterdir()) == [
        "checkpoint-last.pt",
        "metrics.jsonl",
        "options.json",
    ]


# -- resume refuses changed settings, recording nothing ----------------------------------------------


@pytest.fixture(scope="module")
def one_step_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("resume") / "run"
    train(TrainOptions(**FAST, steps=1, out=str(out)))
    return out


def _snapshot(out: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(out.iterdir())}


@pytest.mark.parametrize(
    "change, needle",
    [
        (dict(config="paper"), "--config 'tiny' (now 'paper')"),
        (dict(overrides={"norm": "instance"}), "--set"),
        (dict(optimizer="adam"), "--optimizer 'rmsprop' (now 'adam')"),
        (dict(num_planes=16), "--num-planes 8 (now 16)"),
        (dict(height=64), "--size (height) 32 (now 64)"),
        (dict(planes="gt_minmax"), "--planes"),
        (dict(lr=1e-4), "--lr"),
        (dict(seed=3), "--seed"),
        (dict(batch_size=2), "--batch-size"),
        (dict(synthetic={"num_objects": (2, 3)}), "--synthetic"),
        (dict(augment=False), "--augment"),
        (dict(data="synthetic:val"), "--data"),
    ],
)
def test_resume_refuses_changed_settings(one_step_run, change, needle):
    before = _snapshot(one_step_run)
    with pytest.raises(ValueError, match="other settings") as e:
        train(TrainOptions(**{**FAST, **change}, steps=2, out=str(one_step_run), resume=True))
    assert needle in str(e.value) and "\n" not in str(e.value)
    assert (
        _snapshot(one_step_run) == before
    )  # options.json, metrics.jsonl, checkpoint untouched; lock gone


def test_resume_into_stage_2_is_refused_naming_the_stage(one_step_run):
    with pytest.raises(ValueError, match="--stage 1 \\(now 2\\)"):
        train(
            TrainOptions(
                **FAST, stage=2, init="tiny-synthetic", steps=2, out=str(one_step_run), resume=True
            )
        )


def test_resume_refusal_through_the_cli(one_step_run, capsys):
    before = _snapshot(one_step_run)
    _one_line_error(
        capsys,
        [
            "train",
            "--out",
            str(one_step_run),
            "--resume",
            "--steps",
            "2",
            "--config",
            "paper",
            "--log-every",
            "1",
            *TINY,
        ],
        "--config 'tiny' (now 'paper')",
    )
    assert _snapshot(one_step_run) == before


def test_resume_may_change_the_step_count_and_logging(one_step_run, tmp_path):
    import shutil

    out = tmp_path / "run"
    shutil.copytree(one_step_run, out)
    summary = train(
        TrainOptions(
            **{**FAST, "log_every": 2}, steps=2, checkpoint_every=5, out=str(out), resume=True
        )
    )
    assert summary["steps"] == 2 and [r["step"] for r in read_metrics(out / "metrics.jsonl")] == [
        1,
        2,
    ]


# -- metrics.jsonl: torn lines, corrupt lines, kill -9 -------------------------------------------------


def test_a_torn_last_line_is_dropped_with_a_warning(tmp_path):
    out = tmp_path / "run"
    train(TrainOptions(**FAST, steps=2, out=str(out)))
    with open(out / "metrics.jsonl", "a") as f:
        f.write('{"step": 3, "loss": 0.')  # killed in the middle of a write
    with pytest.warns(UserWarning, match="torn last line"):
        train(TrainOptions(**FAST, steps=3, out=str(out), resume=True))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert [r["step"] for r in read_metrics(out / "metrics.jsonl")] == [1, 2, 3]


def test_a_corrupt_line_is_an_error_naming_file_and_line(tmp_path, capsys):
    out = tmp_path / "run"
    train(TrainOptions(**FAST, steps=2, out=str(out)))
    path = out / "metrics.jsonl"
    lines = path.read_text().splitlines()
    path.write_text(lines[0] + "\n" + "garbage\n" + lines[1] + "\n")
    with pytest.raises(MetricsError, match=f"{path} line 2"):
        read_metrics(path)
    before = path.read_bytes()
    _one_line_error(
        capsys,
        ["train", "--out", str(out), "--resume", "--steps", "3", "--log-every", "1", *TINY],
        str(path),
        "line 2",
    )
    assert path.read_bytes() == before


def _write_metrics(path: Path, steps: range) -> None:
    with open(path, "a") as f:
        f.write(
            "".join(
                json.dumps({"step": s, "loss": 1.0 / s, "note": "x" * 60}) + "\n" for s in steps
            )
        )


def _kill_when_rewriting(cmd: list[str], folder: Path, timeout: float = 120.0) -> bool:
    """Run ``cmd``; kill -9 it the moment a temporary metrics file appears. True if it was caught."""
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=ENV)
    t0, caught = time.perf_counter(), False
    while proc.poll() is None and time.perf_counter() - t0 < timeout:
        if any(folder.glob(".metrics.jsonl.*.tmp")):
            caught = True
            break
        time.sleep(0.0005)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    return caught


def test_kill_during_the_metrics_rewrite_never_loses_lines(tmp_path):
    """keep_metrics in a subprocess, killed -9 while it writes the kept lines: the file holds the
    old lines or the kept ones, never less."""
    path = tmp_path / "metrics.jsonl"
    _write_metrics(path, range(1, 100_001))
    original = path.read_bytes()
    script = (
        f"from atvsnet.pipelines.trainlog import keep_metrics; keep_metrics({str(path)!r}, 50_000)"
    )
    caught = 0
    for _ in range(2):
        caught += _kill_when_rewriting([sys.executable, "-c", script], tmp_path)
        text = path.read_bytes()
        assert text == original or text == original[: len(text)] and text.count(b"\n") == 50_000
        path.write_bytes(original)
    assert caught, "the kill never landed during the rewrite"
    assert keep_metrics(path, 50_000) == 50_000 and read_metrics(path)[-1]["step"] == 50_000


def test_kill_during_a_resume_never_empties_metrics(tmp_path):
    """`atvsnet train --resume` of a run whose crashed successor logged 150K lines past its
    checkpoint, killed -9 while it rewrites metrics.jsonl: the first lines survive, and the next
    resume completes with exactly the steps 1..3."""
    out = tmp_path / "run"
    train(TrainOptions(**FAST, steps=2, out=str(out)))
    path = out / "metrics.jsonl"
    kept = path.read_bytes()
    _write_metrics(path, range(3, 150_003))
    cmd = [
        sys.executable,
        "-m",
        "atvsnet",
        "train",
        "--out",
        str(out),
        "--resume",
        "--steps",
        "3",
        "--log-every",
        "1",
        *TINY,
    ]
    caught = False
    for _ in range(
        2
    ):  # the rewrite of ~18 MB takes a fraction of a second: watch for it twice at most
        caught = _kill_when_rewriting(cmd, out)
        text = path.read_bytes()
        assert text.startswith(kept) and len(text) >= len(kept)
        read_metrics(path)  # parses: no corrupt line
        if caught:
            break
    assert caught, "the kill never landed during the rewrite"
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=180, env=ENV)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert [r["step"] for r in read_metrics(path)] == [1, 2, 3]
    assert not list(out.glob(".*.tmp")) and not (out / LOCK).exists()


def test_resume_is_bit_identical(tmp_path):
    """2 steps, then --resume to 4 (through the plain-data checkpoint): the same losses, weights
    and optimizer state as 4 steps in one go, to the last bit."""
    straight, split = tmp_path / "straight", tmp_path / "split"
    train(TrainOptions(**FAST, steps=4, out=str(straight)))
    train(TrainOptions(**FAST, steps=2, out=str(split)))
    train(TrainOptions(**FAST, steps=4, out=str(split), resume=True))
    assert read_metrics(straight / "metrics.jsonl") != []
    assert [r["loss"] for r in read_metrics(straight / "metrics.jsonl")] == [
        r["loss"] for r in read_metrics(split / "metrics.jsonl")
    ]
    a, b = ckpt_io.load_checkpoint(straight), ckpt_io.load_checkpoint(split)
    assert all(torch.equal(a["model"][k], b["model"][k]) for k in a["model"])
    sa, sb = a["optimizer"]["state"], b["optimizer"]["state"]
    assert sa.keys() == sb.keys() and all(
        torch.equal(sa[i][k], sb[i][k]) for i in sa for k in sa[i]
    )


def test_a_refused_fresh_run_leaves_no_folder(tmp_path, capsys):
    out = tmp_path / "run"
    _one_line_error(
        capsys, ["train", "--stage", "2", "--out", str(out), "--steps", "1", *TINY], "--init"
    )
    assert not out.exists()
