"""The options of ``atvsnet train`` (:class:`TrainOptions`), their checks, and the parsers of
``--set`` / ``--synthetic`` / ``--read`` values.

A field's metadata holds its ``help``, optionally its ``flag``, ``choices`` and ``resume="fixed"``
(a resumed run must keep it): ``atvsnet.cli`` builds the flags, :func:`resume_changes` compares.
"""

from __future__ import annotations

import contextlib
import dataclasses
import inspect
import json
import math
import os
from pathlib import Path
from typing import Any

from atvsnet.config import ATVSNetConfig
from atvsnet.precision import PRECISIONS
from mvsgeom import PLANE_PROTOCOLS

LOSSES = ("supervised", "self-supervised", "mixed")
CONFIGS = {"tiny": ATVSNetConfig.tiny, "small": ATVSNetConfig.small, "paper": ATVSNetConfig.paper}
MAX_LR = 1.0

__all__ = ["LOSSES", "CONFIGS", "TrainOptions", "parse_value", "parse_overrides", "parse_key_values", "build_config",
           "check_out_path", "check_source_options", "resume_changes"]


def _opt(default: Any = None, help: str = "", *, factory: Any = None, **meta: Any) -> Any:
    meta = {"help": help, **meta}
    if factory is not None:
        return dataclasses.field(default_factory=factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


@dataclasses.dataclass
class TrainOptions:
    """Everything ``atvsnet train`` takes (the CLI flags of the same names; the help of each is
    in its field's metadata, ``dataclasses.fields(TrainOptions)``).

    Example:
        >>> TrainOptions(stage=2).views, TrainOptions().views
        (3, 2)
    """

    config: str = _opt("tiny", "base model config", choices=sorted(CONFIGS), resume="fixed")
    overrides: dict[str, Any] = _opt(help="override an ATVSNetConfig field (repeatable), e.g. --set aggregation=mean "
                                          "--set refine=false --set aggregation_points=aam2", factory=dict,
                                     flag="--set", metavar="KEY=VALUE", resume="fixed")
    data: str = _opt("synthetic", "synthetic | FORMAT:PATH (mvsnet, colmap, deepmvs, demon_pairs, release, "
                                  "demon_h5) | PATH (format detected); PATH a scene or a folder of scenes",
                     resume="fixed")
    stage: int = _opt(1, "training stage: 1 (two-view from scratch) or 2 (aggregation modules only, rest frozen)",
                      choices=[1, 2], resume="fixed")
    steps: int = _opt(1000, "total optimizer steps (a resumed run continues up to this count)")
    out: str = _opt("runs/atvsnet", "run folder (checkpoint-last.pt, metrics.jsonl, options.json; locked while "
                                    "the run lives)", required=True)
    resume: bool = _opt(False, "continue from OUT/checkpoint-last.pt if present (every setting that shapes the "
                               "model, optimizer or data must be as before)")
    init: str | None = _opt(None, "stage 2: the stage-1 checkpoint (file, run folder or shipped name); stage 1: "
                                   "weights to fine-tune (every weight trained; the checkpoint's config, --config unused)")
    views: int | None = _opt(None, "views per sample (default 2 in stage 1, 3 in stage 2)", resume="fixed")
    batch_size: int = _opt(4, "samples per step and process", resume="fixed")
    height: int = _opt(64, "training size HxW, multiples of 32", flag="--size", resume="fixed")
    width: int = _opt(96, "", flag=None, resume="fixed")
    num_planes: int | None = _opt(None, "D, a positive multiple of 8 (default: the config's num_planes)",
                                  resume="fixed")
    planes: str = _opt("camera", "plane protocol: camera (the scene's range; synthetic: exact GT min..max), "
                                 "demon_gt, eth3d_sparse, gt_minmax", choices=list(PLANE_PROTOCOLS),
                       metavar="PROTOCOL", resume="fixed")
    loss: str = _opt("supervised", "training objective: supervised (the paper's disparity L1 against the ground "
                                   "truth), self-supervised (mvsgeom.self_supervised_loss on the final disparity: "
                                   "calibrated images only, no depth needed), mixed (supervised + "
                                   "--self-supervised-weight x self-supervised)", choices=list(LOSSES),
                     resume="fixed")
    self_supervised_weight: float = _opt(1.0, "--loss mixed: weight of the self-supervised term (>= 0)",
                                         resume="fixed")
    lr: float = _opt(1e-3, f"learning rate, 0 < lr <= {MAX_LR}", resume="fixed")
    lr_decay: float = _opt(0.9, "learning-rate decay factor, 0 < f <= 1", resume="fixed")
    lr_decay_every: int = _opt(10_000, "steps per learning-rate decay", resume="fixed")
    optimizer: str = _opt("rmsprop", "optimizer (rmsprop: the paper's)", choices=["rmsprop", "adam"],
                          resume="fixed")
    seed: int = _opt(0, "seeds the model initialisation, the sample order and the augmentation", resume="fixed")
    augment: bool = _opt(True, "no photometric augmentation (the release's gamma, brightness, colour)",
                         resume="fixed")
    synthetic: dict[str, Any] = _opt(help="synthetic_scene option for --data synthetic (repeatable), e.g. "
                                          "--synthetic num_objects=2,5", factory=dict, metavar="KEY=VALUE",
                                     resume="fixed")
    read: dict[str, Any] = _opt(help="scene reader (read_scene) option (repeatable), e.g. --read intrinsics_scale=4 "
                                     "for DTU training cams, --read depth_resample=nearest", factory=dict,
                                metavar="KEY=VALUE", resume="fixed")
    log_every: int = _opt(10, "steps per metrics line")
    checkpoint_every: int = _opt(200, "steps per checkpoint (always one at the end)")
    workers: int = _opt(0, "DataLoader worker processes (0: load in the training process)")
    device: str = _opt("auto", "auto (CUDA if present), cpu, cuda, cuda:1 ...")
    amp: bool | None = _opt(None, "mixed precision: on (bf16; fp16 on CUDA without bf16) or off (float32); "
                                  "default: as --precision says")
    precision: str = _opt("auto", "auto (bf16 autocast on CUDA and on CPUs with bf16 units, else fp32), fp32, bf16, "
                                  "fp16 (CUDA only); used when --amp/--no-amp is not given",
                          choices=list(PRECISIONS))
    progress: bool = _opt(True, "no progress bar")

    def __post_init__(self) -> None:
        bounds = {"lr": MAX_LR, "lr_decay": 1}
        for f in dataclasses.fields(self):
            flag, value = f.metadata.get("flag") or "--" + f.name.replace("_", "-"), getattr(self, f.name)
            if "choices" in f.metadata and value not in f.metadata["choices"]:
                raise ValueError(f"{flag} must be one of {f.metadata['choices']}, got {value!r}")
            if f.name in ("steps", "batch_size", "log_every", "checkpoint_every", "lr_decay_every") and int(value) < 1:
                raise ValueError(f"{flag} must be >= 1, got {value}")
            if f.name in bounds and not (math.isfinite(value) and 0 < value <= bounds[f.name]):
                raise ValueError(f"{flag} must be in (0, {bounds[f.name]}], got {value}")
        if not (math.isfinite(self.self_supervised_weight) and self.self_supervised_weight >= 0):
            raise ValueError(f"--self-supervised-weight must be finite and >= 0, got {self.self_supervised_weight}")
        if self.workers < 0:
            raise ValueError(f"--workers must be >= 0, got {self.workers}")
        if self.views is None:
            self.views = 2 if self.stage == 1 else 3
        if self.views < 2:
            raise ValueError(f"--views must be >= 2, got {self.views}")
        if self.num_planes is not None and (self.num_planes < 8 or self.num_planes % 8):
            raise ValueError(f"--num-planes must be a positive multiple of 8, got {self.num_planes}")
        from atvsnet.data import network_size

        network_size((self.height, self.width), (self.height, self.width))  # checks multiples of 32
        check_out_path(self.out, kind="dir", flag="--out")
        check_source_options(self.data, self.synthetic, self.read)


# -- values ----------------------------------------------------------------------------------------

_WORDS = {"true": True, "yes": True, "on": True, "false": False, "no": False, "off": False, "none": None, "null": None}


def parse_value(text: str) -> Any:
    """A ``KEY=VALUE`` value: ``true/false``, ``none``, ints, floats, comma-separated tuples, else
    the string.

    Example:
        >>> parse_value("2,5"), parse_value("off"), parse_value("0.5"), parse_value("nearest")
        ((2, 5), False, 0.5, 'nearest')
    """
    low = text.strip().lower()
    if low in _WORDS:
        return _WORDS[low]
    if "," in text:
        return tuple(parse_value(t) for t in text.split(",") if t.strip())
    for cast in (int, float):
        with contextlib.suppress(ValueError):
            return cast(text)
    return text.strip()


def _pairs(items: list[str] | None, flag: str):
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"{flag} {item!r}: expected key=value")
        yield item, key.strip(), parse_value(value)


