"""DDP: two CPU processes (gloo) under torchrun train a couple of steps and checkpoint."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from atvsnet import checkpoint as ckpt_io


def test_torchrun_two_cpu_processes(tmp_path):
    out = tmp_path / "ddp"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           "-m", "atvsnet", "train", "--config", "tiny", "--data", "synthetic", "--stage", "1", "--steps", "2",
           "--size", "32x64", "--num-planes", "8", "--batch-size", "1", "--log-every", "1",
           "--synthetic", "num_objects=1,2", "--device", "cpu", "--no-progress", "--out", str(out)]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=240, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    ckpt = ckpt_io.load_checkpoint(out)
    assert ckpt["step"] == 2 and ckpt["train"]["world_size"] == 2
    assert ckpt["sampler"]["position"] == 2 * 1 * 2  # steps x batch x processes
    assert len(ckpt["rng"]) == 2  # every rank's RNG state
    lines = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in lines] == [1, 2]  # rank 0 alone logs
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["world_size"] == 2


@pytest.mark.slow
def test_torchrun_resume_two_processes(tmp_path):
    """A DDP run resumed under DDP continues the step count."""
    out = tmp_path / "ddp"
    base = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2", "-m", "atvsnet",
            "train", "--size", "32x64", "--num-planes", "8", "--batch-size", "1", "--log-every", "1",
            "--synthetic", "num_objects=1,2", "--device", "cpu", "--no-progress", "--out", str(out)]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    for steps, extra in ((1, []), (2, ["--resume"])):
        proc = subprocess.run(base + ["--steps", str(steps), *extra], capture_output=True, text=True, timeout=240, env=env)
        assert proc.returncode == 0, proc.stderr[-3000:]
    assert ckpt_io.load_checkpoint(out)["step"] == 2
