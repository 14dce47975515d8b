"""Training: stage 1 (the two-view network from scratch) and stage 2 (the aggregation modules).

Paper Sec. 6.2: stage 1 trains ``ATVSNet`` with V = 2 (both aggregations are the identity) with
``L = 0.8 l(d^R) + 0.2 l(d^1) + 0.3 l(d^2) + 0.5 l(d^3)``; stage 2 starts from the stage-1
weights, freezes everything but AAM1 and AAM2 (``atvsnet.freeze.freeze_two_view``), uses V = 3
and ``L = 0.8 l(d^R)``. RMSProp, ``lr = 1e-3 x 0.9`` every 10K steps (``atvsnet.schedule``).

Reproducibility and resuming: the samples of step ``s`` are a pure function of ``(seed, s,
rank)`` (sample index ``(s * world_size + rank) * batch + j``; augmentation seeded by
``(seed, index)``), so the sampler's position is the step count. ``DIR/checkpoint-last.pt``
holds the model, optimizer, scheduler, AMP scaler, step, sampler position and the torch /
numpy / python (and CUDA) RNG states, and ``--resume`` restores all of them: N steps, then
resume for M, gives the losses of N + M steps in one go. Checkpoints are written atomically
(``atvsnet.checkpoint.save_atomic``) every ``checkpoint_every`` steps and at the end;
``DIR/metrics.jsonl`` gets one JSON line per logged step (lines past the resumed step, left by a
crash, are dropped on resume, atomically). The run folder is locked for the run's life, and a
resume refuses settings that differ from the run's (``atvsnet.rundir``,
``atvsnet.options.resume_changes``).

The loop is a :class:`Trainer`: ``build`` (config, model, optimizer), ``restore`` (a resumed
run's state), ``step`` (one optimizer step), ``log`` (a metrics line), ``save`` (the checkpoint),
and ``run``, which strings them together.

Distributed: run under ``torchrun``; ``atvsnet.distributed`` starts DDP (gloo on CPU, NCCL on
GPU); rank 0 logs and checkpoints. AMP (bfloat16, or float16 with a gradient scaler) is on by
default where the device is a GPU.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import random
import sys
import time
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Sampler

import mvsgeom
from atvsnet import checkpoint as ckpt_io
from atvsnet.distributed import DistContext, match_grad_strides, setup, teardown
from atvsnet.freeze import freeze_two_view
from atvsnet.data import Batch, collate, open_source, sample_generator
from atvsnet.loss import atvsnet_loss, masked_l1
from atvsnet.model import ATVSNet
from atvsnet.options import CONFIGS, TrainOptions, build_config, parse_overrides, resume_changes
from atvsnet.rundir import keep_metrics, lock_run, read_metrics, remove_stale_temporaries, write_json
from atvsnet.schedule import make_optimizer, make_scheduler
from mvsgeom import resize_scene, with_plane_range
from mvsgeom.synthetic import photometric_augment

METRICS = "metrics.jsonl"
OPTIONS = "options.json"

__all__ = ["TrainOptions", "Trainer", "train", "build_config", "parse_overrides", "CONFIGS", "plot_metrics"]


# -- samples ---------------------------------------------------------------------------------------

class _Samples(Dataset):
    """Index -> a training scene at the training size, augmented with its own seeded generator."""

    def __init__(self, source, size: tuple[int, int], seed: int, do_augment: bool, planes: str = "camera"):
        self.source, self.size, self.seed, self.do_augment, self.planes = source, size, seed, do_augment, planes

    def __getitem__(self, index: int):
        scene = resize_scene(with_plane_range(self.source.scene(index), self.planes), self.size)
        if self.do_augment:  # the release's: per view gamma, brightness, colour gains
            scene = scene.replace(images=photometric_augment(scene.images, generator=sample_generator(self.seed, index)))
        return scene

    def __len__(self) -> int:  # pragma: no cover - indices come from _StepSampler
        return sys.maxsize


class _StepSampler(Sampler[int]):
    """Sample indices of steps ``start .. steps - 1`` for one rank (the sampler state is the step)."""

    def __init__(self, start: int, steps: int, batch: int, rank: int, world: int):
        self.start, self.steps, self.batch, self.rank, self.world = start, steps, batch, rank, world

    def __iter__(self) -> Iterator[int]:
        for s in range(self.start, self.steps):
            first = (s * self.world + self.rank) * self.batch
            yield from range(first, first + self.batch)

    def __len__(self) -> int:
        return max(0, self.steps - self.start) * self.batch


def _loader(opts: TrainOptions, num_planes: int, start: int, ctx: DistContext) -> DataLoader:
    size = (opts.height, opts.width)
    synth = {"natural_textures": 0.0, **opts.synthetic}
    source = open_source(opts.data, views=int(opts.views), size=size, seed=opts.seed, start=0, shuffle=True,
                         synthetic_options=synth, read_options=opts.read)
    return DataLoader(
        _Samples(source, size, opts.seed, opts.augment, opts.planes),
        batch_size=opts.batch_size,
        sampler=_StepSampler(start, opts.steps, opts.batch_size, ctx.rank, ctx.world_size),
        num_workers=opts.workers,
        collate_fn=functools.partial(collate, num_planes=num_planes),
        persistent_workers=False,
    )


# -- state ---------------------------------------------------------------------------------------

def _rng_state(device: torch.device) -> dict[str, Any]:
    """Every RNG's state as plain data (tensors, ints, lists; see ``atvsnet.checkpoint``)."""
    name, keys, pos, has_gauss, gauss = np.random.get_state()
    version, internal, py_gauss = random.getstate()
    state = {"torch": torch.get_rng_state(),
             "numpy": {"name": name, "keys": keys.tolist(), "pos": int(pos), "has_gauss": int(has_gauss),
                       "cached_gaussian": float(gauss)},
             "python": [version, list(internal), py_gauss]}
    if device.type == "cuda":
        state["cuda"] = torch.cuda.get_rng_state(device)
    return state


