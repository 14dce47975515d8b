"""Refusals and failures of a resumed training run touch nothing the user saved (issue cases:
a checkpoint with a negative step emptied metrics.jsonl; NaN optimizer state overwrote the last
good checkpoint with non-finite weights)."""

from __future__ import annotations

import pytest
import torch

from atvsnet.pipelines import checkpoint as ckpt_io
from atvsnet.pipelines.options import TrainOptions
from atvsnet.pipelines.train import train

FAST = dict(
    config="tiny",
    height=32,
    width=64,
    num_planes=8,
    batch_size=1,
    log_every=1,
    progress=False,
    precision="fp32",
    synthetic={"num_objects": (1, 2)},
)


@pytest.fixture()
def run(tmp_path):
    out = tmp_path / "run"
    train(TrainOptions(**FAST, steps=2, out=str(out)))
    return out


def _poison(run, edit) -> bytes:
    state = ckpt_io.load_checkpoint(run / ckpt_io.LAST)
    edit(state)
    state.pop("path", None)
    ckpt_io.save_atomic(state, run / ckpt_io.LAST)
    return (run / ckpt_io.LAST).read_bytes()


@pytest.mark.parametrize("step", [-3, 2.5])
def test_a_bad_step_is_refused_and_the_metrics_stay(run, step):
    metrics = (run / "metrics.jsonl").read_bytes()
    saved = _poison(run, lambda s: s.update(step=step))
    with pytest.raises(ckpt_io.CheckpointError, match="step must be an int >= 0"):
        train(TrainOptions(**FAST, steps=4, out=str(run), resume=True))
    assert (run / "metrics.jsonl").read_bytes() == metrics and metrics.count(b"\n") == 2
    assert (run / ckpt_io.LAST).read_bytes() == saved


def test_non_finite_optimizer_state_never_overwrites_the_checkpoint(run):
    def nan_state(s):
        for per_param in s["optimizer"]["state"].values():
            for k, v in per_param.items():
                if torch.is_tensor(v) and v.is_floating_point() and v.ndim:
                    v.fill_(float("nan"))

    saved = _poison(run, nan_state)
    with pytest.raises(FloatingPointError, match="non-finite"):
        train(TrainOptions(**FAST, steps=6, checkpoint_every=1, out=str(run), resume=True))
    assert (run / ckpt_io.LAST).read_bytes() == saved  # the step-2 state, as it was
    model = ckpt_io.load_checkpoint(run / ckpt_io.LAST)["model"]
    assert all(torch.isfinite(v).all() for v in model.values() if v.is_floating_point())


@pytest.mark.parametrize("cls, kw", [("TrainOptions", {"out": "x"}), ("ReconstructOptions", {})])
def test_num_planes_has_an_upper_bound_before_any_work(cls, kw):
    """``--num-planes 100000`` is refused by the option check, naming the flag and the bound,
    before a single volume is allocated (it was an allocator traceback)."""
    from atvsnet.pipelines import options
    from atvsnet.pipelines.checkpoint import MAX_PLANES

    with pytest.raises(ValueError, match=f"--num-planes must be at most {MAX_PLANES}, got 100000"):
        getattr(options, cls)(num_planes=100000, **kw)
    getattr(options, cls)(num_planes=MAX_PLANES, **kw)  # the bound itself is fine
