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
crash, are dropped on resume).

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
from atvsnet.config import ATVSNetConfig
from atvsnet.data.augment import photometric_augment
from atvsnet.data.planes import PLANE_PROTOCOLS, with_plane_range
from atvsnet.distributed import DistContext, setup, teardown
from atvsnet.freeze import freeze_two_view
from atvsnet.inputs import Batch, collate, network_size, resize_scene
from atvsnet.loss import atvsnet_loss, masked_l1
from atvsnet.model import ATVSNet
from atvsnet.schedule import make_optimizer, make_scheduler
from atvsnet.sources import open_source

CONFIGS = {"tiny": ATVSNetConfig.tiny, "paper": ATVSNetConfig.paper}
METRICS = "metrics.jsonl"

__all__ = ["TrainOptions", "train", "build_config", "parse_overrides", "CONFIGS"]


@dataclasses.dataclass
class TrainOptions:
    """Everything ``atvsnet train`` takes (the CLI flags of the same names).

    Attributes:
        config: ``"tiny"`` or ``"paper"``, the base ``ATVSNetConfig``.
        overrides: config fields to replace (``--set key=value``).
        data: the ``--data`` spec (``atvsnet.sources``).
        stage: 1 (two-view from scratch) or 2 (aggregation modules only, rest frozen).
        steps: total optimizer steps (a resumed run continues up to this count).
        out: run folder (checkpoint-last.pt, metrics.jsonl, options.json).
        resume: continue from ``out/checkpoint-last.pt`` (start fresh if there is none).
        init: stage 2: the stage-1 checkpoint (file, folder or shipped name) to start from.
        views: V per sample (default 2 for stage 1, 3 for stage 2).
        batch_size: samples per step and process.
        height, width: training image size (multiples of 32).
        num_planes: D (default the config's).
        planes: plane protocol (``atvsnet.data.planes``): ``camera`` (the scene's range; synthetic:
            exact GT min..max), ``demon_gt``, ``eth3d_sparse``, ``gt_minmax``.
        lr, lr_decay, lr_decay_every, optimizer: the schedule (paper defaults).
        seed: seeds the model initialisation, the sample order and the augmentation.
        augment: the release's photometric augmentation (gamma, brightness, colour).
        synthetic: extra ``synthetic_scene`` options for ``--data synthetic``.
        read: ``read_scene`` options for stored data (``intrinsics_scale``, ...).
        log_every, checkpoint_every: in steps.
        workers: DataLoader worker processes (0: load in the training process).
        device: ``"auto"`` (CUDA if present), ``"cpu"``, ``"cuda"``...
        amp: mixed precision; None = as ``precision`` says, True = on (bf16, fp16 on CUDA
            without bf16), False = float32.
        precision: ``atvsnet.precision``: auto (bf16 on CUDA and on CPUs with bf16 units),
            fp32, bf16, fp16 (CUDA); used when ``amp`` is None.
        progress: show a tqdm bar (rank 0).
    """

    config: str = "tiny"
    overrides: dict[str, Any] = dataclasses.field(default_factory=dict)
    data: str = "synthetic"
    stage: int = 1
    steps: int = 1000
    out: str = "runs/atvsnet"
    resume: bool = False
    init: str | None = None
    views: int | None = None
    batch_size: int = 4
    height: int = 64
    width: int = 96
    num_planes: int | None = None
    planes: str = "camera"
    lr: float = 1e-3
    lr_decay: float = 0.9
    lr_decay_every: int = 10_000
    optimizer: str = "rmsprop"
    seed: int = 0
    augment: bool = True
    synthetic: dict[str, Any] = dataclasses.field(default_factory=dict)
    read: dict[str, Any] = dataclasses.field(default_factory=dict)
    log_every: int = 10
    checkpoint_every: int = 200
    workers: int = 0
    device: str = "auto"
    amp: bool | None = None
    progress: bool = True
    precision: str = "auto"

    def __post_init__(self) -> None:
        if self.config not in CONFIGS:
            raise ValueError(f"--config must be one of {sorted(CONFIGS)}, got {self.config!r}")
        if self.stage not in (1, 2):
            raise ValueError(f"--stage must be 1 or 2, got {self.stage!r}")
        for name in ("steps", "batch_size", "log_every", "checkpoint_every", "lr_decay_every"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(self, name)}")
        if self.views is None:
            self.views = 2 if self.stage == 1 else 3
        if self.planes not in PLANE_PROTOCOLS:
            raise ValueError(f"--planes must be one of {PLANE_PROTOCOLS}, got {self.planes!r}")
        if self.views < 2:
            raise ValueError(f"--views must be >= 2, got {self.views}")
        from atvsnet.precision import PRECISIONS

        if self.precision not in PRECISIONS:
            raise ValueError(f"--precision must be one of {PRECISIONS}, got {self.precision!r}")
        network_size((self.height, self.width), (self.height, self.width))  # checks multiples of 32