def _set_rng_state(state: dict[str, Any], device: torch.device) -> None:
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state((n["name"], np.array(n["keys"], dtype=np.uint32), n["pos"], n["has_gauss"],
                         n["cached_gaussian"]))
    version, internal, py_gauss = state["python"]
    random.setstate((version, tuple(internal), py_gauss))
    if device.type == "cuda" and "cuda" in state:
        torch.cuda.set_rng_state(state["cuda"], device)


def _seed_everything(seed: int) -> None:
    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    random.seed(seed)


def _amp(device: torch.device, enabled: bool | None, precision: str = "auto"):
    """(autocast context factory or None, GradScaler) for the device.

    ``enabled=None``: as :func:`atvsnet.precision.resolve` says for ``precision`` (auto:
    bfloat16 on CUDA and on CPUs with bfloat16 units, float16 on CUDA without bfloat16).
    ``True``: bfloat16 (CUDA without bfloat16: float16). ``False``: float32. float16 gets a
    gradient scaler.
    """
    from atvsnet.precision import resolve

    if enabled is None:
        dtype = resolve(precision, device)
    elif enabled:
        dtype = torch.bfloat16 if device.type != "cuda" or torch.cuda.is_bf16_supported() else torch.float16
    else:
        dtype = None
    if dtype is None:
        return None, torch.amp.GradScaler(device.type, enabled=False)
    scaler = torch.amp.GradScaler(device.type, enabled=dtype == torch.float16)
    return (lambda: torch.autocast(device.type, dtype=dtype)), scaler


# -- the loop ------------------------------------------------------------------------------------

def train(opts: TrainOptions) -> dict[str, Any]:
    """Train as ``opts`` says; return a summary (steps, last loss, seconds, checkpoint path).

    Raises:
        atvsnet.rundir.RunLockedError: another process trains in ``out``.
        FileExistsError: ``out`` already holds a checkpoint and ``resume`` is off.
        ValueError: stage 2 without ``init`` (and nothing to resume), a resume with changed
            settings, bad options.
    """
    ctx = setup(opts.device)
    fresh = not Path(opts.out).exists()
    lock = lock_run(opts.out) if ctx.is_main else None
    try:
        return Trainer(opts, ctx).run()
    finally:
        if lock is not None:
            lock.release()
            if fresh and not any(Path(opts.out).iterdir()):  # refused before writing: leave no trace
                Path(opts.out).rmdir()
        teardown(ctx)