def parse_key_values(items: list[str] | None, flag: str) -> dict[str, Any]:
    """``["a=1", "b=x,y"]`` -> ``{"a": 1, "b": ("x", "y")}`` (``--synthetic`` / ``--read``);
    ``dtype=float64`` becomes the torch dtype. ValueError naming ``flag`` for a bad item or dtype.

    Example:
        >>> parse_key_values(["num_objects=1,2", "dtype=float64"], "--read")
        {'num_objects': (1, 2), 'dtype': torch.float64}
    """
    out = {key: value for _, key, value in _pairs(items, flag)}
    if isinstance(out.get("dtype"), str):
        import torch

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
            raise ValueError(f"--set {item!r}: {key!r} is not an ATVSNetConfig field; known: {sorted(fields)}")
        if isinstance(getattr(base, key), tuple) and not isinstance(v, tuple):
            v = () if v is None or v == "" else (v,)
        out[key] = v
    return out


def build_config(name: str, overrides: dict[str, Any] | None = None) -> ATVSNetConfig:
    """``ATVSNetConfig.<name>()`` with ``overrides`` replaced (validated by the config)."""
    if name not in CONFIGS:
        raise ValueError(f"--config must be one of {sorted(CONFIGS)}, got {name!r}")
    return dataclasses.replace(CONFIGS[name](), **(overrides or {}))


