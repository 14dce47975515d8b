"""The options of every ``atvsnet`` command (:class:`TrainOptions`, :class:`EvaluateOptions`,
...; a class's docstring is its command's description), their checks, and the parsers of
``--set`` / ``--synthetic`` / ``--read`` values.

A field's metadata holds its ``help`` and optionally its ``flag`` (``None``: none), ``choices``,
``metavar``, ``required``, the checks ``least`` (a minimum), ``multiple`` (a positive multiple),
``bound`` (in ``(0, bound]``), ``kind`` (an output ``"dir"`` or ``"file"``), and
``resume="fixed"`` (a resumed run must keep it): ``atvsnet.cli`` builds the flags,
:class:`Options` checks the values, :func:`resume_changes` compares.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import os
from pathlib import Path
from typing import Any

import torch

from atvsnet import weights
from atvsnet.pipelines.adapt import ADAPT_VIEWS, LR, PSEUDO_WEIGHT, STEPS, TRAINABLE
from atvsnet.nn.config import ATVSNetConfig
from atvsnet.pipelines.checkpoint import MAX_PLANES, plain
from atvsnet.pipelines.data import network_size, parse_mixture, parse_size, parse_value
from atvsnet.pipelines.evaluate import BASELINES
from atvsnet.pipelines.precision import PRECISIONS
from mvsgeom import FUSION_PRESETS, PLANE_PROTOCOLS, check_choice
from mvsgeom.io import FORMATS
from mvsgeom.synthetic import PhotoSceneOptions, synthetic_scene
from atvsnet.pipelines import sample
from atvsnet.pipelines.sample import check_sample
from atvsnet.pipelines.sfm import CAMERA_MODELS, RECONSTRUCT_PLANES, check_lens_options

LOSSES = ("supervised", "self-supervised", "mixed")
CONFIGS = {"tiny": ATVSNetConfig.tiny, "small": ATVSNetConfig.small, "paper": ATVSNetConfig.paper}
MAX_LR = 1.0

__all__ = [
    "LOSSES",
    "CONFIGS",
    "Options",
    "TrainOptions",
    "EvaluateOptions",
    "PredictOptions",
    "AdaptOptions",
    "FuseOptions",
    "DemoOptions",
    "BlendOptions",
    "SampleOptions",
    "ReconstructOptions",
    "flag_of",
    "parse_value",
    "parse_overrides",
    "parse_key_values",
    "build_config",
    "check_out_path",
    "check_source_options",
    "resume_changes",
]


def _opt(default: Any = None, help: str = "", *, factory: Any = None, **meta: Any) -> Any:
    value = {"default": default} if factory is None else {"default_factory": factory}
    return dataclasses.field(**value, metadata={"help": help, **meta})


def flag_of(field: dataclasses.Field) -> str | None:
    """The command-line flag of an option field: ``metadata["flag"]``, else ``--the-name``."""
    return field.metadata.get("flag", "--" + field.name.replace("_", "-"))


@dataclasses.dataclass
class Options:
    """The base of the option classes: checks every field against its metadata (see the module).
    ``threads`` is every command's.

    Example:
        >>> DemoOptions(out="out/demo", scenes=0)
        Traceback (most recent call last):
        ValueError: --scenes must be >= 1, got 0
    """

    threads: int | None = _opt(
        None,
        "torch threads (default: the cores available to the process / its xdist or DDP siblings)",
        least=1,
    )

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            m, value, flag = f.metadata, getattr(self, f.name), flag_of(f)
            if value is None:
                continue
            if "choices" in m and value not in m["choices"]:
                raise ValueError(f"{flag} must be one of {m['choices']}, got {value!r}")
            if "least" in m and not (math.isfinite(value) and value >= m["least"]):
                finite = "finite and " if isinstance(value, float) else ""
                raise ValueError(f"{flag} must be {finite}>= {m['least']}, got {value}")
            if "multiple" in m and (value < m["multiple"] or value % m["multiple"]):
                raise ValueError(
                    f"{flag} must be a positive multiple of {m['multiple']}, got {value}"
                )
            if "most" in m and value > m["most"]:
                raise ValueError(f"{flag} must be at most {m['most']}, got {value}")
            if "bound" in m and not (math.isfinite(value) and 0 < value <= m["bound"]):
                raise ValueError(f"{flag} must be in (0, {m['bound']}], got {value}")
            if "kind" in m:
                check_out_path(value, kind=m["kind"], flag=flag)


_PRECISION = (
    "the network's precision: auto (bf16 autocast on CUDA and on CPUs with AMX-BF16 units, else fp32), "
    "fp32, bf16, fp16 (CUDA only); geometry, soft-argmax, losses and metrics stay float32"
)
_PLANES = (
    "plane protocol: camera (the scene's range; synthetic: exact GT min..max), demon_gt, eth3d_sparse, "
    "gt_minmax"
)
_SET = (
    "override an ATVSNetConfig field (repeatable), e.g. --set aggregation=mean --set refine=false "
    "--set aggregation_points=aam2"
)
_READ = (
    "scene reader (read_scene) option (repeatable), e.g. --read intrinsics_scale=4 for DTU training cams, "
    "--read depth_resample=nearest"
)
_DEVICE = "auto (CUDA if present), cpu, cuda, cuda:1 ..."
_CHECKPOINT = (
    f"checkpoint file, run folder or shipped name (default: the shipped {weights.DEFAULT})"
)


@dataclasses.dataclass
class _Compute(Options):
    """Where and how the network runs: the commands that run it (train, evaluate, predict, adapt,
    demo, reconstruct)."""

    device: str = _opt("auto", _DEVICE)
    precision: str = _opt("auto", _PRECISION, choices=list(PRECISIONS))
    progress: bool = _opt(True, "no progress bar")


@dataclasses.dataclass
class _Weights(Options):
    """The network's weights (:func:`atvsnet.pipelines.checkpoint.checkpoint_name`: none named is
    the shipped default)."""

    checkpoint: str | None = _opt(None, _CHECKPOINT)


@dataclasses.dataclass
class TrainOptions(_Compute):
    """Train A-TVSNet. Stage 1: the two-view network from scratch (V = 2, loss 0.8 l(d^R) + sum_k w_k
    l(d^k)). Stage 2: only AAM1/AAM2, the rest frozen, V = 3, loss 0.8 l(d^R). RMSProp, lr 1e-3 x 0.9
    every 10K steps. Checkpoints go to OUT/checkpoint-last.pt (atomic), metrics to OUT/metrics.jsonl;
    OUT is locked while the run lives. Under torchrun it trains with DDP.

    Example:
        >>> TrainOptions(stage=2).views, TrainOptions().views
        (3, 2)
    """

    config: str = _opt("tiny", "base model config", choices=sorted(CONFIGS), resume="fixed")
    overrides: dict[str, Any] = _opt(
        help=_SET, factory=dict, flag="--set", metavar="KEY=VALUE", resume="fixed"
    )
    data: str = _opt(
        "synthetic",
        "synthetic | FORMAT:PATH (mvsnet, colmap, deepmvs, demon_pairs, release, "
        "demon_h5) | PATH (format detected); PATH a scene or a folder of scenes",
        resume="fixed",
    )
    stage: int = _opt(
        1,
        "training stage: 1 (two-view from scratch) or 2 (aggregation modules only, rest frozen)",
        choices=[1, 2],
        resume="fixed",
    )
    steps: int = _opt(
        1000, "total optimizer steps (a resumed run continues up to this count)", least=1
    )
    out: str = _opt(
        "runs/atvsnet",
        "run folder (checkpoint-last.pt, metrics.jsonl, options.json; locked while the run lives)",
        required=True,
        kind="dir",
    )
    resume: bool = _opt(
        False,
        "continue from OUT/checkpoint-last.pt if present (every setting that shapes the "
        "model, optimizer or data must be as before)",
    )
    init: str | None = _opt(
        None,
        "stage 2: the stage-1 checkpoint (file, run folder or shipped name); stage 1: "
        "weights to fine-tune (every weight trained; the checkpoint's config, --config unused)",
    )
    views: int | None = _opt(
        None, "views per sample (default 2 in stage 1, 3 in stage 2)", least=2, resume="fixed"
    )
    batch_size: int = _opt(4, "samples per step and process", least=1, resume="fixed")
    height: int = _opt(64, "training size HxW, multiples of 32", flag="--size", resume="fixed")
    width: int = _opt(96, "", flag=None, resume="fixed")
    also_sizes: list[str] = _opt(
        help="another training size HxW (repeatable): the batches cycle through --size and these",
        factory=list,
        flag="--also-size",
        metavar="HxW",
        resume="fixed",
    )
    num_planes: int | None = _opt(
        None,
        f"D, a positive multiple of 8 up to {MAX_PLANES} (default: the config's num_planes)",
        multiple=8,
        most=MAX_PLANES,
        resume="fixed",
    )
    planes: str = _opt(
        "camera", _PLANES, choices=list(PLANE_PROTOCOLS), metavar="PROTOCOL", resume="fixed"
    )
    loss: str = _opt(
        "supervised",
        "training objective: supervised (the paper's disparity L1 against the ground "
        "truth), self-supervised (mvsgeom.self_supervised_loss on the final disparity: "
        "calibrated images only, no depth needed), mixed (supervised + "
        "--self-supervised-weight x self-supervised)",
        choices=list(LOSSES),
        resume="fixed",
    )
    self_supervised_weight: float = _opt(
        1.0, "--loss mixed: weight of the self-supervised term (>= 0)", least=0, resume="fixed"
    )
    lr: float = _opt(1e-3, f"learning rate, 0 < lr <= {MAX_LR}", bound=MAX_LR, resume="fixed")
    lr_decay: float = _opt(0.9, "learning-rate decay factor, 0 < f <= 1", bound=1, resume="fixed")
    lr_decay_every: int = _opt(10_000, "steps per learning-rate decay", least=1, resume="fixed")
    optimizer: str = _opt(
        "rmsprop", "optimizer (rmsprop: the paper's)", choices=["rmsprop", "adam"], resume="fixed"
    )
    seed: int = _opt(
        0, "seeds the model initialisation, the sample order and the augmentation", resume="fixed"
    )
    augment: bool = _opt(
        True,
        "no photometric augmentation (the release's gamma, brightness, colour)",
        resume="fixed",
    )
    synthetic: dict[str, Any] = _opt(
        help="synthetic_scene option for --data synthetic (repeatable), e.g. "
        "--synthetic num_objects=2,5",
        factory=dict,
        metavar="KEY=VALUE",
        resume="fixed",
    )
    read: dict[str, Any] = _opt(help=_READ, factory=dict, metavar="KEY=VALUE", resume="fixed")
    log_every: int = _opt(10, "steps per metrics line", least=1)
    checkpoint_every: int = _opt(200, "steps per checkpoint (always one at the end)", least=1)
    workers: int = _opt(0, "DataLoader worker processes (0: load in the training process)", least=0)

    def __post_init__(self) -> None:
        if self.views is None:
            self.views = 2 if self.stage == 1 else 3
        super().__post_init__()
        for flag, (h, w) in zip(["--size"] + ["--also-size"] * len(self.also_sizes), self.sizes):
            try:
                network_size((h, w), (h, w))  # checks multiples of 32
            except ValueError as e:
                raise ValueError(f"{flag} {h}x{w}: {e}") from None
        check_source_options(self.data, self.synthetic, self.read)

    @property
    def sizes(self) -> list[tuple[int, int]]:
        """The training sizes: ``--size``, then every ``--also-size``."""
        return [
            (self.height, self.width),
            *(parse_size(text, flag="--also-size") for text in self.also_sizes),
        ]


@dataclasses.dataclass
class _Network(_Compute, _Weights):
    """The checkpoint, the planes and the speed: shared by evaluate, predict and adapt; the data
    (evaluate's ``--data``, else ``FORMAT:SCENE``) must take the ``--read`` / ``--synthetic`` keys."""

    views: int = _opt(2, "views per sample, the reference included", least=2)
    size: tuple[int, int] | None = _opt(
        None,
        "network input size HxW, multiples of 32 (default: the nearest "
        "multiples of the input size; synthetic: 64x96)",
    )
    num_planes: int | None = _opt(
        None,
        f"D, a positive multiple of 8 up to {MAX_PLANES} (default: the checkpoint's training D)",
        multiple=8,
        most=MAX_PLANES,
    )
    planes: str = _opt("camera", _PLANES, choices=list(PLANE_PROTOCOLS), metavar="PROTOCOL")
    read: dict[str, Any] = _opt(help=_READ, factory=dict, metavar="KEY=VALUE")
    overrides: list[str] = _opt(help=_SET, factory=list, flag="--set", metavar="KEY=VALUE")

    def __post_init__(self) -> None:
        super().__post_init__()
        data = getattr(self, "data", None) or f"{self.format}:{self.scene}"
        check_source_options(data, getattr(self, "synthetic", {}), self.read)


@dataclasses.dataclass
class EvaluateOptions(_Network):
    """Evaluate with mvsgeom.depth_metrics per image and averaged (paper Table 1: L1, L1_inv, L1_rel,
    sc_inv, inlier_1/3/5/10). Prints a table with the protocol; --out writes JSON. --data synthetic
    evaluates fresh test seeds (never drawn in training)."""

    data: str = _opt(
        "synthetic",
        "synthetic (the test split) | synthetic:val | synthetic:train | FORMAT:PATH | PATH",
    )
    out: str | None = _opt(None, "write the metrics JSON here", kind="file")
    count: int | None = _opt(None, "samples (default: all; synthetic: 20)", least=1)
    baseline: str = _opt(
        "model",
        "model, median (constant depth = GT median, an oracle for the scale), untrained "
        "(the checkpoint's config with fresh weights)",
        choices=list(BASELINES),
    )
    start: int = _opt(0, "synthetic: first scene index of the split", least=0)
    seed: int = _opt(0, "init seed of --baseline untrained")
    synthetic: dict[str, Any] = _opt(
        help="synthetic_scene option changing the test split (the default style at 64x96)",
        factory=dict,
        metavar="KEY=VALUE",
    )
    per_image: bool = _opt(True, "print only the mean row")


@dataclasses.dataclass
class PredictOptions(_Network):
    """Predict OUT/depth/NAME.pfm, OUT/confidence/NAME.pfm and OUT/vis/NAME.png for every reference view
    of a scene (MVSNet format, or any detected format); sources from pair.txt; images resized to
    multiples of 32 and the depth brought back to the input size."""

    scene: str = _opt(
        None,
        "scene folder (MVSNet: images/, cams/, pair.txt; or any format read_scene detects)",
        required=True,
    )
    format: str = _opt("auto", "scene format (default: detected)")
    out: str = _opt(None, "output folder", required=True, kind="dir")
    adapt: int = _opt(
        0,
        "first adapt the network to the scene for STEPS self-supervised steps (atvsnet adapt)",
        metavar="STEPS",
        least=0,
    )


@dataclasses.dataclass
class AdaptOptions(PredictOptions):
    """Test-time adaptation (atvsnet.pipelines.adapt): self-supervised fine-tuning on the scene itself (every view
    in turn the reference; mvsgeom's photometric and smoothness loss plus the pseudo-label term from the
    scene's own classical_mvs depth), then predict's
    outputs with the adapted weights, plus OUT/adapted.pt and OUT/adapt.json (loss per step, time)."""

    adapt: int = _opt(0, flag=None)
    steps: int = _opt(STEPS, "step budget", least=0)
    max_seconds: float | None = _opt(None, "time budget in seconds (default none)")
    trainable: str = _opt("all", "what adapts", choices=list(TRAINABLE))
    lr: float = _opt(LR, "Adam learning rate (finite, > 0)", bound=MAX_LR)
    adapt_views: int = _opt(
        ADAPT_VIEWS,
        "views per adaptation sample (reference/source pairs by default; memory grows with "
        "it), at most --views",
        least=2,
    )
    pseudo_weight: float = _opt(
        PSEUDO_WEIGHT,
        "weight of the pseudo-label term (the scene's own classical_mvs depth where its "
        "consistency check keeps it); 0: off (1 was the better on the dev split, docs/training.md)",
        least=0,
    )


@dataclasses.dataclass
class FuseOptions(Options):
    """Fuse the depth maps written by `atvsnet predict` (PRED/depth/NAME.pfm, PRED/confidence/NAME.pfm)
    into one world point cloud with mvsgeom.fuse_depth_maps (geometric consistency filter), coloured
    by the scene's images, and write it as PLY."""

    pred: str = _opt(None, "output folder of atvsnet predict", required=True)
    scene: str = _opt(None, "the scene folder predict ran on (cameras and images)", required=True)
    format: str = _opt("auto", "scene format (default: detected)")
    out: str = _opt(None, "the .ply file to write", required=True, kind="file")
    preset: str = _opt("default", "fusion thresholds", choices=list(FUSION_PRESETS))
    conf_threshold: float | None = _opt(None, "override the preset's confidence threshold")
    min_consistent: int | None = _opt(None, "override the preset's view count")
    rel_depth: float | None = _opt(None, "override the preset's relative depth threshold")
    reproj_px: float | None = _opt(None, "override the preset's reprojection threshold")
    ascii: bool = _opt(False, "ASCII PLY (default binary)")


@dataclasses.dataclass
class BlendOptions(Options):
    """Blend the weights of two checkpoints of one network, (1 - t) A + t B per float tensor
    (atvsnet.pipelines.blend; docs/training.md, "Blending"), and write them as loadable weights."""

    a: str = _opt(None, "checkpoint A (weight 1 - t)", positional=True)
    b: str = _opt(
        None,
        "checkpoint B (weight t; its config, step and training options are kept)",
        positional=True,
    )
    t: float = _opt(None, "weight of B, in [0, 1]", required=True)
    out: str = _opt(None, "the blended weights (.pt)", required=True, kind="file")
    max_side: int | None = _opt(
        None, "set the config's max_side (the default network size)", least=32
    )


@dataclasses.dataclass
class DemoOptions(_Compute, _Weights):
    """Render synthetic test scenes (never seen in training), predict their depth with the shipped
    default weights, and write DIR/panel.png (reference, GT, prediction, error) and
    DIR/metrics.json (model vs the GT-median constant)."""

    out: str = _opt(None, "output folder", required=True, kind="dir")
    scenes: int = _opt(4, "number of scenes", least=1)
    start: int = _opt(0, "first test-split scene index", least=0)


@dataclasses.dataclass
class SampleOptions(Options):
    """Render one photo-textured synthetic scene and write DIR/scene (MVSNet layout with exact depth,
    for predict / fuse / evaluate), DIR/photos (plain JPEGs, no cameras, for reconstruct) and
    DIR/gt_points.ply (the exact surface points)."""

    out: str = _opt(
        None,
        "output folder, new or empty (a sample is never mixed into an older one)",
        required=True,
        kind="dir",
    )
    views: int = _opt(sample.VIEWS, "number of views", least=2)
    height: int = _opt(
        sample.SIZE[0],
        "image size HxW (at least 8x8; the render must fit in memory)",
        flag="--size",
    )
    width: int = _opt(sample.SIZE[1], "", flag=None)
    seed: int = _opt(sample.SEED, "scene seed", least=0)

    def __post_init__(self) -> None:
        super().__post_init__()
        check_sample(
            self.out, seed=self.seed, views=self.views, height=self.height, width=self.width
        )


@dataclasses.dataclass
class ReconstructOptions(_Compute, _Weights):
    """From a folder of photos to a dense point cloud (the CPU suffices). Cameras by structure from motion
    (pycolmap, pip install mvsgeom-atvsnet[sfm]; lens distortion estimated, focal prior from EXIF, one
    camera per physical camera) or --cameras; sources and depth ranges from the sparse points (MVSNet's
    view selection); depth maps by --method; fusion. Writes DIR/scene (MVSNet layout, for predict /
    fuse), DIR/depth, DIR/confidence, DIR/fused.ply, DIR/preview.png, DIR/reconstruct.json, and
    COLMAP's log to DIR/sfm/colmap.log. Re-running resumes: stages and views made from the same inputs
    and settings are kept, the others made again. Under torchrun the ranks split the reference views."""

    photos: str = _opt(None, "folder of photos (jpg, png, tif)", positional=True)
    out: str = _opt(None, "output folder", required=True, kind="dir")
    cameras: str | None = _opt(
        None,
        "an existing COLMAP model (text or binary), MVSNet folder (cams/) or Middlebury "
        "*_par.txt instead of structure from motion",
    )
    camera_model: str = _opt(
        "auto",
        "SfM lens model (COLMAP's): auto = SIMPLE_RADIAL (one focal length, k1), or "
        "OPENCV for a K file with fx != fy",
        choices=list(CAMERA_MODELS),
    )
    intrinsics: str = _opt(
        "auto",
        "SfM intrinsics: auto (EXIF focal where present, else COLMAP's 1.2 x longer "
        "side; refined), exif (every photo's EXIF focal; refined), a focal length in "
        "pixels or a file with a 3x3 K (held fixed)",
        metavar="auto|exif|PX|KFILE",
    )
    refine_intrinsics: bool | None = _opt(
        None,
        "let bundle adjustment refine the --intrinsics focal length "
        "(default: refine auto / exif, hold a focal or K file fixed)",
    )
    depth_range: str | None = _opt(
        None,
        "MIN,MAX depth for cameras that carry none (e.g. a Middlebury *_par.txt)",
        metavar="MIN,MAX",
    )
    method: str = _opt(
        "classical",
        "depth maps: classical (mvsgeom.classical_mvs, training-free) or atvsnet (--checkpoint)",
        choices=["classical", "atvsnet"],
    )
    adapt: int = _opt(
        0,
        "--method atvsnet: first adapt the network to the scene for STEPS steps (atvsnet adapt's "
        "defaults: reference/source pairs, the pseudo-label term on)",
        metavar="STEPS",
        least=0,
    )
    max_size: int = _opt(640, "longest image side of the processing size", least=32)
    num_sources: int = _opt(4, "source views per reference", least=1)
    num_planes: int = _opt(
        RECONSTRUCT_PLANES,
        "depth hypotheses D (--method atvsnet: a multiple of 8)",
        least=2,
        most=MAX_PLANES,
    )
    scale: float = _opt(0.5, "classical: processing scale of classical_mvs")
    conf_threshold: float | None = _opt(None, "override the preset's (classical: 0)")
    min_consistent: int | None = _opt(
        None,
        "override the preset's view count (default: the preset's; at least 3 "
        "with SfM cameras and 4+ views)",
    )
    preset: str = _opt("default", "fusion thresholds", choices=list(FUSION_PRESETS))
    verbose: bool = _opt(False, "print COLMAP's log too (default: only to DIR/sfm/colmap.log)")

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.adapt and self.method != "atvsnet":
            raise ValueError(f"--adapt needs --method atvsnet, got {self.adapt} with {self.method}")
        if (
            self.method == "atvsnet"
        ):  # the network's own rule on D, before any structure from motion
            try:
                dataclasses.replace(ATVSNetConfig.tiny(), num_planes=self.num_planes)
            except ValueError as e:
                raise ValueError(f"--num-planes with --method atvsnet: {e}") from None
        _ = self.depth_range_values
        if self.cameras is None:
            check_lens_options(self.camera_model, self.intrinsics)  # refused before any work

    @property
    def depth_range_values(self) -> tuple[float, float] | None:
        """``--depth-range`` as ``(min, max)``, checked (0 < min < max, finite)."""
        if self.depth_range is None:
            return None
        try:
            lo, hi = (float(v) for v in str(self.depth_range).split(","))
        except ValueError:
            raise ValueError(
                f"--depth-range must be MIN,MAX (two numbers), got {self.depth_range!r}"
            ) from None
        if not (math.isfinite(hi) and 0 < lo < hi):
            raise ValueError(f"--depth-range must have 0 < MIN < MAX, got {self.depth_range!r}")
        return lo, hi


# -- values ----------------------------------------------------------------------------------------


def _pairs(items: list[str] | None, flag: str):
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"{flag} {item!r}: expected key=value")
        yield item, key.strip(), parse_value(value)