class Trainer:
    """One training run: :meth:`build`, :meth:`restore`, then :meth:`step` / :meth:`log` /
    :meth:`save` in :meth:`run`. The caller holds the run folder's lock."""

    def __init__(self, opts: TrainOptions, ctx: DistContext):
        self.opts, self.ctx, self.device = opts, ctx, ctx.device
        self.out = Path(opts.out)
        self.last = self.out / ckpt_io.LAST
        self.step_count = 0
        self.log_file = None
        self.last_parts: dict[str, float] = {}

    def _resume_state(self) -> dict[str, Any] | None:
        if not self.last.exists():
            return None
        if not self.opts.resume:
            raise FileExistsError(f"--out {self.out}: holds {ckpt_io.LAST} already; pass --resume or another --out")
        return ckpt_io.load_checkpoint(self.last, map_location="cpu")

    def build(self, state: dict[str, Any] | None) -> None:
        """Config, model (stage 2: the ``init`` weights, frozen; stage 1 with ``init``: those weights,
        all trained, e.g. fine-tuning at a larger size), optimizer, schedule, AMP. Refuses a
        resume whose settings differ from the run's before anything is written."""
        opts, init = self.opts, None
        _seed_everything(opts.seed)
        if state is not None:
            config = ckpt_io.config_from_dict(state["config"])
        elif opts.stage == 2 or opts.init is not None:  # stage 1 with --init: fine-tune every weight
            if opts.init is None:
                raise ValueError("--stage 2 needs --init CKPT (the stage-1 weights) or a run to --resume")
            init = ckpt_io.load_checkpoint(opts.init, map_location="cpu")
            config = dataclasses.replace(ckpt_io.config_from_dict(init["config"]), **opts.overrides)
        else:
            config = build_config(opts.config, opts.overrides)
        self.config, self.num_planes = config, int(opts.num_planes or config.num_planes)
        if state is not None:
            changes = resume_changes(state.get("train") or {}, opts, num_planes=self.num_planes,
                                     world_size=self.ctx.world_size)
            if changes:
                raise ValueError(f"--resume {self.out}: the run was trained with other settings: {'; '.join(changes)}; "
                                 "resume with the run's settings, or train into another --out")
        self.model = ATVSNet(config)
        if init is not None:
            ckpt_io.check_weights(init["model"], config, path=init["path"])
            missing, _ = self.model.load_state_dict(init["model"], strict=False)
            stage1_missing = [k for k in missing if not k.startswith(("aam1.", "aam2."))]
            if stage1_missing:
                raise ValueError(f"--init {opts.init}: lacks weights {stage1_missing[:5]}")
        if opts.stage == 2:
            freeze_two_view(self.model)
        self.model.to(self.device)
        params = [p for p in self.model.parameters() if p.requires_grad]
        self.optimizer = make_optimizer(params, lr=opts.lr, name=opts.optimizer)
        self.scheduler = make_scheduler(self.optimizer, decay=opts.lr_decay, every=opts.lr_decay_every)
        self.autocast, self.scaler = _amp(self.device, opts.amp, opts.precision)

    def restore(self, state: dict[str, Any]) -> None:
        """Model, optimizer, scheduler, scaler, step and this rank's RNG states of a checkpoint."""
        path = state.get("path", self.last)
        try:
            self.model.load_state_dict(state["model"])
            self.optimizer.load_state_dict(state["optimizer"])
            self.scheduler.load_state_dict(state["scheduler"])
            if state.get("scaler"):
                self.scaler.load_state_dict(state["scaler"])
            self.step_count = int(state["step"])
            rng = state["rng"]
            rng = rng[self.ctx.rank] if isinstance(rng, list) and self.ctx.rank < len(rng) else (
                rng[0] if isinstance(rng, list) else rng)
            _set_rng_state(rng, self.device)
        except (KeyError, TypeError, ValueError, RuntimeError) as e:
            raise ckpt_io.CheckpointError(f"checkpoint {path}: cannot resume from it ({type(e).__name__}: "
                                          f"{str(e).splitlines()[0][:200]})") from None

    def _forward(self, batch: Batch, net):
        # the intermediate maps only when a loss reads them (DDP: every output must reach the loss)
        intermediates = self.opts.stage == 1 and self.opts.loss != "self-supervised"
        if self.autocast is not None:
            try:
                with self.autocast():
                    return net(batch.images, batch.K, batch.cam_T_world, batch.planes, intermediates=intermediates)
            except mvsgeom.ShapeError as e:  # geometry fed mixed dtypes under autocast
                if self.step_count != self.start_step:
                    raise
                warnings.warn(f"AMP disabled: the model is not autocast-safe ({e}); training in float32")
                self.autocast = None
                self.scaler = torch.amp.GradScaler(self.device.type, enabled=False)
        return net(batch.images, batch.K, batch.cam_T_world, batch.planes, intermediates=intermediates)

    def objective(self, batch: Batch, output) -> tuple[torch.Tensor, dict[str, float]]:
        """The training loss of ``opts.loss`` on a network output, and its parts for the log.

        ``supervised``: :func:`atvsnet.loss.atvsnet_loss` (paper Eq. 8) against the reference's
        ground-truth disparity. ``self-supervised``: ``mvsgeom.self_supervised_loss`` of the final
        disparity (the reference's only, so the geometric term is 0: photometric reconstruction
        from the sources + smoothness) on the un-standardised images; no depth is read.
        ``mixed``: supervised + ``self_supervised_weight`` x self-supervised.
        """
        kind, parts, total = self.opts.loss, {}, None
        if kind in ("supervised", "mixed"):
            target = batch.disparity  # (B, 1, H, W)
            if target is None:
                raise ValueError(f"--loss {kind}: the samples of --data {self.opts.data} have no ground-truth depth; "
                                 "train with --loss self-supervised")
            total = atvsnet_loss(output, target, intermediate=self.opts.stage == 1)
            parts["loss_supervised"] = float(total.detach())
        if kind in ("self-supervised", "mixed"):
            if batch.rgb is None:
                raise ValueError(f"--loss {kind}: the batch has no un-standardised images (Batch.rgb)")
            selfsup = mvsgeom.self_supervised_loss(batch.rgb, output.disparity[:, None], batch.K,
                                                   batch.cam_T_world).total
            parts["loss_self_supervised"] = float(selfsup.detach())
            total = selfsup if total is None else total + self.opts.self_supervised_weight * selfsup
        return total, parts

    def step(self, batch: Batch, net) -> tuple[float, float | None]:
        """One optimizer step on ``batch``; returns ``(loss, l1 of the final disparity)`` (the l1
        None when the samples have no ground truth). The loss parts are in ``self.last_parts``."""
        batch = batch.to(self.device)
        target = batch.disparity  # (B, 1, H, W) or None
        output = self._forward(batch, net)
        output.disparity = output.disparity.float()
        output.stack_disparities = tuple(d.float() for d in output.stack_disparities)
        loss, self.last_parts = self.objective(batch, output)
        self.optimizer.zero_grad(set_to_none=True)
        self.scaler.scale(loss).backward()
        self.scaler.step(self.optimizer)
        self.scaler.update()
        self.scheduler.step()
        self.step_count += 1
        value = float(loss.detach())
        if not math.isfinite(value):
            raise FloatingPointError(f"step {self.step_count}: the loss is {value}; lower --lr or check the data")
        return value, None if target is None else float(masked_l1(output.disparity.detach(), target))

    def log(self, record: dict[str, Any]) -> None:
        """Append one metrics line (rank 0), flushed; the values are averaged over the ranks."""
        ctx = self.ctx
        averaged = ("loss", "loss_avg", "l1_disparity", "loss_supervised", "loss_self_supervised")
        record = {"step": record["step"], **{k: ctx.mean(v) if k in averaged and v is not None else v
                                             for k, v in record.items() if k != "step"}}
        if self.log_file is not None:
            self.log_file.write(json.dumps(record) + "\n")
            self.log_file.flush()

    def save(self) -> None:
        """Write ``checkpoint-last.pt`` atomically (rank 0) with every rank's RNG state."""
        ctx, opts = self.ctx, self.opts
        states = [_rng_state(self.device)]
        if ctx.distributed:
            states = [None] * ctx.world_size
            torch.distributed.all_gather_object(states, _rng_state(self.device))
        if ctx.is_main:
            ckpt_io.save_atomic({
                "format": ckpt_io.FORMAT,
                "config": ckpt_io.config_to_dict(self.config),
                "model": self.model.state_dict(),
                "optimizer": self.optimizer.state_dict(),
                "scheduler": self.scheduler.state_dict(),
                "scaler": self.scaler.state_dict() if self.scaler.is_enabled() else None,
                "step": self.step_count,
                "sampler": {"position": self.step_count * opts.batch_size * ctx.world_size, "seed": opts.seed},
                "rng": states,
                "train": self.train_info(),
            }, self.last)
        ctx.barrier()

    def train_info(self) -> dict[str, Any]:
        """The options as plain data, with the resolved D and the world size."""
        return ckpt_io.plain({**dataclasses.asdict(self.opts), "num_planes": self.num_planes,
                              "world_size": self.ctx.world_size})

    def _prepare_folder(self) -> None:
        """Rank 0, after every check passed: clear stale temporaries, record the options, and
        keep the metrics lines up to the restored step."""
        if self.ctx.is_main:
            remove_stale_temporaries(self.out, (ckpt_io.LAST, METRICS, OPTIONS))
            write_json(dataclasses.asdict(self.opts), self.out / OPTIONS)
            keep_metrics(self.out / METRICS, self.step_count)
            self.log_file = open(self.out / METRICS, "a")
        self.ctx.barrier()

    def run(self) -> dict[str, Any]:
        """Build, restore, train to ``opts.steps``, checkpointing; returns the summary."""
        opts, ctx = self.opts, self.ctx
        state = self._resume_state()
        self.build(state)
        if state is not None:
            self.restore(state)
        net = self.model
        if ctx.distributed:  # with V = 2 the aggregation modules get no gradient: let DDP know
            net = torch.nn.parallel.DistributedDataParallel(
                match_grad_strides(self.model), device_ids=[self.device.index] if self.device.type == "cuda" else None,
                find_unused_parameters=True)
        net.train()
        self._prepare_folder()
        self.start_step = self.step_count
        bar = None
        if ctx.is_main and opts.progress:
            from tqdm.auto import tqdm

            bar = tqdm(total=opts.steps, initial=self.step_count, desc=f"train stage {opts.stage}", unit="step",
                       dynamic_ncols=True, mininterval=1.0 if sys.stderr.isatty() else 30.0)
        t_start = time.perf_counter()
        t_log, since, loss_sum, loss = t_start, 0, 0.0, math.nan
        try:
            for batch in _loader(opts, self.num_planes, self.step_count, ctx):
                loss, l1 = self.step(batch, net)
                since, loss_sum = since + 1, loss_sum + loss
                if self.step_count % opts.log_every == 0 or self.step_count == opts.steps:
                    now = time.perf_counter()
                    self.log({"step": self.step_count, "loss": loss, "loss_avg": loss_sum / since,
                              "l1_disparity": l1, **self.last_parts, "lr": self.optimizer.param_groups[0]["lr"],
                              "seconds_per_step": (now - t_log) / since, "elapsed_s": now - t_start})
                    t_log, since, loss_sum = now, 0, 0.0
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(loss=f"{loss:.4g}")
                if self.step_count % opts.checkpoint_every == 0 and self.step_count < opts.steps:
                    self.save()
            self.save()
        finally:
            if bar is not None:
                bar.close()
            if self.log_file is not None:
                self.log_file.close()
        return {"steps": self.step_count, "steps_this_run": self.step_count - self.start_step, "loss": loss,
                "seconds": time.perf_counter() - t_start, "checkpoint": str(self.last),
                "world_size": ctx.world_size, "amp": self.autocast is not None, "device": str(self.device)}