# -- config overrides ----------------------------------------------------------------------------

def _parse_value(text: str) -> Any:
    low = text.strip().lower()
    if low in ("true", "yes", "on"):
        return True
    if low in ("false", "no", "off"):
        return False
    if low in ("none", "null"):
        return None
    if "," in text:
        return tuple(_parse_value(t) for t in text.split(",") if t.strip())
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return text.strip()


def parse_overrides(items: list[str] | None, base: ATVSNetConfig | None = None) -> dict[str, Any]:
    """``["aggregation=mean", "refine=false"]`` -> ``{"aggregation": "mean", "refine": False}``.

    Values: ``true/false``, ``none``, ints, floats, comma-separated tuples, else strings. A field
    whose value in ``base`` is a tuple always gets a tuple (``refine_inputs=V_p`` -> ``("V_p",)``).

    Raises:
        ValueError: not ``key=value``, or a key that is no ``ATVSNetConfig`` field.

    Example:
        >>> parse_overrides(["aggregation=mean", "refine=false", "aggregation_points=aam2"])
        {'aggregation': 'mean', 'refine': False, 'aggregation_points': ('aam2',)}
    """
    base = base or ATVSNetConfig.tiny()
    fields = {f.name for f in dataclasses.fields(ATVSNetConfig)}
    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep:
            raise ValueError(f"--set {item!r}: expected key=value")
        if key not in fields:
            raise ValueError(f"--set {item!r}: {key!r} is not an ATVSNetConfig field; known: {sorted(fields)}")
        v = _parse_value(value)
        if isinstance(getattr(base, key), tuple) and not isinstance(v, tuple):
            v = () if v is None or v == "" else (v,)
        out[key] = v
    return out


def build_config(name: str, overrides: dict[str, Any] | None = None) -> ATVSNetConfig:
    """``ATVSNetConfig.<name>()`` with ``overrides`` replaced (validated by the config)."""
    if name not in CONFIGS:
        raise ValueError(f"--config must be one of {sorted(CONFIGS)}, got {name!r}")
    return dataclasses.replace(CONFIGS[name](), **(overrides or {}))


# -- samples ---------------------------------------------------------------------------------------

def _generator(seed: int, index: int) -> torch.Generator:
    """The augmentation generator of sample ``index``: a pure function of ``(seed, index)``."""
    return torch.Generator().manual_seed((int(seed) * 1_000_003 + int(index)) % 2**63)


class _Samples(Dataset):
    """Index -> a training scene at the training size, augmented with its own seeded generator."""

    def __init__(self, source, size: tuple[int, int], seed: int, do_augment: bool, planes: str = "camera"):
        self.source, self.size, self.seed, self.do_augment, self.planes = source, size, seed, do_augment, planes

    def __getitem__(self, index: int):
        scene = resize_scene(with_plane_range(self.source.scene(index), self.planes), self.size)
        if self.do_augment:  # the release's: per view gamma, brightness, colour gains
            scene = scene.replace(images=photometric_augment(scene.images, generator=_generator(self.seed, index)))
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
    state = {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()}
    if device.type == "cuda":
        state["cuda"] = torch.cuda.get_rng_state(device)
    return state


def _set_rng_state(state: dict[str, Any], device: torch.device) -> None:
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])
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


def _truncate_metrics(path: Path, step: int) -> None:
    """Drop lines of steps after ``step`` (written after the last checkpoint of a crashed run)."""
    if not path.exists():
        return
    keep = [ln for ln in path.read_text().splitlines() if ln.strip() and json.loads(ln)["step"] <= step]
    path.write_text("".join(ln + "\n" for ln in keep))


