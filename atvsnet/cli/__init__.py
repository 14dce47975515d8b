"""The ``atvsnet`` command line: ``train``, ``evaluate``, ``predict``, ``adapt``, ``fuse``, ``demo``,
``reconstruct``, ``sample``.

Every subcommand has ``--help``; its flags are the fields of its option class (``atvsnet.pipelines.options``).
``python -m atvsnet`` is the same program.

Examples::

    atvsnet train --config tiny --data synthetic --stage 1 --steps 2000 --out runs/tiny
    atvsnet train --config tiny --data synthetic --stage 1 --steps 4000 --out runs/tiny --resume
    atvsnet evaluate --data synthetic:test --views 2 --out eval.json    # the shipped default weights
    atvsnet predict --checkpoint tiny-synthetic --scene SCENE_DIR --views 2 --out pred/
    atvsnet adapt --scene SCENE_DIR --views 2 --steps 50 --out adapted/
    atvsnet demo --out out/demo
    atvsnet sample --out sample && atvsnet reconstruct sample/photos --out recon
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import json
import os
import sys
from collections.abc import Sequence
from pathlib import Path

import torch

from atvsnet import __version__, weights
from atvsnet.pipelines.adapt import adapt_folder
from atvsnet.pipelines.blend import blend_checkpoints
from atvsnet.pipelines.checkpoint import (
    config_from_dict,
    load_checkpoint,
    model_from_checkpoint,
    training_planes,
)
from atvsnet.pipelines.data import parse_size
from atvsnet.pipelines.demo import run_demo
from atvsnet.pipelines.distributed import select_device, setup, teardown
from atvsnet.pipelines.evaluate import eval_source, evaluate, format_table, write_json
from atvsnet.nn.model import ATVSNet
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
    check_planes_memory,
    flag_of,
    parse_key_values,
    parse_overrides,
)
from atvsnet.pipelines.predict import predict_folder
from atvsnet.pipelines.reconstruct import reconstruct
from atvsnet.pipelines.rundir import RunLockedError
from atvsnet.pipelines.threads import set_threads
from atvsnet.pipelines.train import train
from mvsgeom import FUSION_PRESETS
from mvsgeom import __version__ as mvsgeom_version
from atvsnet.pipelines.predictions import fuse_predictions
from mvsgeom.io import read_scene
from atvsnet.pipelines.sample import write_sample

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


def _options(cls, args: argparse.Namespace):
    """``cls`` from parsed arguments (checked by the dataclass): ``KEY=VALUE`` lists parsed, ``--size`` split."""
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
    return cls(**values)


def _train(o: TrainOptions, args) -> None:
    select_device(o.device)
    summary = train(o)
    if summary.get("world_size", 1) == 1 or os.environ.get("RANK", "0") == "0":
        print(json.dumps(summary))


def _load_for_inference(args, *, need_model: bool = True):
    """(model or None, config or None, checkpoint dict or None, device) for evaluate / predict / adapt."""
    device = select_device(args.device)
    if args.checkpoint is None and not need_model:
        return None, None, None, device
    ckpt = load_checkpoint(weights.DEFAULT if args.checkpoint is None else args.checkpoint)
    model, config = model_from_checkpoint(
        ckpt, overrides=parse_overrides(args.overrides, config_from_dict(ckpt["config"]))
    )
    if getattr(args, "baseline", "model") == "untrained":
        torch.manual_seed(args.seed)
        model = ATVSNet(config).eval()
    return model.to(device), config, ckpt, device


def _evaluate(o: EvaluateOptions, args) -> None:
    model, config, ckpt, device = _load_for_inference(o, need_model=o.baseline != "median")
    source, size, _ = eval_source(
        o.data, views=o.views, size=o.size, start=o.start, synthetic=o.synthetic, read=o.read
    )
    describe = {
        "data": o.data,
        "views": o.views,
        "checkpoint": ckpt and ckpt["path"],
        "overrides": o.overrides,
        "source": source.describe(),
    }
    count = o.count if o.count is not None else (20 if o.data.startswith("synthetic") else None)
    D = o.num_planes or training_planes(ckpt, config)
    if config is not None and D and size:
        check_planes_memory(config, num_planes=D, size=size, views=o.views, device=device)
    result = evaluate(
        model,
        source,
        count=count,
        baseline=o.baseline,
        num_planes=D,
        size=size,
        protocol=o.planes,
        device=device,
        progress=o.progress,
        describe=describe,
        precision=o.precision,
    )
    print(format_table(result, per_image=o.per_image))
    if o.out:
        write_json(result, o.out)
        print(f"wrote {o.out}")


def _predict(o: PredictOptions, args) -> None:
    """``predict``, and ``adapt`` (``predict --adapt STEPS`` as ``adapt --steps STEPS``)."""
    model, config, ckpt, device = _load_for_inference(o)
    if o.size is not None and (D := o.num_planes or training_planes(ckpt, config)):
        check_planes_memory(config, num_planes=D, size=o.size, views=o.views, device=device)
    common = dict(
        views=o.views,
        num_planes=o.num_planes or training_planes(ckpt, config),
        size=o.size,
        protocol=o.planes,
        format=o.format,
        device=device,
        progress=o.progress,
        read_options=o.read,
    )
    if not isinstance(o, AdaptOptions) and not o.adapt:
        summary = predict_folder(model, o.scene, o.out, precision=o.precision, **common)
        print(f"wrote {len(summary['predictions'])} depth maps to {o.out}")
        return
    o = o if isinstance(o, AdaptOptions) else AdaptOptions(**{**vars(o), "steps": o.adapt})
    rec = adapt_folder(
        model,
        o.scene,
        o.out,
        steps=o.steps,
        max_seconds=o.max_seconds,
        trainable=o.trainable,
        lr=o.lr,
        pseudo_weight=o.pseudo_weight,
        adapt_views=o.adapt_views,
        precision=o.precision,
        **common,
    )
    loss = [h["loss"] for h in rec["history"]]
    print(
        f"adapted {rec['steps']} steps in {rec['seconds']:.1f} s (loss {loss[0]:.4f} -> {loss[-1]:.4f}); "
        f"wrote {len(rec['predictions'])} depth maps and adapted.pt to {o.out}"
        if loss
        else f"no adaptation steps; wrote {len(rec['predictions'])} depth maps to {o.out}"
    )


def _fuse(o: FuseOptions, args) -> None:
    pred = Path(o.pred)
    names = sorted(p.stem for p in (pred / "depth").glob("*.pfm"))
    if not names:
        raise FileNotFoundError(f"--pred {pred}: no depth/*.pfm (run atvsnet predict first)")
    scene = read_scene(o.scene, format=o.format, views=names, load_depth=False)
    th = {
        **FUSION_PRESETS[o.preset],
        **{
            k: getattr(o, k)
            for k in ("conf_threshold", "min_consistent", "rel_depth", "reproj_px")
            if getattr(o, k) is not None
        },
    }
    cloud = fuse_predictions(scene, pred, o.out, binary=not o.ascii, **th)
    print(
        f"fused {len(names)} depth maps into {len(cloud)} points ({o.preset}: {th}) -> {o.out}\n"
        f"rejections: {dict(cloud.report)}"
    )


def _demo(o: DemoOptions, args) -> None:
    result = run_demo(
        o.out,
        checkpoint=o.checkpoint,
        scenes=o.scenes,
        start=o.start,
        progress=o.progress,
        device=str(select_device(o.device)),
        precision=o.precision,
    )
    keys = ("L1", "L1_rel", "sc_inv", "inlier_3")
    print(f"{'':<18}" + "".join(f"{k:>10}" for k in keys))
    for name, label in (("model", o.checkpoint), ("median_baseline", "GT-median const")):
        print(f"{label[:17]:<18}" + "".join(f"{result[name][k]:>10.4f}" for k in keys))
    print(f"wrote {o.out}/panel.png and {o.out}/metrics.json in {result['seconds']:.1f} s")


def _reconstruct(o: ReconstructOptions, args) -> None:
    ctx = setup(o.device)  # under torchrun: a process group; the ranks split the reference views
    try:
        s = reconstruct(
            args.photos,
            args.out,
            dataclasses.replace(o, device=str(ctx.device), progress=o.progress and ctx.is_main),
        )
    finally:
        teardown(ctx)
    if ctx.is_main:
        d, t = s["depth_maps"], s["seconds"]
        ranks = f" by rank 0 of {d['world_size']}" if d["world_size"] > 1 else ""
        skipped = (
            f" ({len(s['skipped_files'])} files skipped, see the warning)"
            if s["skipped_files"]
            else ""
        )
        replaced = f" ({d['replaced']} made otherwise, replaced)" if d["replaced"] else ""
        print(
            f"registered {s['registered']} of {s['photos']} photos{skipped}; depth maps: {d['computed']} computed"
            f"{replaced}, {d['skipped']} kept{ranks}; fused {s['fused']['points']} points -> {s['ply']} "
            f"(preview {s['preview']}, scene {s['scene']}); {t['total']:.0f} s (cameras {t['cameras']:.0f}, "
            f"depth {t['depth']:.0f}, fusion {t['fusion']:.0f})"
        )


def _blend(o: BlendOptions, args) -> None:
    out = blend_checkpoints(o.a, o.b, t=o.t, out=o.out, max_side=o.max_side)
    print(f"wrote {out}")


def _sample(o: SampleOptions, args) -> None:
    print(
        json.dumps(write_sample(o.out, seed=o.seed, views=o.views, height=o.height, width=o.width))
    )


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
        _predict,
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
        if cls is ReconstructOptions:
            p.add_argument("photos", metavar="PHOTOS", help="folder of photos (jpg, png, tif)")
            p.add_argument("--out", required=True, help="output folder")
        _add_fields(p, cls)
        p.add_argument(
            "--threads",
            type=int,
            default=None,
            help="torch threads (default: the cores available to the process / its xdist or DDP siblings)",
        )
        p.set_defaults(func=run, options=cls)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``atvsnet`` console script; returns the exit status.

    Errors in the user's input (bad options, missing files) print one line naming the problem
    and exit with status 2; ``ATVSNET_DEBUG=1`` shows the traceback instead.
    """
    args = build_parser().parse_args(argv)
    try:
        set_threads(args.threads)
        return int(args.func(_options(args.options, args), args) or 0)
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