def parse_key_values(items: list[str] | None, flag: str) -> dict[str, Any]:
    """``["a=1", "b=x,y"]`` -> ``{"a": 1, "b": ("x", "y")}`` (``--synthetic`` / ``--read``);
    ``dtype=float64`` becomes the torch dtype; ``photo.lights=none`` goes into ``out["photo"]``.
    ValueError naming ``flag`` for a bad item or dtype.

    Example:
        >>> parse_key_values(["num_objects=1,2", "dtype=float64"], "--read")
        {'num_objects': (1, 2), 'dtype': torch.float64}
        >>> parse_key_values(["style=mixed", "photo.lights=none", "photo.planes=demon_gt"], "--synthetic")
        {'style': 'mixed', 'photo': {'lights': None, 'planes': 'demon_gt'}}
    """
    out: dict[str, Any] = {}
    for item, key, value in _pairs(items, flag):
        group, dot, field = key.partition(".")
        if dot and not (
            group == "photo" and field and isinstance(out.setdefault("photo", {}), dict)
        ):
            raise ValueError(f"{flag} {item!r}: only photo.FIELD keys may have a dot")
        (out["photo"] if dot else out)[field if dot else key] = value
    if isinstance(out.get("dtype"), str):
        if not isinstance(getattr(torch, out["dtype"], None), torch.dtype):
            raise ValueError(f"{flag} dtype={out['dtype']}: not a torch dtype")
        out["dtype"] = getattr(torch, out["dtype"])
    return out