def _options_dict(opts: TrainOptions) -> dict[str, Any]:
    return dataclasses.asdict(opts)


# -- the loop ------------------------------------------------------------------------------------

def train(opts: TrainOptions) -> dict[str, Any]:
    """Train as ``opts`` says; return a summary (steps, last loss, seconds, checkpoint path).

    Raises:
        FileExistsError: ``out`` already holds a checkpoint and ``resume`` is off.
        ValueError: stage 2 without ``init`` (and nothing to resume), bad options.
    """
    ctx = setup(opts.device)
    try:
        return _train(opts, ctx)
    finally:
        teardown(ctx)


def _train(opts: TrainOptions, ctx: DistContext) -> dict[str, Any]:
    out = Path(opts.out)
    last = out / ckpt_io.LAST
    device = ctx.device
    resume_state = None
    if last.exists():
        if not opts.resume:
            raise FileExistsError(f"--out {out}: holds {ckpt_io.LAST} already; pass --resume or another --out")
        resume_state = ckpt_io.load_checkpoint(last, map_location="cpu")

    _seed_everything(opts.seed)
    if resume_state is not None:
        config = ckpt_io.config_from_dict(resume_state["config"])
    elif opts.stage == 2:
        if opts.init is None:
            raise ValueError("--stage 2 needs --init CKPT (the stage-1 weights) or a run to --resume")
        init = ckpt_io.load_checkpoint(opts.init, map_location="cpu")
        config = ckpt_io.config_from_dict(init["config"])
        if opts.overrides:
            config = dataclasses.replace(config, **opts.overrides)
    else:
        config = build_config(opts.config, opts.overrides)
    num_planes = int(opts.num_planes or config.num_planes)
    if num_planes % 8:
        raise ValueError(f"--num-planes must be a multiple of 8, got {num_planes}")

    model = ATVSNet(config)
    if resume_state is None and opts.stage == 2:
        missing, _ = model.load_state_dict(init["model"], strict=False)
        stage1_missing = [k for k in missing if not k.startswith(("aam1.", "aam2."))]
        if stage1_missing:
            raise ValueError(f"--init {opts.init}: lacks weights {stage1_missing[:5]}")
    if opts.stage == 2:
        freeze_two_view(model)
    model.to(device)
    params = [p for p in model.parameters() if p.requires_grad]
    optimizer = make_optimizer(params, lr=opts.lr, name=opts.optimizer)
    scheduler = make_scheduler(optimizer, decay=opts.lr_decay, every=opts.lr_decay_every)
    autocast, scaler = _amp(device, opts.amp, opts.precision)
    amp_used = autocast is not None

    step = 0
    if resume_state is not None:
        model.load_state_dict(resume_state["model"])
        optimizer.load_state_dict(resume_state["optimizer"])
        scheduler.load_state_dict(resume_state["scheduler"])
        if resume_state.get("scaler"):
            scaler.load_state_dict(resume_state["scaler"])
        step = int(resume_state["step"])
        before = resume_state.get("train") or {}
        changed = {k: (before.get(k), v) for k, v in (("batch_size", opts.batch_size), ("world_size", ctx.world_size),
                                                      ("data", opts.data), ("seed", opts.seed)) if before.get(k) != v}
        if changed and ctx.is_main:
            warnings.warn(f"--resume with changed settings {changed}: the run continues, but the samples of the "
                          "remaining steps differ from an uninterrupted run")
        rng = resume_state["rng"]
        _set_rng_state(rng[ctx.rank] if isinstance(rng, list) and ctx.rank < len(rng) else
                       (rng[0] if isinstance(rng, list) else rng), device)
    net = model
    if ctx.distributed:
        # with V = 2 the aggregation modules are the identity and get no gradient: let DDP know
        net = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None, find_unused_parameters=True
        )
    net.train()

    if ctx.is_main:
        out.mkdir(parents=True, exist_ok=True)
        (out / "options.json").write_text(json.dumps(_options_dict(opts), indent=2, default=str) + "\n")
        _truncate_metrics(out / METRICS, step)
    ctx.barrier()

    def save() -> None:
        # every rank's RNG state (gathered as a list); rank 0 writes
        states = [_rng_state(device)]
        if ctx.distributed:
            states = [None] * ctx.world_size
            torch.distributed.all_gather_object(states, _rng_state(device))
        if ctx.is_main:
            ckpt_io.save_atomic({
                "format": ckpt_io.FORMAT,
                "config": ckpt_io.config_to_dict(config),
                "model": model.state_dict(),
                "optimizer": optimizer.state_dict(),
                "scheduler": scheduler.state_dict(),
                "scaler": scaler.state_dict() if scaler.is_enabled() else None,
                "step": step,
                "sampler": {"position": step * opts.batch_size * ctx.world_size, "seed": opts.seed},
                "rng": states,
                "train": {**_options_dict(opts), "num_planes": num_planes, "world_size": ctx.world_size},
            }, last)
        ctx.barrier()

    bar = None
    if ctx.is_main and opts.progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=opts.steps, initial=step, desc=f"train stage {opts.stage}", unit="step",
                   dynamic_ncols=True, mininterval=1.0 if sys.stderr.isatty() else 30.0)
    log = open(out / METRICS, "a") if ctx.is_main else None
    t_start = time.perf_counter()
    t_log, steps_since_log, loss_sum = t_start, 0, 0.0
    start_step = step
    loss_value = math.nan
    try:
        for batch in _loader(opts, num_planes, step, ctx):
            batch: Batch = batch.to(device)
            target = batch.disparity  # (B, 1, H, W)
            output = None
            if autocast is not None:
                try:
                    with autocast():
                        output = net(batch.images, batch.K, batch.cam_T_world, batch.planes,
                                     intermediates=opts.stage == 1)
                except mvsgeom.ShapeError as e:  # geometry fed mixed dtypes under autocast
                    if step != start_step:
                        raise
                    warnings.warn(f"AMP disabled: the model is not autocast-safe ({e}); training in float32")
                    autocast, amp_used = None, False
                    scaler = torch.amp.GradScaler(device.type, enabled=False)
            if output is None:
                output = net(batch.images, batch.K, batch.cam_T_world, batch.planes, intermediates=opts.stage == 1)
            output.disparity = output.disparity.float()
            output.stack_disparities = tuple(d.float() for d in output.stack_disparities)
            loss = atvsnet_loss(output, target, intermediate=opts.stage == 1)
            optimizer.zero_grad(set_to_none=True)
            scaler.scale(loss).backward()
            scaler.step(optimizer)
            scaler.update()
            scheduler.step()
            step += 1
            steps_since_log += 1
            loss_value = float(loss.detach())
            loss_sum += loss_value
            if not math.isfinite(loss_value):
                raise FloatingPointError(f"step {step}: the loss is {loss_value}; lower --lr or check the data")
            if step % opts.log_every == 0 or step == opts.steps:
                now = time.perf_counter()
                record = {
                    "step": step,
                    "loss": ctx.mean(loss_value),
                    "loss_avg": ctx.mean(loss_sum / steps_since_log),  # over the steps since the last line
                    "l1_disparity": ctx.mean(float(masked_l1(output.disparity.detach(), target))),
                    "lr": optimizer.param_groups[0]["lr"],
                    "seconds_per_step": (now - t_log) / steps_since_log,
                    "elapsed_s": now - t_start,
                }
                t_log, steps_since_log, loss_sum = now, 0, 0.0
                if log is not None:
                    log.write(json.dumps(record) + "\n")
                    log.flush()
            if bar is not None:
                bar.update(1)
                bar.set_postfix(loss=f"{loss_value:.4g}")
            if step % opts.checkpoint_every == 0 and step < opts.steps:
                save()
        save()
    finally:
        if bar is not None:
            bar.close()
        if log is not None:
            log.close()
    return {
        "steps": step,
        "steps_this_run": step - start_step,
        "loss": loss_value,
        "seconds": time.perf_counter() - t_start,
        "checkpoint": str(last),
        "world_size": ctx.world_size,
        "amp": amp_used,
        "device": str(device),
    }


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
    rows = [json.loads(ln) for ln in Path(metrics).read_text().splitlines() if ln.strip()]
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
