"""Training, paper Sec. 6.2: stage 1 (the two-view network from scratch), stage 2 (the aggregation
modules); the loop, its bit-exact resume and its run folder are in ``docs/training.md``. Step ``s``
of rank ``r`` trains on the samples ``(s * world_size + r) * batch + j``, each augmented by a
generator seeded by ``(seed, index)``, so the sampler's position is the step count; with
``--also-size`` those samples are at training size ``(s * world_size + r) mod n`` of the n sizes."""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import random
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset
from tqdm.auto import tqdm

import mvsgeom
from atvsnet.pipelines import checkpoint as ckpt_io
from atvsnet.pipelines.data import (
    Batch,
    collate,
    mixture_choice,
    open_source,
    parse_mixture,
    sample_generator,
)
from atvsnet.pipelines.distributed import DistContext, match_grad_strides, setup, teardown
from atvsnet.nn.freeze import freeze_two_view
from atvsnet.nn.loss import atvsnet_loss, masked_l1
from atvsnet.nn.model import ATVSNet
from atvsnet.pipelines.options import (
    CONFIGS,
    TrainOptions,
    build_config,
    parse_overrides,
    resume_changes,
)
from atvsnet.pipelines.precision import resolve
from atvsnet.pipelines.rundir import lock_run, write_json
from mvsgeom import resize_scene, with_plane_range
from atvsnet.pipelines.trainlog import keep_metrics
from mvsgeom.io import remove_stale_temporaries
from mvsgeom.synthetic import photometric_augment

METRICS, OPTIONS = "metrics.jsonl", "options.json"
OPTIMIZERS = {
    "rmsprop": torch.optim.RMSprop,
    "adam": torch.optim.Adam,
}  # RMSProp: the paper's (torch's alpha, eps)

__all__ = ["TrainOptions", "Trainer", "train", "build_config", "parse_overrides", "CONFIGS"]


class _Samples(Dataset):
    """Index -> a training scene at its batch's training size and from its batch's source (one
    size and one source of the ``--data`` mixture per batch, see ``atvsnet.pipelines.data.mixture_choice``),
    augmented with its own seeded generator."""

    def __init__(self, opts: TrainOptions):
        self.opts, self.sizes = opts, opts.sizes
        self.mixture = parse_mixture(opts.data)
        self.sources = [
            [
                open_source(
                    spec,
                    views=int(opts.views),
                    size=size,
                    seed=opts.seed,
                    start=0,
                    shuffle=True,
                    synthetic_options={"natural_textures": 0.0, **opts.synthetic},
                    read_options=opts.read,
                    cache=Path(opts.out) / "pseudo-labels",
                )
                for size in self.sizes
            ]
            for spec, _ in self.mixture
        ]

    def __getitem__(self, index: int):
        batch = index // self.opts.batch_size
        k = batch % len(self.sizes)  # one size per batch
        source = self.sources[mixture_choice([w for _, w in self.mixture], self.opts.seed, batch)][
            k
        ]
        scene = resize_scene(with_plane_range(source.scene(index), self.opts.planes), self.sizes[k])
        if self.opts.augment:  # the release's: per view gamma, brightness, colour gains
            scene = scene.replace(
                images=photometric_augment(
                    scene.images, generator=sample_generator(self.opts.seed, index)
                )
            )
        return scene


def _rng_state(device: torch.device) -> dict[str, Any]:
    """Every RNG's state as plain data (tensors, ints, lists; see ``atvsnet.pipelines.checkpoint``)."""
    name, keys, pos, has_gauss, gauss = np.random.get_state()
    version, internal, py_gauss = random.getstate()
    return {
        "torch": torch.get_rng_state(),
        "python": [version, list(internal), py_gauss],
        "numpy": {
            "name": name,
            "keys": keys.tolist(),
            "pos": int(pos),
            "has_gauss": int(has_gauss),
            "cached_gaussian": float(gauss),
        },
        **({"cuda": torch.cuda.get_rng_state(device)} if device.type == "cuda" else {}),
    }


def _set_rng_state(state: dict[str, Any], device: torch.device) -> None:
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state(
        (
            n["name"],
            np.array(n["keys"], dtype=np.uint32),
            n["pos"],
            n["has_gauss"],
            n["cached_gaussian"],
        )
    )
    version, internal, py_gauss = state["python"]
    random.setstate((version, tuple(internal), py_gauss))
    if device.type == "cuda" and "cuda" in state:
        torch.cuda.set_rng_state(state["cuda"], device)


