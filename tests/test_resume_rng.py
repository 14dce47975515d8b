"""``--resume`` restores the torch / numpy / python RNG states saved in the checkpoint."""

from __future__ import annotations

import random

import numpy as np
import torch

import atvsnet.pipelines.train
from atvsnet.pipelines import checkpoint as ckpt_io
from atvsnet.pipelines.train import TrainOptions, train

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


def test_resume_restores_the_saved_rng_states(tmp_path, monkeypatch):
    """The states right after the restore (before the data loader draws its seed) equal the saved."""
    restored = []
    original = atvsnet.pipelines.train._set_rng_state

    def spy(*args, **kwargs):
        original(*args, **kwargs)
        restored.append((torch.get_rng_state(), np.random.get_state(), random.getstate()))

    monkeypatch.setattr(atvsnet.pipelines.train, "_set_rng_state", spy)
    out = tmp_path / "run"
    train(TrainOptions(**FAST, steps=1, out=str(out)))
    # the states in the checkpoint made distinct from anything a fresh run would seed
    state = ckpt_io.load_checkpoint(out / ckpt_io.LAST)
    torch.manual_seed(777)
    np.random.seed(777)
    np.random.rand(3)  # a numpy state mid-stream
    random.seed(777)
    state["rng"] = [
        atvsnet.pipelines.train._rng_state(torch.device("cpu"))
    ]  # the checkpoint's plain-data layout
    ckpt_io.save_atomic(state, out / ckpt_io.LAST)
    saved = ckpt_io.load_checkpoint(out / ckpt_io.LAST)["rng"][0]
    # scramble every generator, then resume a run that has no step left: only the restore runs
    torch.manual_seed(12345)
    np.random.seed(12345)
    random.seed(12345)
    train(TrainOptions(**FAST, steps=1, out=str(out), resume=True))
    assert len(restored) == 1, "--resume did not restore the RNG states"
    torch_now, numpy_now, python_now = restored[0]
    assert torch.equal(torch_now, torch.as_tensor(saved["torch"]))
    n = saved["numpy"]
    assert numpy_now[0] == n["name"] and np.array_equal(
        numpy_now[1], np.asarray(n["keys"], dtype=np.uint32)
    )
    assert tuple(numpy_now[2:]) == (n["pos"], n["has_gauss"], n["cached_gaussian"])
    version, internal, gauss = saved["python"]
    assert python_now == (version, tuple(internal), gauss)
    assert not torch.equal(
        torch_now, torch.manual_seed(12345).get_state()
    )  # the saved state is a distinct one
