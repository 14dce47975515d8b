"""Checkpoints: atomic writes, the model config round trip, and loading a model by path or name.

A checkpoint is one ``torch.save`` dictionary::

    {"format": "atvsnet-checkpoint/1",
     "config": {...},              # ATVSNetConfig as a plain dict (tuples as lists)
     "model": state_dict,
     "step": int,                  # optimizer steps taken
     "train": {...},               # the TrainOptions that produced it (plain dict), optional
     "optimizer", "scheduler", "scaler", "rng", "sampler": ...}   # training state, optional

Weights shipped inside the package (``atvsnet.weights``) hold only ``config``, ``model``, ``step``
and ``train``; ``load_model("tiny-synthetic")`` finds them by name.

Writes are atomic: the file is written to a temporary file in the same folder, flushed and
fsync'ed, then moved over the target with ``os.replace`` (atomic on POSIX), and the folder is
fsync'ed too. A crash mid-write leaves the previous checkpoint intact, never a broken one.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import torch
from mvsgeom.io import atomic_write

from atvsnet.config import ATVSNetConfig
from atvsnet.model import ATVSNet

FORMAT = "atvsnet-checkpoint/1"
LAST = "checkpoint-last.pt"

__all__ = [
    "FORMAT", "LAST", "CheckpointError", "save_atomic", "load_checkpoint", "config_to_dict",
    "config_from_dict", "model_from_checkpoint", "load_model", "resolve_checkpoint",
]


class CheckpointError(ValueError):
    """A checkpoint file is missing, unreadable or not an atvsnet checkpoint (names the file)."""


def save_atomic(obj: Any, path: str | os.PathLike) -> Path:
    """``torch.save(obj)`` to ``path`` atomically (temporary file + fsync + ``os.replace``).

    Args:
        obj: anything ``torch.save`` accepts.
        path: destination file; its folder is created if needed.

    Returns:
        The destination path.

    Example:
        >>> import tempfile, os
        >>> p = save_atomic({"a": 1}, os.path.join(tempfile.mkdtemp(), "x.pt"))
        >>> torch.load(p)["a"], sorted(os.listdir(p.parent))
        (1, ['x.pt'])
    """
    path = Path(path)
    with atomic_write(path) as f:
        torch.save(obj, f)
    return path


def config_to_dict(config: ATVSNetConfig) -> dict[str, Any]:
    """``ATVSNetConfig`` -> plain dict (tuples become lists, so it also serialises as JSON)."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(config).items()}


def config_from_dict(d: dict[str, Any]) -> ATVSNetConfig:
    """Inverse of :func:`config_to_dict`; unknown keys are an error naming them.

    Example:
        >>> config_from_dict(config_to_dict(ATVSNetConfig.tiny())) == ATVSNetConfig.tiny()
        True
    """
    fields = {f.name for f in dataclasses.fields(ATVSNetConfig)}
    unknown = sorted(set(d) - fields)
    if unknown:
        raise CheckpointError(f"model config has unknown keys {unknown}; known: {sorted(fields)}")
    return ATVSNetConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


def resolve_checkpoint(name_or_path: str | os.PathLike) -> Path:
    """A checkpoint path: an existing file, a training folder (its ``checkpoint-last.pt``) or
    the name of shipped weights (``"tiny-synthetic"``).

    Raises:
        CheckpointError: nothing of that name exists.
    """
    from atvsnet import weights  # late: weights imports this module

    p = Path(name_or_path)
    if p.is_dir():
        p = p / LAST
    if p.is_file():
        return p
    if str(name_or_path) in weights.available():
        return weights.path(str(name_or_path))
    raise CheckpointError(
        f"checkpoint {str(name_or_path)!r}: no such file or training folder, and not the name of "
        f"shipped weights (available: {weights.available()})"
    )


def load_checkpoint(name_or_path: str | os.PathLike, *, map_location: Any = "cpu") -> dict[str, Any]:
    """Load a checkpoint dictionary (see :func:`resolve_checkpoint` for what may be named).

    Raises:
        CheckpointError: missing or unreadable file, or not an atvsnet checkpoint.
    """
    path = resolve_checkpoint(name_or_path)
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=False)
    except Exception as e:  # noqa: BLE001 - re-raised with the file name
        raise CheckpointError(f"checkpoint {path}: cannot be read ({type(e).__name__}: {e})") from e
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise CheckpointError(f"checkpoint {path}: not an atvsnet checkpoint (expected format {FORMAT!r})")
    for key in ("config", "model"):
        if key not in ckpt:
            raise CheckpointError(f"checkpoint {path}: missing {key!r}")
    ckpt["path"] = str(path)
    return ckpt


def model_from_checkpoint(
    ckpt: dict[str, Any], *, overrides: dict[str, Any] | None = None
) -> tuple[ATVSNet, ATVSNetConfig]:
    """Build the network of a checkpoint and load its weights, with optional config overrides.

    Overrides that remove modules (``refine=False``, ``aggregation="mean"``) leave some stored
    weights unused, which is fine; an override that needs weights the checkpoint lacks is an
    error naming them.

    Returns:
        ``(model, config)``; the model is on the CPU in eval mode.
    """
    config = config_from_dict(ckpt["config"])
    if overrides:
        config = dataclasses.replace(config, **overrides)
    model = ATVSNet(config)
    missing, _unexpected = model.load_state_dict(ckpt["model"], strict=False)
    if missing:
        raise CheckpointError(
            f"checkpoint {ckpt.get('path', '?')}: the config {overrides or {}} needs weights it lacks: "
            f"{missing[:6]}{' ...' if len(missing) > 6 else ''}"
        )
    model.eval()
    return model, config


def load_model(
    name_or_path: str | os.PathLike, *, overrides: dict[str, Any] | None = None, map_location: Any = "cpu"
) -> tuple[ATVSNet, ATVSNetConfig, dict[str, Any]]:
    """``(model, config, checkpoint)`` from a file, training folder or shipped-weights name."""
    ckpt = load_checkpoint(name_or_path, map_location=map_location)
    model, config = model_from_checkpoint(ckpt, overrides=overrides)
    return model, config, ckpt


def export_weights(src: str | os.PathLike, dst: str | os.PathLike, *, note: str | None = None) -> Path:
    """Write the inference part of a training checkpoint (config, model, step, train options)
    to ``dst`` atomically: what ``atvsnet/weights/*.pt`` ship. Weights are kept in float32.

    Example:
        >>> import tempfile, os
        >>> d = tempfile.mkdtemp()
        >>> m = ATVSNet(ATVSNetConfig.tiny())
        >>> _ = save_atomic({"format": FORMAT, "config": config_to_dict(m.config), "model": m.state_dict(),
        ...                  "step": 0, "optimizer": {}}, os.path.join(d, "last.pt"))
        >>> p = export_weights(os.path.join(d, "last.pt"), os.path.join(d, "w.pt"))
        >>> sorted(torch.load(p, weights_only=False))
        ['config', 'format', 'model', 'note', 'step', 'train']
    """
    ckpt = load_checkpoint(src)
    slim = {
        "format": FORMAT,
        "config": ckpt["config"],
        "model": {k: v.detach().clone() for k, v in ckpt["model"].items()},
        "step": int(ckpt.get("step", 0)),
        "train": ckpt.get("train"),
        "note": note,
    }
    return save_atomic(slim, dst)