def plot_metrics(metrics: str | os.PathLike, png: str | os.PathLike, *, title: str | None = None,
                 smooth: int = 10) -> Path:
    """Plot ``metrics.jsonl`` (loss per logged step, and its running mean over ``smooth`` lines)
    to ``png`` with matplotlib (the ``plot`` extra).

    Raises:
        ImportError: matplotlib is not installed (``pip install mvsgeom-atvsnet[plot]``).
    """
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as e:  # pragma: no cover - depends on the install
        raise ImportError("plot_metrics needs matplotlib: pip install mvsgeom-atvsnet[plot]") from e
    rows = read_metrics(metrics)
    if not rows:
        raise ValueError(f"{metrics}: no metrics lines")
    steps = np.array([r["step"] for r in rows])
    loss = np.array([r.get("loss_avg", r["loss"]) for r in rows])
    fig, ax = plt.subplots(figsize=(7, 3.6), dpi=110)
    ax.plot(steps, loss, color="0.75", lw=0.8, label="loss (mean over each logging interval)")
    if len(loss) >= smooth:
        k = np.ones(smooth) / smooth
        ax.plot(steps[smooth - 1:], np.convolve(loss, k, mode="valid"), color="C0", lw=1.8,
                label=f"running mean of {smooth} intervals")
    ax.set_xlabel("step")
    ax.set_ylabel("loss (paper Eq. 8, disparity L1)")
    ax.set_yscale("log")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    Path(png).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png)
    plt.close(fig)
    return Path(png)
