"""The ``atvsnet`` command line: ``train``, ``evaluate``, ``predict``, ``adapt``, ``fuse``, ``demo``,
``reconstruct``, ``sample``.

Every subcommand has ``--help``; its flags are the fields of its option class
(``atvsnet.pipelines.options``, where each option, its default and its check are declared once), and
it is one call of a pipeline (``atvsnet.pipelines``) with them as keywords; this module parses
arguments and prints. ``python -m atvsnet`` is the same program.

Examples::

    atvsnet train --config tiny --data synthetic --stage 1 --steps 2000 --out runs/tiny
    atvsnet train --config tiny --data synthetic --stage 1 --steps 4000 --out runs/tiny --resume
    atvsnet evaluate --data synthetic:test --views 2 --out eval.json    # the shipped default weights
    atvsnet predict --checkpoint tiny-synthetic --scene SCENE_DIR --views 2 --out pred/
    atvsnet adapt --scene SCENE_DIR --views 2 --steps 50 --out adapted/
    atvsnet demo --out out/demo
    atvsnet sample --out sample && atvsnet reconstruct sample/photos --out recon
    atvsnet blend A.pt B.pt --t 0.5 --out blended.pt
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import json
import os
import sys
from collections.abc import Sequence
from typing import Any

import torch

from atvsnet import __version__
from atvsnet.pipelines.blend import blend_checkpoints
from atvsnet.pipelines.data import parse_size
from atvsnet.pipelines.demo import run_demo
from atvsnet.pipelines.evaluate import format_table
from atvsnet.pipelines.inference import run_adapt, run_evaluate, run_predict
from atvsnet.pipelines.options import (
    AdaptOptions,
    BlendOptions,
    DemoOptions,
    EvaluateOptions,
    FuseOptions,
    PredictOptions,
    ReconstructOptions,
    SampleOptions,
    TrainOptions,
    flag_of,
    parse_key_values,
    parse_overrides,
)
from atvsnet.pipelines.predictions import fuse_folder
from atvsnet.pipelines.reconstruct import reconstruct
from atvsnet.pipelines.rundir import RunLockedError
from atvsnet.pipelines.sample import write_sample
from atvsnet.pipelines.threads import set_threads
from atvsnet.pipelines.train import train
from mvsgeom import __version__ as mvsgeom_version

__all__ = ["main", "build_parser"]


def _add_fields(p: argparse.ArgumentParser, cls) -> None:
    """One flag per field of the option dataclass ``cls``, from its metadata (``atvsnet.pipelines.options``);
    ``height`` (with ``width``) is ``--size HxW``."""
    for f in dataclasses.fields(cls):
        m, flag, default = f.metadata, flag_of(f), getattr(cls, f.name, None)
        text = m.get("help", "")
        if flag is None:
            continue
        if m.get("positional"):
            p.add_argument(f.name, metavar=f.name.upper(), help=text)
            continue
        default = f"{default}x{cls.width}" if f.name == "height" else default
        if (
            default is not None
            and not isinstance(default, bool)
            and not m.get("required")
            and "default" not in text
        ):
            text += f" (default {default})"
        if f.type == "bool | None":
            group = p.add_mutually_exclusive_group()
            group.add_argument(flag, dest=f.name, action="store_true", default=None, help=text)
            group.add_argument(
                f"--no-{f.name.replace('_', '-')}",
                dest=f.name,
                action="store_false",
                help=f"no {flag}",
            )
        elif f.type == "bool":
            p.add_argument(
                f"--no-{f.name.replace('_', '-')}" if default else flag,
                dest=f.name,
                help=text,
                action="store_false" if default else "store_true",
            )
        elif f.type.startswith(("dict", "list")):
            p.add_argument(
                flag, dest=f.name, action="append", default=[], metavar=m.get("metavar"), help=text
            )
        else:
            kind = (
                {"int": int, "float": float}.get(f.type.partition(" ")[0])
                if f.name != "height"
                else None
            )
            p.add_argument(
                flag,
                dest="size" if f.name == "height" else f.name,
                type=kind,
                default=default,
                help=text,
                metavar="HxW" if f.name in ("height", "size") else m.get("metavar"),
                choices=m.get("choices"),
                required=bool(m.get("required")),
            )


def _settings(cls, args: argparse.Namespace) -> dict[str, Any]:
    """The keywords of ``cls``'s pipeline from parsed arguments: ``KEY=VALUE`` lists parsed,
    ``--size`` split, then checked by ``cls`` (before any work)."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    values = {name: getattr(args, name) for name in fields if hasattr(args, name)}
    for name, value in values.items():
        if fields[name].type.startswith("dict"):
            values[name] = (
                parse_overrides(value)
                if name == "overrides"
                else parse_key_values(value, flag_of(fields[name]))
            )
    if hasattr(args, "size"):
        size = parse_size(args.size, flag="--size")
        values.update(
            dict(zip(("height", "width"), size)) if "height" in fields else {"size": size}
        )
    cls(**values)  # the checks, before any work
    return values


