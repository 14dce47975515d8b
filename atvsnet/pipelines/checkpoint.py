"""Checkpoints as plain data, read with ``torch.load(weights_only=True)`` and checked against
their config; every failure is a :class:`CheckpointError` naming the file (the format:
``docs/training.md``, "Checkpoints are data"). Shipped weights (``atvsnet.weights``) load by name."""

from __future__ import annotations

import dataclasses
import json
import math
import os
from pathlib import Path
from typing import Any

import torch
from mvsgeom.io import atomic_write

from atvsnet import weights
from atvsnet.nn.config import ATVSNetConfig
from atvsnet.nn.model import ATVSNet

FORMAT = "atvsnet-checkpoint/2"
LAST = "checkpoint-last.pt"
#: The most weights a checkpoint's config may declare (the paper's network has 3.27M).
MAX_PARAMETERS = 100_000_000
#: Upper bounds of a config's sizes (far above every preset: the paper's widths are 32, its units 8,
#: its D 128), so a config read from a file cannot ask for a network that takes hours to build.
MAX_CHANNELS, MAX_UNITS, MAX_POOLS, MAX_PLANES, MAX_SIDE = 1024, 64, 8, 4096, 16384
_CHANNEL_FIELDS = (
    "feature_channels",
    "fem_width",
    "low_level_channels",
    "crm_channels",
    "refine_channels",
    "norm_groups",
)
_MAX_DEPTH = 32

__all__ = [
    "FORMAT",
    "LAST",
    "CheckpointError",
    "save_atomic",
    "checkpoint_name",
    "load_checkpoint",
    "config_to_dict",
    "config_from_dict",
    "check_config_sizes",
    "MAX_PLANES",
    "check_weights",
    "check_stored_sizes",
    "model_from_checkpoint",
    "load_model",
    "load_pretrained",
    "save_weights",
    "export_weights",
    "training_planes",
    "plain",
]


class CheckpointError(ValueError):
    """A checkpoint that is missing, unreadable, not plain data or not fitting its config (names the file)."""


def plain(obj: Any) -> Any:
    """``obj`` as JSON-able plain data (tuples -> lists, other objects -> ``str``).

    Example:
        >>> plain({"size": (64, 96), "dtype": torch.float64})
        {'size': [64, 96], 'dtype': 'torch.float64'}
    """
    return json.loads(json.dumps(obj, default=str))


def save_atomic(obj: Any, path: str | os.PathLike) -> Path:
    """``torch.save(obj)`` to ``path`` (folder created) atomically; returns the path.

    Example:
        >>> import tempfile, os
        >>> p = save_atomic({"a": 1}, os.path.join(tempfile.mkdtemp(), "x.pt"))
        >>> torch.load(p, weights_only=True)["a"], sorted(os.listdir(p.parent))
        (1, ['x.pt'])
    """
    with atomic_write(path) as f:
        torch.save(obj, f)
    return Path(path)


def config_to_dict(config: ATVSNetConfig) -> dict[str, Any]:
    """``ATVSNetConfig`` -> plain dict (tuples become lists); :func:`config_from_dict` inverts it."""
    return plain(dataclasses.asdict(config))


def check_config_sizes(config: ATVSNetConfig) -> ATVSNetConfig:
    """``config`` if every size is within its bound (``MAX_CHANNELS``, ``MAX_UNITS``,
    ``MAX_POOLS``, ``MAX_PLANES``, ``MAX_SIDE``: far above every preset), else ValueError naming the
    field: a config read from a file cannot ask for a network that takes hours to build.

    Example:
        >>> import dataclasses
        >>> check_config_sizes(dataclasses.replace(ATVSNetConfig.tiny(), feature_channels=10**6))
        Traceback (most recent call last):
        ValueError: feature_channels must be <= 1024, got 1000000
    """
    c = config
    sizes = {n: (getattr(c, n), MAX_CHANNELS) for n in _CHANNEL_FIELDS}
    sizes |= {"low_level_units": (c.low_level_units, MAX_UNITS), "max_side": (c.max_side, MAX_SIDE)}
    sizes |= {"num_planes": (c.num_planes, MAX_PLANES), "spp_pools": (len(c.spp_pools), MAX_POOLS)}
    sizes |= {f"fem_units[{i}]": (u, MAX_UNITS) for i, u in enumerate(c.fem_units)}
    sizes |= {f"spp_pools[{i}]": (p, MAX_CHANNELS) for i, p in enumerate(c.spp_pools)}
    for name, (value, bound) in sizes.items():
        if value is not None and value > bound:
            raise ValueError(f"{name} must be <= {bound}, got {value!r}")
    return config