def parse_overrides(items: list[str] | None, base: ATVSNetConfig | None = None) -> dict[str, Any]:
    """``--set`` items -> ``ATVSNetConfig`` overrides, values as :func:`parse_value`; a field
    that is a tuple in ``base`` always gets a tuple. ValueError for a bad item or unknown field.

    Example:
        >>> parse_overrides(["aggregation=mean", "refine=false", "aggregation_points=aam2"])
        {'aggregation': 'mean', 'refine': False, 'aggregation_points': ('aam2',)}
    """
    base = base or ATVSNetConfig.tiny()
    fields = {f.name for f in dataclasses.fields(ATVSNetConfig)}
    out: dict[str, Any] = {}
    for item, key, v in _pairs(items, "--set"):
        if key not in fields:
            raise ValueError(
                f"--set {item!r}: {key!r} is not an ATVSNetConfig field; known: {sorted(fields)}"
            )
        if isinstance(getattr(base, key), tuple) and not isinstance(v, tuple):
            v = () if v is None or v == "" else (v,)
        out[key] = v
    return out


def build_config(name: str, overrides: dict[str, Any] | None = None) -> ATVSNetConfig:
    """``ATVSNetConfig.<name>()`` with ``overrides`` replaced (validated by the config)."""
    check_choice("--config", name, tuple(sorted(CONFIGS)))
    return dataclasses.replace(CONFIGS[name](), **(overrides or {}))