# -- checks before any work ----------------------------------------------------------------------

def check_out_path(path: str | Path, *, kind: str, flag: str = "--out") -> Path:
    """Refuse, naming ``flag``, an output path that cannot be a ``kind="dir"`` (existing or to be
    made) or a ``"file"``, or whose nearest existing ancestor is no writable folder.

    Example:
        >>> import tempfile, os
        >>> f = os.path.join(tempfile.mkdtemp(), "a_file")
        >>> _ = open(f, "w").write("x")
        >>> try:
        ...     check_out_path(os.path.join(f, "run"), kind="dir")
        ... except ValueError as e:
        ...     print("is a file" in str(e))
        True
    """
    p = Path(path)
    if p.exists():
        if kind == "dir" and not p.is_dir():
            raise ValueError(f"{flag} {p}: is a file, but a folder is needed")
        if kind == "file" and p.is_dir():
            raise ValueError(f"{flag} {p}: is a folder, but a file is needed")
    parent = p.parent if not p.exists() else (p if kind == "dir" else p.parent)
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
        >>> try:
        ...     check_source_options("synthetic", {"foo": 1}, {})
        ... except ValueError as e:
        ...     print(str(e)[:33])
        --synthetic foo=1: unknown option
    """
    from mvsgeom.io import FORMATS
    from mvsgeom.synthetic import synthetic_scene

    fmt = data.partition(":")[0] if ":" in data else "auto"
    readers = [FORMATS[fmt][1]] if fmt in FORMATS else [r for _, r, _ in FORMATS.values()]
    sets = [_keywords(r, ("path", "views")) for r in readers]
    renderer = _keywords(synthetic_scene, ("seed", "views", "height", "width", "textures"))
    for flag, options, known in (("--synthetic", synthetic, renderer),
                                 ("--read", read, None if None in sets else set().union(*sets))):
        for key, value in options.items():
            if known is not None and key not in known:
                raise ValueError(f"{flag} {key}={value}: unknown option; known: {sorted(known)}")


def resume_changes(before: dict[str, Any], opts: TrainOptions, **resolved: Any) -> list[str]:
    """The ``resume="fixed"`` settings (and ``resolved`` ones such as ``num_planes``,
    ``world_size``) in which ``opts`` differs from the run's stored options ``before``,
    as ``"--flag OLD (now NEW)"``; keys the stored options lack are not compared.

    Example:
        >>> resume_changes(dataclasses.asdict(TrainOptions()), TrainOptions(config="paper", steps=5))
        ["--config 'tiny' (now 'paper')"]
    """
    now = {f.name: getattr(opts, f.name) for f in dataclasses.fields(opts) if f.metadata.get("resume") == "fixed"}
    now.update(resolved)
    out = []
    for key, value in now.items():
        if key in before and _norm(before[key]) != _norm(value):
            flag = {"overrides": "--set", "height": "--size (height)", "width": "--size (width)"}.get(
                key, "--" + key.replace("_", "-"))
            out.append(f"{flag} {_norm(before[key])!r} (now {_norm(value)!r})")
    return out


def _norm(value: Any) -> Any:
    return json.loads(json.dumps(value, default=str, sort_keys=True))