def config_from_dict(d: dict[str, Any]) -> ATVSNetConfig:
    """The config of a plain dict, its sizes bounded (:func:`check_config_sizes`); unknown keys
    are an error naming them.

    Example:
        >>> config_from_dict(config_to_dict(ATVSNetConfig.tiny())) == ATVSNetConfig.tiny()
        True
    """
    fields = {f.name for f in dataclasses.fields(ATVSNetConfig)}
    if unknown := sorted(set(d) - fields):
        raise CheckpointError(f"model config has unknown keys {unknown}; known: {sorted(fields)}")
    return check_config_sizes(
        ATVSNetConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})
    )


def check_weights(
    state: dict[str, Any],
    config: ATVSNetConfig,
    *,
    path: str | os.PathLike = "?",
    unknown: str = "ignore",
) -> None:
    """Refuse a network of more than :data:`MAX_PARAMETERS` weights, a tensor of the network stored
    with another shape or a non-real dtype (complex, integer), a tensor larger than the data stored
    for it (an expanded view) or a floating one with NaN / inf. Keys the network lacks are ignored
    (``unknown="ignore"``: weights an override leaves unused) or refused (``"refuse"``);
    :func:`model_from_checkpoint` reports missing ones. Shapes and sizes are checked before any
    value is read.

    Example:
        >>> m = ATVSNet(ATVSNetConfig.tiny())
        >>> check_weights(m.state_dict(), m.config)  # fits: no error
        >>> check_weights({"features.fem.stem.0.0.weight": torch.zeros(1)}, m.config, path="w.pt")
        Traceback (most recent call last):
        atvsnet.pipelines.checkpoint.CheckpointError: checkpoint w.pt: tensor '...' has shape (1,), ...
    """
    with torch.device("meta"):  # shapes only, nothing allocated
        state_dict = ATVSNet(config).state_dict()
    expected = {k: tuple(v.shape) for k, v in state_dict.items()}
    floating = {k for k, v in state_dict.items() if v.is_floating_point()}
    if (count := sum(math.prod(s) for s in expected.values())) > MAX_PARAMETERS:
        raise CheckpointError(
            f"checkpoint {path}: its config declares a network of {count:,} weights, more than "
            f"the {MAX_PARAMETERS:,} a checkpoint may ask for"
        )
    if unknown == "refuse" and (
        extra := sorted((repr(k) for k in state if k not in expected), key=str)
    ):
        raise CheckpointError(
            f"checkpoint {path}: model entries the config's network does not have: "
            f"{', '.join(extra[:6])}{' ...' if len(extra) > 6 else ''}"
        )
    for key, value in state.items():
        if not isinstance(value, torch.Tensor):
            raise CheckpointError(
                f"checkpoint {path}: model entry {key!r} is a {type(value).__name__}, not a tensor"
            )
        if key in expected and tuple(value.shape) != expected[key]:
            raise CheckpointError(
                f"checkpoint {path}: tensor {key!r} has shape {tuple(value.shape)}, but the "
                f"config needs {expected[key]}"
            )
        if key in expected and key in floating and not value.is_floating_point():
            raise CheckpointError(
                f"checkpoint {path}: tensor {key!r} has dtype {value.dtype}, but the network's "
                "is a real floating-point weight"
            )
    check_stored_sizes(state, path=path, where="model")
    for key, value in state.items():
        if key in expected and value.is_floating_point() and not bool(torch.isfinite(value).all()):
            raise CheckpointError(
                f"checkpoint {path}: tensor {key!r} has non-finite entries (NaN or inf)"
            )