def _train(**settings: Any) -> None:
    summary = train(**settings)
    if summary["rank"] == 0:
        print(json.dumps(summary))


def _evaluate(**settings: Any) -> None:
    result = run_evaluate(**settings)
    print(format_table(result, per_image=settings["per_image"]))
    if settings["out"]:
        print(f"wrote {settings['out']}")


def _predict(**settings: Any) -> None:
    rec = run_predict(**settings)
    if "history" in rec:  # predict --adapt STEPS
        _adapted(rec, settings["out"])
    else:
        print(f"wrote {len(rec['predictions'])} depth maps to {settings['out']}")


def _adapt(**settings: Any) -> None:
    _adapted(run_adapt(**settings), settings["out"])


def _adapted(rec: dict[str, Any], out: str) -> None:
    loss = [h["loss"] for h in rec["history"]]
    print(
        f"adapted {rec['steps']} steps in {rec['seconds']:.1f} s (loss {loss[0]:.4f} -> "
        f"{loss[-1]:.4f}); wrote {len(rec['predictions'])} depth maps and adapted.pt to {out}"
        if loss
        else f"no adaptation steps; wrote {len(rec['predictions'])} depth maps to {out}"
    )


def _fuse(**settings: Any) -> None:
    cloud, th, names = fuse_folder(**settings)
    print(
        f"fused {len(names)} depth maps into {len(cloud)} points ({settings['preset']}: {th}) -> "
        f"{settings['out']}\nrejections: {dict(cloud.report)}"
    )


def _demo(**settings: Any) -> None:
    result = run_demo(**settings)
    keys = ("L1", "L1_rel", "sc_inv", "inlier_3")
    label = result["protocol"]["checkpoint"]
    print(f"{'':<18}" + "".join(f"{k:>10}" for k in keys))
    for name, row in (("model", label), ("median_baseline", "GT-median const")):
        print(f"{row[:17]:<18}" + "".join(f"{result[name][k]:>10.4f}" for k in keys))
    out = settings["out"]
    print(f"wrote {out}/panel.png and {out}/metrics.json in {result['seconds']:.1f} s")


def _reconstruct(**settings: Any) -> None:
    s = reconstruct(**settings)
    if s["depth_maps"]["rank"] == 0:
        d, t = s["depth_maps"], s["seconds"]
        ranks = f" by rank 0 of {d['world_size']}" if d["world_size"] > 1 else ""
        skipped = (
            f" ({len(s['skipped_files'])} files skipped, see the warning)"
            if s["skipped_files"]
            else ""
        )
        replaced = f" ({d['replaced']} made otherwise, replaced)" if d["replaced"] else ""
        print(
            f"registered {s['registered']} of {s['photos']} photos{skipped}; depth maps: "
            f"{d['computed']} computed{replaced}, {d['skipped']} kept{ranks}; fused "
            f"{s['fused']['points']} points -> {s['ply']} (preview {s['preview']}, scene "
            f"{s['scene']}); {t['total']:.0f} s (cameras {t['cameras']:.0f}, depth "
            f"{t['depth']:.0f}, fusion {t['fusion']:.0f})"
        )


