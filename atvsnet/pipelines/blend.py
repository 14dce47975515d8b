"""Blend the weights of two checkpoints of one network: ``(1 - t) * A + t * B`` per float tensor.

``atvsnet blend A B --t 0.5 --out blended.pt [--max-side 320]`` is :func:`blend_checkpoints`.
``A`` and ``B`` are checkpoint files, run folders or shipped names of the same config (``B``
typically a short fine-tune of ``A`` on other data: interpolating the two trades what each was
trained for, docs/training.md, "Blending"). The result is written with
``atvsnet.pipelines.checkpoint.save_weights`` (plain data, loadable as ``--checkpoint``); its
config, step and training options are ``B``'s, ``max_side`` sets the config's ``max_side``, and
its note records the blend. Integer tensors (none in A-TVSNet today) must agree and are copied.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import torch

from atvsnet.pipelines.checkpoint import config_from_dict, load_checkpoint, save_weights


def blend(
    a: dict[str, torch.Tensor], b: dict[str, torch.Tensor], t: float
) -> dict[str, torch.Tensor]:
    """``(1 - t) a + t b`` for every float tensor (computed in float64), the others copied; ValueError
    if the keys, shapes or integer tensors differ or ``t`` is outside [0, 1]."""
    if not 0 <= t <= 1:
        raise ValueError(f"t: expected a weight in [0, 1], got {t}")
    if set(a) != set(b):
        raise ValueError(f"the checkpoints hold different tensors: {sorted(set(a) ^ set(b))[:5]}")
    out = {}
    for k, vb in b.items():
        va = a[k]
        if va.shape != vb.shape:
            raise ValueError(
                f"{k}: shapes {tuple(va.shape)} and {tuple(vb.shape)} differ (not one network)"
            )
        if vb.is_floating_point():
            out[k] = ((1 - t) * va.double() + t * vb.double()).to(vb.dtype)
        elif torch.equal(va, vb):
            out[k] = vb.clone()
        else:
            raise ValueError(f"{k}: integer tensors differ; they cannot be blended")
    return out


def blend_checkpoints(
    a: str | Path, b: str | Path, *, t: float, out: str | Path, max_side: int | None = None
) -> Path:
    """Write the blend ``(1 - t) A + t B`` of checkpoints ``a`` and ``b`` (same config) to ``out``;
    ValueError for other configs, other tensors or ``t`` outside [0, 1] (nothing written)."""
    ca, cb = load_checkpoint(a), load_checkpoint(b)
    if ca["config"] != cb["config"]:
        raise ValueError(f"{a} and {b} have different configs")
    state = blend(ca["model"], cb["model"], t)
    config = config_from_dict(cb["config"])
    if max_side is not None:
        config = dataclasses.replace(config, max_side=max_side)
    return save_weights(
        config,
        state,
        out,
        step=cb.get("step", 0),
        train=cb.get("train"),
        note=f"{1 - t:g} x {a} (step {ca.get('step', 0)}) + {t:g} x {b} (step {cb.get('step', 0)})",
    )