def train(options: TrainOptions | None = None, /, **settings: Any) -> dict[str, Any]:
    """Train as ``options`` (a :class:`TrainOptions`) or ``settings`` (its fields, as keywords:
    ``train(out="runs/x", steps=100)``) say; return a summary (steps, last loss, seconds,
    checkpoint path, rank and world size).

    Raises:
        atvsnet.pipelines.rundir.RunLockedError, FileExistsError, ValueError: another process trains in
            ``out``; it holds a checkpoint and ``resume`` is off; bad or changed settings.
    """
    if options is not None and settings:
        raise TypeError("train: pass a TrainOptions or its fields as keywords, not both")
    opts = options if options is not None else TrainOptions(**settings)
    ctx = setup(opts.device)
    out = Path(opts.out)
    fresh, lock = not out.exists(), None
    try:  # a lock refused (RunLockedError, RunFolderError) still tears the process group down
        lock = lock_run(out) if ctx.is_main else None
        return Trainer(opts, ctx).run()
    finally:
        if lock is not None:
            lock.release()
        if ctx.is_main and fresh and out.is_dir() and not any(out.iterdir()):
            out.rmdir()  # refused before writing: leave no trace
        teardown(ctx)


class Trainer:
    """One run: :meth:`build`, :meth:`restore` (a resumed run's state), :meth:`step`, :meth:`log` (a
    metrics line), :meth:`save` (the checkpoint), strung by :meth:`run`. The caller holds the lock."""

    def __init__(self, opts: TrainOptions, ctx: DistContext):
        self.opts, self.ctx, self.device, self.out = opts, ctx, ctx.device, Path(opts.out)
        self.last, self.step_count, self.log_file, self.last_parts = (
            self.out / ckpt_io.LAST,
            0,
            None,
            {},
        )

    def build(self, state: dict[str, Any] | None) -> None:
        """Config, model (with ``init``: its weights; stage 2: frozen but the aggregation), optimizer,
        schedule, AMP. Refuses a resume whose settings differ from the run's before any write."""
        opts, init = self.opts, None
        torch.manual_seed(opts.seed)
        np.random.seed(opts.seed % 2**32)
        random.seed(opts.seed)
        if state is not None:
            config = ckpt_io.config_from_dict(state["config"])
        elif (
            opts.stage == 2 or opts.init is not None
        ):  # stage 1 with --init: fine-tune every weight
            if opts.init is None:
                raise ValueError(
                    "--stage 2 needs --init CKPT (the stage-1 weights) or a run to --resume"
                )
            init = ckpt_io.load_checkpoint(opts.init, map_location="cpu")
            config = dataclasses.replace(ckpt_io.config_from_dict(init["config"]), **opts.overrides)
        else:
            config = build_config(opts.config, opts.overrides)
        self.config, self.num_planes = config, int(opts.num_planes or config.num_planes)
        if state is not None:
            changes = resume_changes(
                state.get("train") or {},
                opts,
                num_planes=self.num_planes,
                world_size=self.ctx.world_size,
            )
            if changes:
                raise ValueError(
                    f"--resume {self.out}: the run was trained with other settings: {'; '.join(changes)}; "
                    "resume with the run's settings, or train into another --out"
                )
        self.model = ATVSNet(config)
        if init is not None:
            ckpt_io.check_weights(init["model"], config, path=init["path"])
            missing, _ = self.model.load_state_dict(init["model"], strict=False)
            if stage1_missing := [k for k in missing if not k.startswith(("aam1.", "aam2."))]:
                raise ValueError(f"--init {opts.init}: lacks weights {stage1_missing[:5]}")
        if opts.stage == 2:
            freeze_two_view(self.model)
        self.model.to(self.device)
        params = [p for p in self.model.parameters() if p.requires_grad]
        if not params:
            raise ValueError("no trainable parameters (is everything frozen?)")
        self.optimizer = OPTIMIZERS[opts.optimizer](
            params, lr=opts.lr
        )  # times lr_decay every lr_decay_every steps
        self.scheduler = torch.optim.lr_scheduler.StepLR(
            self.optimizer, step_size=opts.lr_decay_every, gamma=opts.lr_decay
        )
        self.dtype = resolve(opts.precision, self.device)  # None: float32
        self.scaler = torch.amp.GradScaler(self.device.type, enabled=self.dtype == torch.float16)

    def restore(self, state: dict[str, Any]) -> None:
        """Model, optimizer, scheduler, scaler, step and this rank's RNG states of a checkpoint."""
        try:
            self.model.load_state_dict(state["model"])
            self.optimizer.load_state_dict(state["optimizer"])
            self.scheduler.load_state_dict(state["scheduler"])
            if state.get("scaler"):
                self.scaler.load_state_dict(state["scaler"])
            step = state["step"]
            if isinstance(step, bool) or not isinstance(step, int) or step < 0:
                raise ValueError(f"step must be an int >= 0, got {step!r}")
            self.step_count = step
            rng = state["rng"] if isinstance(state["rng"], list) else [state["rng"]]  # one per rank
            _set_rng_state(rng[self.ctx.rank if self.ctx.rank < len(rng) else 0], self.device)
        except (KeyError, TypeError, ValueError, RuntimeError) as e:
            raise ckpt_io.CheckpointError(
                f"checkpoint {state.get('path', self.last)}: cannot resume from it "
                f"({type(e).__name__}: {str(e).splitlines()[0][:200]})"
            ) from None

    def objective(self, batch: Batch, output) -> tuple[torch.Tensor, dict[str, float]]:
        """The loss of ``opts.loss`` (paper Eq. 8 against the ground truth, and / or
        ``mvsgeom.self_supervised_loss`` of the final disparity on the un-standardised images)
        on a network output, and its parts for the log."""
        kind, parts, total = self.opts.loss, {}, None
        if kind in ("supervised", "mixed"):
            if batch.disparity is None:
                raise ValueError(
                    f"--loss {kind}: the samples of --data {self.opts.data} have no ground-truth depth; "
                    "train with --loss self-supervised"
                )
            total = atvsnet_loss(output, batch.disparity, intermediate=self.opts.stage == 1)
            parts["loss_supervised"] = float(total.detach())
        if kind in ("self-supervised", "mixed"):
            selfsup = mvsgeom.self_supervised_loss(
                batch.rgb, output.disparity[:, None], batch.K, batch.cam_T_world
            ).total
            parts["loss_self_supervised"] = float(selfsup.detach())
            total = selfsup if total is None else total + self.opts.self_supervised_weight * selfsup
        return total, parts

    def step(self, batch: Batch, net) -> tuple[float, float | None]:
        """One optimizer step on ``batch``; returns ``(loss, l1 of the final disparity)`` (the l1
        None when the samples have no ground truth). The loss parts are in ``self.last_parts``."""
        batch = batch.to(self.device)
        # the intermediate maps only when a loss reads them (DDP: every output must reach the loss)
        intermediates = self.opts.stage == 1 and self.opts.loss != "self-supervised"
        with torch.autocast(self.device.type, dtype=self.dtype, enabled=self.dtype is not None):
            output = net(
                batch.images, batch.K, batch.cam_T_world, batch.planes, intermediates=intermediates
            )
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
            raise FloatingPointError(
                f"step {self.step_count}: the loss is {value}; lower --lr or check the data"
            )
        if not bool(
            torch.stack([torch.isfinite(p).all() for p in self.model.parameters()]).all()
        ):  # one sync
            raise FloatingPointError(
                f"step {self.step_count}: the weights became non-finite; nothing was saved, the "
                "last checkpoint holds the last good state (lower --lr, or --precision fp32)"
            )
        return value, None if batch.disparity is None else float(
            masked_l1(output.disparity.detach(), batch.disparity)
        )

    def log(self, record: dict[str, Any]) -> None:
        """Append one metrics line (rank 0), flushed; the values are averaged over the ranks."""
        averaged = ("loss", "loss_avg", "l1_disparity", "loss_supervised", "loss_self_supervised")
        record = {
            k: self.ctx.mean(v) if k in averaged and v is not None else v for k, v in record.items()
        }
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
            ckpt_io.save_atomic(
                dict(
                    format=ckpt_io.FORMAT,
                    config=ckpt_io.config_to_dict(self.config),
                    model=self.model.state_dict(),
                    optimizer=self.optimizer.state_dict(),
                    scheduler=self.scheduler.state_dict(),
                    scaler=self.scaler.state_dict() if self.scaler.is_enabled() else None,
                    step=self.step_count,
                    sampler={
                        "position": self.step_count * opts.batch_size * ctx.world_size,
                        "seed": opts.seed,
                    },
                    rng=states,
                    train=ckpt_io.plain(
                        {
                            **dataclasses.asdict(opts),
                            "num_planes": self.num_planes,
                            "world_size": ctx.world_size,
                        }
                    ),
                ),
                self.last,
            )
        ctx.barrier()

    def _loader(self) -> DataLoader:
        """The batches of steps ``step_count .. steps - 1`` of this rank."""
        b, w, r = self.opts.batch_size, self.ctx.world_size, self.ctx.rank
        steps = (
            range((s * w + r) * b, (s * w + r + 1) * b)
            for s in range(self.step_count, self.opts.steps)
        )
        return DataLoader(
            _Samples(self.opts),
            batch_sampler=steps,
            num_workers=self.opts.workers,
            collate_fn=functools.partial(collate, num_planes=self.num_planes),
        )

    def run(self) -> dict[str, Any]:
        """Build, restore, train to ``opts.steps``, checkpointing; returns the summary."""
        opts, ctx = self.opts, self.ctx
        if self.last.exists() and not opts.resume:
            raise FileExistsError(
                f"--out {self.out}: holds {ckpt_io.LAST} already; pass --resume or another --out"
            )
        state = (
            ckpt_io.load_checkpoint(self.last, map_location="cpu") if self.last.exists() else None
        )
        self.build(state)
        if state is not None:
            self.restore(state)
        net = (
            self.model
            if not ctx.distributed
            else torch.nn.parallel.DistributedDataParallel(
                match_grad_strides(self.model),
                device_ids=[self.device.index] if self.device.type == "cuda" else None,
                find_unused_parameters=True,
            )
        )  # with V = 2 the aggregation modules get no gradient
        net.train()
        if (
            ctx.is_main
        ):  # every check passed: clear stale temporaries, record, keep the metrics to the step
            remove_stale_temporaries(self.out, (ckpt_io.LAST, METRICS, OPTIONS))
            write_json(dataclasses.asdict(opts), self.out / OPTIONS)
            keep_metrics(self.out / METRICS, self.step_count)
            self.log_file = open(self.out / METRICS, "a")
        ctx.barrier()
        start = self.step_count
        bar = tqdm(
            total=opts.steps,
            initial=start,
            desc=f"train stage {opts.stage}",
            unit="step",
            dynamic_ncols=True,
            disable=not (ctx.is_main and opts.progress),
            mininterval=1.0 if sys.stderr.isatty() else 30.0,
        )
        t_start = time.perf_counter()
        t_log, since, loss_sum, loss = t_start, 0, 0.0, math.nan
        try:
            for batch in self._loader():
                loss, l1 = self.step(batch, net)
                since, loss_sum = since + 1, loss_sum + loss
                if self.step_count % opts.log_every == 0 or self.step_count == opts.steps:
                    now = time.perf_counter()
                    self.log(
                        {
                            "step": self.step_count,
                            "loss": loss,
                            "loss_avg": loss_sum / since,
                            "l1_disparity": l1,
                            **self.last_parts,
                            "lr": self.optimizer.param_groups[0]["lr"],
                            "seconds_per_step": (now - t_log) / since,
                            "elapsed_s": now - t_start,
                        }
                    )
                    t_log, since, loss_sum = now, 0, 0.0
                bar.update(1)
                bar.set_postfix(loss=f"{loss:.4g}")
                if self.step_count % opts.checkpoint_every == 0 and self.step_count < opts.steps:
                    self.save()
            self.save()
        finally:
            bar.close()
            if self.log_file is not None:
                self.log_file.close()
        return {
            "steps": self.step_count,
            "steps_this_run": self.step_count - start,
            "loss": loss,
            "seconds": time.perf_counter() - t_start,
            "checkpoint": str(self.last),
            "rank": ctx.rank,
            "world_size": ctx.world_size,
            "amp": self.dtype is not None,
            "device": str(self.device),
        }