def _sample(**settings: Any) -> None:
    print(json.dumps(write_sample(**settings)))


def _blend(**settings: Any) -> None:
    print(f"wrote {blend_checkpoints(**settings)}")


_COMMANDS = {  # name: (options, run, help); the description is the options' docstring
    "train": (TrainOptions, _train, "train stage 1 (two views) or stage 2 (aggregation)"),
    "evaluate": (
        EvaluateOptions,
        _evaluate,
        "depth metrics of a checkpoint (or a baseline) on a data set",
    ),
    "predict": (
        PredictOptions,
        _predict,
        "depth and confidence maps of every reference view of a scene",
    ),
    "adapt": (
        AdaptOptions,
        _adapt,
        "fine-tune a checkpoint on one scene without labels, then predict it",
    ),
    "fuse": (FuseOptions, _fuse, "fuse predicted depth maps of a scene into a PLY point cloud"),
    "demo": (
        DemoOptions,
        _demo,
        "the shipped model on fresh synthetic scenes: a picture panel and metrics",
    ),
    "reconstruct": (
        ReconstructOptions,
        _reconstruct,
        "photos -> cameras (pycolmap) -> depth maps -> fused PLY point cloud",
    ),
    "sample": (
        SampleOptions,
        _sample,
        "write a rendered sample: an MVSNet scene and a folder of plain photos",
    ),
    "blend": (BlendOptions, _blend, "blend the weights of two checkpoints of one network"),
}


def build_parser() -> argparse.ArgumentParser:
    """The ``atvsnet`` argument parser with every subcommand."""
    parser = argparse.ArgumentParser(
        prog="atvsnet",
        description="A-TVSNet on mvsgeom: train, evaluate, predict, adapt, fuse, demo, reconstruct.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=__doc__.split("Examples::", 1)[1],
    )
    parser.add_argument(
        "--version", action="version", version=f"atvsnet {__version__} (mvsgeom {mvsgeom_version})"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (cls, run, short) in _COMMANDS.items():
        p = sub.add_parser(name, help=short, description=inspect.getdoc(cls).split("\n\n")[0])
        _add_fields(p, cls)
        p.set_defaults(func=run, options=cls)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``atvsnet`` console script; returns the exit status.

    Errors in the user's input (bad options, missing files) print one line naming the problem
    and exit with status 2; ``ATVSNET_DEBUG=1`` shows the traceback instead.
    """
    args = build_parser().parse_args(argv)
    try:
        settings = _settings(args.options, args)
        set_threads(settings.pop("threads"))
        return int(args.func(**settings) or 0)
    except (
        ValueError,
        FileNotFoundError,
        FileExistsError,
        NotADirectoryError,
        PermissionError,
        ImportError,
        RunLockedError,
    ) as e:
        if os.environ.get("ATVSNET_DEBUG"):
            raise
        print(f"atvsnet {args.command}: error: {e}", file=sys.stderr)
        return 2
    except (
        RuntimeError,
        MemoryError,
    ) as e:  # the allocator's, past the estimates: one line, not a traceback
        if os.environ.get("ATVSNET_DEBUG") or not _out_of_memory(e):
            raise
        what = (str(e) or type(e).__name__).splitlines()[0][:160]
        print(
            f"atvsnet {args.command}: error: out of memory ({what}); lower --num-planes, --size, --views or "
            "--batch-size",
            file=sys.stderr,
        )
        return 2


def _out_of_memory(e: BaseException) -> bool:
    """Whether ``e`` is an allocation failure (CPU allocator, CUDA out of memory, MemoryError)."""
    text = str(e)
    return (
        isinstance(e, (MemoryError, torch.OutOfMemoryError))
        or "not enough memory" in text
        or "out of memory" in text.lower()
        or "can't allocate memory" in text.lower()
    )


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