# -- checks before any work ----------------------------------------------------------------------


def check_out_path(path: str | Path, *, kind: str, flag: str = "--out") -> Path:
    """Refuse, naming ``flag``, an output path that cannot be a ``kind="dir"`` (existing or to be
    made) or a ``"file"``, or whose nearest existing ancestor is no writable folder.

    Example:
        >>> check_out_path(__file__, kind="dir")
        Traceback (most recent call last):
        ValueError: --out ...options.py: is a file, but a folder is needed
    """
    p, word = Path(path), {True: "folder", False: "file"}
    if p.exists() and p.is_dir() != (kind == "dir"):
        raise ValueError(
            f"{flag} {p}: is a {word[p.is_dir()]}, but a {word[kind == 'dir']} is needed"
        )
    parent = p if p.exists() and kind == "dir" else p.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise ValueError(f"{flag} {p}: {parent} is a file, so nothing can be created below it")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f"{flag} {p}: the folder {parent} is not writable")
    return p


def _keywords(fn, drop: tuple[str, ...] = ()) -> set[str] | None:
    params = inspect.signature(fn).parameters.values()
    if any(q.kind is inspect.Parameter.VAR_KEYWORD for q in params):
        return None  # takes anything
    return {q.name for q in params if q.kind is not inspect.Parameter.VAR_POSITIONAL} - set(drop)


