"""Blend the weights of two checkpoints of one network: ``(1 - t) * A + t * B`` per float tensor.

Run:  PYTHONPATH=. .venv/bin/python benchmarks/blend_weights.py A B --t 0.5 --out blended.pt [--max-side 320]

``A`` and ``B`` are checkpoint files, run folders or shipped names of the same config (``B``
typically a short fine-tune of ``A`` on other data: interpolating the two trades what each was
trained for, docs/training.md, "Blending"). The result is written with
``atvsnet.checkpoint.save_weights`` (plain data, loadable as ``--checkpoint``); its config, step and
training options are ``B``'s, ``--max-side`` sets the config's ``max_side``, and its note records
the blend. Integer tensors (none in A-TVSNet today) must agree and are copied.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import torch

from atvsnet.checkpoint import config_from_dict, load_checkpoint, save_weights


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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a", help="checkpoint A (weight 1 - t)")
    ap.add_argument("b", help="checkpoint B (weight t)")
    ap.add_argument("--t", type=float, required=True, help="weight of B, in [0, 1]")
    ap.add_argument("--out", type=Path, required=True, help="the blended weights (.pt)")
    ap.add_argument(
        "--max-side",
        type=int,
        default=None,
        help="set the config's max_side (the default network size)",
    )
    args = ap.parse_args(argv)
    ca, cb = load_checkpoint(args.a), load_checkpoint(args.b)
    if ca["config"] != cb["config"]:
        ap.error(f"{args.a} and {args.b} have different configs")
    try:
        state = blend(ca["model"], cb["model"], args.t)
    except ValueError as e:
        ap.error(str(e))
    config = config_from_dict(cb["config"])
    if args.max_side is not None:
        config = dataclasses.replace(config, max_side=args.max_side)
    save_weights(
        config,
        state,
        args.out,
        step=cb.get("step", 0),
        train=cb.get("train"),
        note=f"{1 - args.t:g} x {args.a} (step {ca.get('step', 0)}) + {args.t:g} x {args.b} "
        f"(step {cb.get('step', 0)})",
    )
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