def check_stored_sizes(
    obj: Any, *, path: str | os.PathLike = "?", where: str = "checkpoint"
) -> None:
    """Refuse any tensor in ``obj`` (nested dicts, lists, tuples) that declares more elements than its
    file stores (``torch.zeros(1).expand(10**6, 10**6)``: a terabyte view of 4 bytes), or is not a
    plain strided CPU / meta tensor, before anything reads it; :class:`CheckpointError` naming the entry.

    Example:
        >>> check_stored_sizes({"ok": torch.zeros(3), "bomb": torch.zeros(1).expand(10**6, 10**6)}, path="x.pt")
        Traceback (most recent call last):
        atvsnet.pipelines.checkpoint.CheckpointError: checkpoint x.pt: checkpoint['bomb'] declares ...
    """
    stack = [(where, obj, 0)]
    while stack:
        name, value, depth = stack.pop()
        if depth > _MAX_DEPTH:
            raise CheckpointError(
                f"checkpoint {path}: {name} is nested deeper than {_MAX_DEPTH} levels"
            )
        if isinstance(value, dict):
            stack.extend((f"{name}[{k!r}]", v, depth + 1) for k, v in value.items())
        elif isinstance(value, (list, tuple)):
            stack.extend((f"{name}[{i}]", v, depth + 1) for i, v in enumerate(value))
        elif isinstance(value, torch.Tensor):
            _check_tensor_storage(name, value, path)


def _check_tensor_storage(name: str, t: torch.Tensor, path: str | os.PathLike) -> None:
    if t.layout != torch.strided or t.is_quantized or t.is_nested:
        raise CheckpointError(
            f"checkpoint {path}: {name} is a {t.layout} tensor; checkpoints hold plain tensors"
        )
    if t.device.type == "meta":
        raise CheckpointError(f"checkpoint {path}: {name} is a meta tensor: it holds no data")
    if t.numel() == 0:
        return
    extent = t.storage_offset() + sum((n - 1) * abs(st) for n, st in zip(t.shape, t.stride())) + 1
    stored = t.untyped_storage().nbytes() // max(t.element_size(), 1)
    if t.numel() > stored or extent > stored:
        raise CheckpointError(
            f"checkpoint {path}: {name} declares shape {tuple(t.shape)} "
            f"({t.numel():,} elements) but the file stores {stored:,}: an expanded or "
            "overlapping view, not saved data"
        )


def checkpoint_name(name_or_path: str | os.PathLike | None) -> str | os.PathLike:
    """The checkpoint a command uses: ``name_or_path``, or the shipped ``weights.DEFAULT`` when
    none is named (the one default-checkpoint rule).

    Example:
        >>> checkpoint_name(None) == weights.DEFAULT, checkpoint_name("run/x.pt")
        (True, 'run/x.pt')
    """
    return weights.DEFAULT if name_or_path is None else name_or_path


def load_checkpoint(
    name_or_path: str | os.PathLike | None = None, *, map_location: Any = "cpu"
) -> dict[str, Any]:
    """Load and check the checkpoint dictionary of a file, a training folder (its
    ``checkpoint-last.pt``) or the name of shipped weights (``None``: :func:`checkpoint_name`)."""
    name_or_path = checkpoint_name(name_or_path)
    path = Path(name_or_path)
    path = path / LAST if path.is_dir() else path
    if not path.is_file():
        if str(name_or_path) not in weights.available():
            raise CheckpointError(
                f"checkpoint {str(name_or_path)!r}: no such file or training folder, and not the "
                f"name of shipped weights (available: {weights.available()})"
            )
        path = weights.path(str(name_or_path))
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # noqa: BLE001 - re-raised with the file name
        if type(e).__name__ == "UnpicklingError":
            raise CheckpointError(
                f"checkpoint {path}: refused, it is not plain data (tensors, numbers, strings, lists, dicts); "
                f"nothing of it was run ({str(e).splitlines()[0][:200]})"
            ) from None
        raise CheckpointError(
            f"checkpoint {path}: cannot be read ({type(e).__name__}: {e})"
        ) from None
    if not isinstance(ckpt, dict) or ckpt.get("format") not in ("atvsnet-checkpoint/1", FORMAT):
        raise CheckpointError(
            f"checkpoint {path}: not an atvsnet checkpoint (expected format {FORMAT!r})"
        )
    for key in ("config", "model"):
        if not isinstance(ckpt.get(key), dict):
            raise CheckpointError(f"checkpoint {path}: missing or malformed {key!r}")
    check_stored_sizes(ckpt, path=path)
    try:
        config = config_from_dict(ckpt["config"])
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"checkpoint {path}: bad model config: {e}") from None
    check_weights(ckpt["model"], config, path=path, unknown="refuse")
    ckpt["path"] = str(path)
    return ckpt