def check_source_options(data: str, synthetic: dict[str, Any], read: dict[str, Any]) -> None:
    """Refuse ``--synthetic`` / ``--read`` keys the renderer / scene reader does not take
    (ValueError naming the flag, the key and the keys known).

    Example:
        >>> check_source_options("synthetic", {"foo": 1}, {})
        Traceback (most recent call last):
        ValueError: --synthetic foo=1: unknown option; known: [...]
    """
    specs = [spec.partition("?")[0].removeprefix("pseudo:") for spec, _ in parse_mixture(data)]
    specs = ["mvsnet:" + s[len("photos:") :] if s.startswith("photos:") else s for s in specs]
    fmts = {spec.partition(":")[0] if ":" in spec else "auto" for spec in specs}
    readers = (
        [FORMATS[f][1] for f in fmts if f in FORMATS]
        if fmts <= set(FORMATS) | {"synthetic"}
        else []
    )
    readers = readers or [r for _, r, _ in FORMATS.values()]
    sets = [_keywords(r, ("path", "views")) for r in readers]
    renderer = _keywords(synthetic_scene, ("seed", "views", "height", "width", "textures"))
    for flag, options, known in (
        ("--synthetic", synthetic, renderer),
        ("--read", read, None if None in sets else set().union(*sets)),
    ):
        for key, value in options.items():
            if known is not None and key not in known:
                raise ValueError(f"{flag} {key}={value}: unknown option; known: {sorted(known)}")
    if isinstance(synthetic.get("photo"), dict):
        try:
            PhotoSceneOptions.from_mapping(synthetic["photo"])
        except (TypeError, ValueError) as e:
            raise ValueError(f"--synthetic photo.*: {e}") from None


def resume_changes(before: dict[str, Any], opts: TrainOptions, **resolved: Any) -> list[str]:
    """The ``resume="fixed"`` settings (and ``resolved`` ones such as ``num_planes``,
    ``world_size``) in which ``opts`` differs from the run's stored options ``before``,
    as ``"--flag OLD (now NEW)"``; keys the stored options lack are not compared.

    Example:
        >>> resume_changes(dataclasses.asdict(TrainOptions()), TrainOptions(config="paper", steps=5))
        ["--config 'tiny' (now 'paper')"]
    """
    now = {
        f.name: getattr(opts, f.name)
        for f in dataclasses.fields(opts)
        if f.metadata.get("resume") == "fixed"
    }
    now.update(resolved)
    out = []
    for key, value in now.items():
        if key in before and plain(before[key]) != plain(value):
            flag = {
                "overrides": "--set",
                "height": "--size (height)",
                "width": "--size (width)",
            }.get(key, "--" + key.replace("_", "-"))
            out.append(f"{flag} {plain(before[key])!r} (now {plain(value)!r})")
    return out
