"""DDP: two CPU processes (gloo) under torchrun train a couple of steps and checkpoint."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from atvsnet.pipelines import checkpoint as ckpt_io


def test_torchrun_two_cpu_processes(tmp_path):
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
        "--log-every",
        "1",
        "--synthetic",
        "num_objects=1,2",
        "--device",
        "cpu",
        "--no-progress",
        "--out",
        str(out),
    ]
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
    base = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nproc_per_node",
        "2",
        "-m",
        "atvsnet",
        "train",
        "--size",
        "32x64",
        "--num-planes",
        "8",
        "--batch-size",
        "1",
        "--log-every",
        "1",
        "--synthetic",
        "num_objects=1,2",
        "--device",
        "cpu",
        "--no-progress",
        "--out",
        str(out),
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    for steps, extra in ((1, []), (2, ["--resume"])):
        proc = subprocess.run(
            base + ["--steps", str(steps), *extra],
            capture_output=True,
            text=True,
            timeout=240,
            env=env,
        )
        assert proc.returncode == 0, proc.stderr[-3000:]
    assert ckpt_io.load_checkpoint(out)["step"] == 2


def test_ddp_gets_gradients_in_the_parameters_strides(tmp_path):
    """No "Grad strides do not match bucket view strides" warning: the CPU weight gradient of a 1x1
    convolution can come back with other strides on its size-1 dimensions (seen at B = 2, V = 2);
    match_grad_strides puts every gradient into its parameter's strides, values unchanged."""
    import warnings

    import torch
    import torch.distributed as dist

    from atvsnet.nn.config import ATVSNetConfig
    from atvsnet.pipelines.data import collate
    from atvsnet.pipelines.distributed import match_grad_strides
    from atvsnet.nn.loss import atvsnet_loss
    from atvsnet.nn.model import ATVSNet
    from mvsgeom.synthetic import synthetic_scene

    batch = collate(
        [synthetic_scene(i, views=2, height=64, width=96, natural_textures=0) for i in range(2)], 32
    )

    def grads(model):
        out = model(batch.images, batch.K, batch.cam_T_world, batch.planes, intermediates=True)
        atvsnet_loss(out, batch.disparity, intermediate=True).backward()

    torch.manual_seed(0)
    plain = ATVSNet(ATVSNetConfig.tiny()).train()
    torch.manual_seed(0)
    model = ATVSNet(ATVSNetConfig.tiny()).train()
    grads(plain)
    dist.init_process_group(
        "gloo", init_method=f"file://{tmp_path / 'store'}", rank=0, world_size=1
    )
    try:
        net = torch.nn.parallel.DistributedDataParallel(
            match_grad_strides(model), find_unused_parameters=True
        )
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            grads(net)
    finally:
        dist.destroy_process_group()
    assert not [w for w in caught if "strides" in str(w.message)], [
        str(w.message)[:200] for w in caught
    ]
    for (name, p), q in zip(model.named_parameters(), plain.parameters()):
        if q.grad is None:
            continue
        assert p.grad.stride() == p.stride(), name
        torch.testing.assert_close(p.grad, q.grad, rtol=1e-5, atol=1e-7, msg=name)


def test_torchrun_reconstruct_splits_views_and_fuses_once(tmp_path):
    """Two gloo ranks: every depth map is written, rank 0 fuses, and the cloud is byte for byte
    the one a single process makes."""
    from mvsgeom.io import write_mvsnet
    from mvsgeom.synthetic import synthetic_scene

    scene = tmp_path / "scene"
    write_mvsnet(scene, synthetic_scene(2, views=5, height=64, width=96, natural_textures=0))
    args = [
        "-m",
        "atvsnet",
        "reconstruct",
        str(scene / "images"),
        "--cameras",
        str(scene),
        "--num-planes",
        "16",
        "--device",
        "cpu",
        "--no-progress",
        "--out",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    runs = {
        "ddp": [
            sys.executable,
            "-m",
            "torch.distributed.run",
            "--standalone",
            "--nproc_per_node",
            "2",
            *args,
        ],
        "one": [sys.executable, *args],
    }
    for name, cmd in runs.items():
        proc = subprocess.run(
            cmd + [str(tmp_path / name)], capture_output=True, text=True, timeout=240, env=env
        )
        assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads((tmp_path / "ddp" / "reconstruct.json").read_text())
    assert (
        summary["depth_maps"]["world_size"] == 2 and summary["depth_maps"]["computed"] == 3
    )  # views 0, 2, 4
    assert sorted(p.name for p in (tmp_path / "ddp" / "depth").glob("*.pfm")) == [
        f"{i:08d}.pfm" for i in range(5)
    ]
    assert (tmp_path / "ddp" / "fused.ply").read_bytes() == (
        tmp_path / "one" / "fused.ply"
    ).read_bytes()