def model_from_checkpoint(
    ckpt: dict[str, Any], *, overrides: dict[str, Any] | None = None
) -> tuple[ATVSNet, ATVSNetConfig]:
    """``(model, config)`` of a checkpoint (CPU, eval mode), with optional config overrides;
    weights an override leaves unused are fine, missing or reshaped ones an error naming them."""
    path, config = ckpt.get("path", "?"), config_from_dict(ckpt["config"])
    if overrides:
        config = dataclasses.replace(config, **overrides)
        check_weights(ckpt["model"], config, path=path)
    model = ATVSNet(config)
    missing, _ = model.load_state_dict(ckpt["model"], strict=False)
    if missing:
        raise CheckpointError(
            f"checkpoint {path}: the config {overrides or {}} needs weights it lacks: "
            f"{missing[:6]}{' ...' if len(missing) > 6 else ''}"
        )
    return model.eval(), config


def load_model(
    name_or_path: str | os.PathLike | None = None,
    *,
    overrides: dict[str, Any] | None = None,
    map_location: Any = "cpu",
) -> tuple[ATVSNet, ATVSNetConfig, dict[str, Any]]:
    """``(model, config, checkpoint)`` from a file, training folder or shipped-weights name."""
    ckpt = load_checkpoint(name_or_path, map_location=map_location)
    return (*model_from_checkpoint(ckpt, overrides=overrides), ckpt)


def load_pretrained(name: str | None = None, *, map_location: Any = "cpu") -> ATVSNet:
    """The shipped model ``name`` (``atvsnet.weights.available()``; default ``weights.DEFAULT``), in
    eval mode, on the CPU (or ``map_location``); its config is ``model.config``. ``name`` is a plain
    name: a path (a folder, ``..``, absolute) is a :class:`CheckpointError` pointing to
    :func:`load_checkpoint` / :func:`load_model`, which take files.

    Example:
        >>> model = load_pretrained("tiny-synthetic")
        >>> model.config.crm_channels, model.training, load_pretrained().config.max_side
        (4, False, 320)
    """
    name = checkpoint_name(name)
    try:
        file = weights.path(name)  # a plain name only: a path is load_checkpoint's
    except ValueError as e:
        raise CheckpointError(f"load_pretrained: {e}") from None
    return load_model(file, map_location=map_location)[0]


def save_weights(
    config: ATVSNetConfig,
    state: dict[str, torch.Tensor],
    dst: str | os.PathLike,
    *,
    step: int = 0,
    train: Any = None,
    note: str | None = None,
) -> Path:
    """Write a model's inference part (config, weights on the CPU, step, training options, note) to
    ``dst`` atomically; :func:`export_weights` of a training checkpoint is what the package ships.

    Example:
        >>> import tempfile, os
        >>> m = ATVSNet(ATVSNetConfig.tiny())
        >>> p = save_weights(m.config, m.state_dict(), os.path.join(tempfile.mkdtemp(), "w.pt"), step=3)
        >>> sorted(load_checkpoint(export_weights(p, p.parent / "copy.pt")))
        ['config', 'format', 'model', 'note', 'path', 'step', 'train']
    """
    return save_atomic(
        {
            "format": FORMAT,
            "config": config_to_dict(config),
            "model": {k: v.detach().cpu().clone() for k, v in state.items()},
            "step": int(step),
            "train": plain(train),
            "note": note,
        },
        dst,
    )


def training_planes(ckpt: dict[str, Any] | None, config: ATVSNetConfig | None) -> int | None:
    """D a checkpoint runs with by default: its training D, else its config's (None without either)."""
    return ((ckpt or {}).get("train") or {}).get("num_planes") or (config and config.num_planes)


def export_weights(
    src: str | os.PathLike,
    dst: str | os.PathLike,
    *,
    note: str | None = None,
    max_side: int | None = None,
) -> Path:
    """:func:`save_weights` of the training checkpoint ``src`` (its example), ``max_side`` set in its config."""
    ckpt = load_checkpoint(src)
    config = config_from_dict(
        {**ckpt["config"], **({} if max_side is None else {"max_side": max_side})}
    )
    return save_weights(
        config, ckpt["model"], dst, step=ckpt.get("step", 0), train=ckpt.get("train"), note=note
    )
