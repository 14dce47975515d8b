"""The ``atvsnet`` command line: ``train``, ``evaluate``, ``predict``, ``adapt``, ``fuse``, ``demo``.

Every subcommand has ``--help``. ``python -m atvsnet ...`` is the same program. Heavy imports
happen inside the subcommands, so ``--help`` is quick.

Examples::

    atvsnet train --config tiny --data synthetic --stage 1 --steps 2000 --out runs/tiny
    atvsnet train --config tiny --data synthetic --stage 1 --steps 4000 --out runs/tiny --resume
    atvsnet evaluate --checkpoint tiny-synthetic --data synthetic:test --views 2 --out eval.json
    atvsnet predict --checkpoint tiny-synthetic --scene SCENE_DIR --views 2 --out pred/
    atvsnet adapt --checkpoint tiny-synthetic --scene SCENE_DIR --views 2 --steps 50 --out adapted/
    atvsnet demo --out out/demo
    atvsnet sample --out sample && atvsnet reconstruct sample/photos --out recon
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Sequence

__all__ = ["main", "build_parser"]


def _add_model_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override an ATVSNetConfig field (repeatable), e.g. --set aggregation=mean "
                        "--set refine=false --set aggregation_points=aam2")
    p.add_argument("--device", default="auto", help="auto (CUDA if present), cpu, cuda, cuda:1 ... (default auto)")
    _add_speed_args(p)


def _add_speed_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--precision", choices=["auto", "fp32", "bf16", "fp16"], default="auto",
                   help="auto (default: bf16 autocast on CUDA and on CPUs with bf16 units, else fp32), fp32, bf16, "
                        "fp16 (CUDA only); geometry, soft-argmax, losses and metrics stay float32")
    p.add_argument("--threads", type=int, default=None,
                   help="torch threads (default: the cores available to the process / its xdist or DDP siblings)")


def _add_option_fields(p: argparse.ArgumentParser, cls) -> None:
    """One flag per field of the option dataclass ``cls``, from the field's metadata (``help``,
    ``flag``, ``choices``, ``metavar``, ``required``); ``flag=None`` skips a field."""
    defaults = {f.name: f.default for f in dataclasses.fields(cls) if f.default is not dataclasses.MISSING}
    for f in dataclasses.fields(cls):
        meta = dict(f.metadata)
        flag = meta.get("flag", "--" + f.name.replace("_", "-"))
        if flag is None:
            continue
        default = defaults.get(f.name)
        text = meta.get("help", "")
        if f.name == "height":  # --size HxW sets height and width
            size = f"{defaults['height']}x{defaults['width']}"
            p.add_argument(flag, dest="size", default=size, metavar="HxW", help=f"{text} (default {size})")
        elif f.type == "bool | None":
            group = p.add_mutually_exclusive_group()
            group.add_argument(flag, dest=f.name, action="store_true", default=None, help=text)
            group.add_argument(f"--no-{f.name}", dest=f.name, action="store_false", help=f"no {f.name}")
        elif f.type == "bool":
            name = flag if not default else f"--no-{f.name}"
            p.add_argument(name, dest=f.name, action="store_false" if default else "store_true", help=text)
        elif f.type.startswith("dict"):
            p.add_argument(flag, dest=f.name, action="append", default=[], metavar=meta.get("metavar"), help=text)
        else:
            kind = {"int": int, "int | None": int, "float": float}.get(f.type, str)
            extra = {"choices": meta["choices"]} if "choices" in meta else {}
            p.add_argument(flag, dest=f.name, type=kind, default=default, metavar=meta.get("metavar"),
                           required=bool(meta.get("required")),
                           help=text if meta.get("required") or default is None else f"{text} (default {default})",
                           **extra)


def _add_train(sub) -> None:
    from atvsnet.options import TrainOptions

    p = sub.add_parser("train", help="train stage 1 (two views) or stage 2 (aggregation)",
                       description="Train A-TVSNet. Stage 1: the two-view network from scratch (V = 2, "
                                   "loss 0.8 l(d^R) + sum_k w_k l(d^k)). Stage 2: only AAM1/AAM2, the rest "
                                   "frozen, V = 3, loss 0.8 l(d^R). RMSProp, lr 1e-3 x 0.9 every 10K steps. "
                                   "Checkpoints go to OUT/checkpoint-last.pt (atomic), metrics to "
                                   "OUT/metrics.jsonl; OUT is locked while the run lives. Under torchrun it "
                                   "trains with DDP.")
    _add_option_fields(p, TrainOptions)
    p.add_argument("--threads", type=int, default=None,
                   help="torch threads (default: the cores available to the process / its xdist or DDP siblings)")
    p.set_defaults(func=_cmd_train)


def _train_options(args):
    """``TrainOptions`` from parsed ``train`` arguments (checked by the dataclass)."""
    from atvsnet.data import parse_size
    from atvsnet.options import TrainOptions, parse_key_values, parse_overrides

    values = {f.name: getattr(args, f.name) for f in dataclasses.fields(TrainOptions) if hasattr(args, f.name)}
    values["height"], values["width"] = parse_size(args.size)
    values["overrides"] = parse_overrides(args.overrides)
    values["synthetic"] = parse_key_values(args.synthetic, "--synthetic")
    values["read"] = parse_key_values(args.read, "--read")
    return TrainOptions(**values)


def _cmd_train(args) -> int:
    from atvsnet.distributed import select_device
    from atvsnet.train import train

    opts = _train_options(args)
    select_device(opts.device)
    summary = train(opts)
    if summary.get("world_size", 1) == 1 or _rank() == 0:
        print(json.dumps(summary))
    return 0


_MINIMUM = {"views": 2, "count": 1, "num_planes": 8, "scenes": 1, "start": 0, "steps": 0}


def _check_counts(args, *names: str) -> None:
    """Refuse counts below their minimum (``--views 1``, ``--count 0``, ``--scenes -1``...) up front."""
    for name in names:
        value = getattr(args, name, None)
        if value is not None and value < _MINIMUM[name]:
            raise ValueError(f"--{name.replace('_', '-')} must be >= {_MINIMUM[name]}, got {value}")
    planes = getattr(args, "num_planes", None)
    if "num_planes" in names and planes is not None and planes % 8:
        raise ValueError(f"--num-planes must be a multiple of 8, got {planes}")


def _add_read_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--read", action="append", default=[], metavar="KEY=VALUE",
                   help="option of the scene reader (read_scene), e.g. --read intrinsics_scale=4 for DTU "
                        "training cams, --read depth_resample=nearest")


def _rank() -> int:
    import os

    return int(os.environ.get("RANK", "0"))



def _add_eval_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--views", type=int, default=2, help="views per sample, the reference included (default 2)")
    p.add_argument("--size", default=None, help="network input size HxW, multiples of 32 (default: the nearest "
                                                "multiples of the input size; synthetic: the training size)")
    p.add_argument("--num-planes", type=int, default=None, help="D (default: the checkpoint's training D)")
    p.add_argument("--planes", default="camera", metavar="PROTOCOL",
                   help="plane protocol: camera (the scene's range; synthetic: exact GT min..max), demon_gt, "
                        "eth3d_sparse, gt_minmax (default camera)")
    p.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")


def _load_for_inference(args, *, need_model: bool = True):
    """(model or None, config or None, checkpoint dict or None, device) for evaluate / predict."""
    import torch

    from atvsnet.checkpoint import load_checkpoint, model_from_checkpoint
    from atvsnet.distributed import select_device
    from atvsnet.model import ATVSNet
    from atvsnet.options import parse_overrides

    device = select_device(args.device)
    if args.checkpoint is None:
        if need_model:
            raise ValueError("--checkpoint is required (a file, a run folder or a shipped name: tiny-synthetic)")
        return None, None, None, device
    ckpt = load_checkpoint(args.checkpoint)
    from atvsnet.checkpoint import config_from_dict

    overrides = parse_overrides(args.overrides, config_from_dict(ckpt["config"]))
    model, config = model_from_checkpoint(ckpt, overrides=overrides)
    if getattr(args, "baseline", "model") == "untrained":
        torch.manual_seed(args.seed)
        model = ATVSNet(config).eval()
    return model.to(device), config, ckpt, device


def _train_info(ckpt) -> dict:
    return dict((ckpt or {}).get("train") or {})


def _add_evaluate(sub) -> None:
    p = sub.add_parser("evaluate", help="depth metrics of a checkpoint (or a baseline) on a data set",
                       description="Evaluate with mvsgeom.depth_metrics per image and averaged (paper Table 1: "
                                   "L1, L1_inv, L1_rel, sc_inv, inlier_1/3/5/10). Prints a table with the protocol; "
                                   "--out writes JSON. --data synthetic evaluates fresh test seeds "
                                   "(never drawn in training).")
    p.add_argument("--checkpoint", default=None, help="checkpoint file, run folder or shipped name (tiny-synthetic)")
    p.add_argument("--data", default="synthetic", help="synthetic (the test split) | synthetic:val | synthetic:train | "
                                                        "FORMAT:PATH | PATH (default synthetic)")
    p.add_argument("--out", default=None, help="write the metrics JSON here")
    p.add_argument("--count", type=int, default=None, help="samples (default: all; synthetic: 20)")
    p.add_argument("--baseline", choices=["model", "median", "untrained"], default="model",
                   help="model (default), median (constant depth = GT median, an oracle for the scale), "
                        "untrained (the checkpoint's config with fresh weights)")
    p.add_argument("--start", type=int, default=0, help="synthetic: first scene index of the split (default 0)")
    p.add_argument("--seed", type=int, default=0, help="init seed of --baseline untrained (default 0)")
    p.add_argument("--synthetic", action="append", default=[], metavar="KEY=VALUE",
                   help="synthetic_scene option (default: the checkpoint's training options)")
    _add_read_arg(p)
    p.add_argument("--no-per-image", dest="per_image", action="store_false", help="print only the mean row")
    _add_eval_args(p)
    _add_model_args(p)
    p.set_defaults(func=_cmd_evaluate)


def _cmd_evaluate(args) -> int:
    from atvsnet.evaluate import evaluate, format_table, write_json
    from atvsnet.data import open_source, parse_size

    from atvsnet.options import check_out_path, check_source_options, parse_key_values

    _check_counts(args, "views", "count", "num_planes", "start")
    if args.out:
        check_out_path(args.out, kind="file")
    synth_opts, read_opts = parse_key_values(args.synthetic, "--synthetic"), parse_key_values(args.read, "--read")
    check_source_options(args.data, synth_opts, read_opts)
    size = parse_size(args.size)
    model, config, ckpt, device = _load_for_inference(args, need_model=args.baseline != "median")
    info = _train_info(ckpt)
    num_planes = args.num_planes or info.get("num_planes") or (config.num_planes if config else None)
    spec = "synthetic:test" if args.data == "synthetic" else args.data
    synth = {"natural_textures": 0.0, **dict(info.get("synthetic") or {}), **synth_opts}
    if spec.startswith("synthetic") and size is None:
        size = (int(info.get("height", 64)), int(info.get("width", 96)))
    source = open_source(spec, views=args.views, size=size, start=args.start, shuffle=False, synthetic_options=synth,
                         read_options=read_opts)
    count = args.count if args.count is not None else (20 if spec.startswith("synthetic") else None)
    describe = {"data": args.data, "views": args.views, "checkpoint": None if ckpt is None else ckpt["path"],
                "overrides": args.overrides, "source": source.describe()}
    if args.baseline == "median" and num_planes is None:
        num_planes = 0
    result = evaluate(model, source, count=count, baseline=args.baseline, num_planes=num_planes, size=size,
                      protocol=args.planes, device=device, progress=args.progress, describe=describe,
                      precision=args.precision)
    print(format_table(result, per_image=args.per_image))
    if args.out:
        write_json(result, args.out)
        print(f"wrote {args.out}")
    return 0


def _add_predict(sub) -> None:
    p = sub.add_parser("predict", help="depth and confidence maps of every reference view of a scene",
                       description="Predict OUT/depth/NAME.pfm, OUT/confidence/NAME.pfm and OUT/vis/NAME.png for "
                                   "every reference view of a scene (MVSNet format, or any detected format); sources "
                                   "from pair.txt; images resized to multiples of 32 and the depth brought back "
                                   "to the input size.")
    p.add_argument("--checkpoint", required=True, help="checkpoint file, run folder or shipped name (tiny-synthetic)")
    p.add_argument("--scene", required=True, help="scene folder (MVSNet: images/, cams/, pair.txt)")
    p.add_argument("--format", default="auto", help="scene format (default: detected)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--adapt", type=int, default=0, metavar="STEPS",
                   help="first adapt the network to the scene for STEPS self-supervised steps (atvsnet adapt)")
    _add_read_arg(p)
    _add_eval_args(p)
    _add_model_args(p)
    p.set_defaults(func=_cmd_predict, baseline="model")


def _cmd_predict(args) -> int:
    from atvsnet.data import parse_size
    from atvsnet.predict import predict_folder

    from atvsnet.options import check_out_path, check_source_options, parse_key_values

    _check_counts(args, "views", "num_planes")
    check_out_path(args.out, kind="dir")
    read_opts = parse_key_values(args.read, "--read")
    check_source_options(f"{args.format}:{args.scene}", {}, read_opts)
    size = parse_size(args.size)
    model, config, ckpt, device = _load_for_inference(args)
    num_planes = args.num_planes or _train_info(ckpt).get("num_planes") or config.num_planes
    if args.adapt:
        return _run_adapt(args, model, num_planes, device, steps=args.adapt)
    summary = predict_folder(model, args.scene, args.out, views=args.views, num_planes=num_planes,
                             size=size, protocol=args.planes, format=args.format,
                             device=device, progress=args.progress, read_options=read_opts,
                             precision=args.precision)
    print(f"wrote {len(summary['predictions'])} depth maps to {args.out}")
    return 0


def _add_fuse(sub) -> None:
    p = sub.add_parser("fuse", help="fuse predicted depth maps of a scene into a PLY point cloud",
                       description="Fuse the depth maps written by `atvsnet predict` (PRED/depth/NAME.pfm, "
                                   "PRED/confidence/NAME.pfm) into one world point cloud with "
                                   "mvsgeom.fuse_depth_maps (geometric consistency filter), coloured by the "
                                   "scene's images, and write it as PLY.")
    p.add_argument("--pred", required=True, help="output folder of atvsnet predict")
    p.add_argument("--scene", required=True, help="the scene folder predict ran on (cameras and images)")
    p.add_argument("--format", default="auto", help="scene format (default: detected)")
    p.add_argument("--out", required=True, help="the .ply file to write")
    p.add_argument("--preset", default="default", help="fusion thresholds: default, release, mvsnet (default default)")
    p.add_argument("--conf-threshold", type=float, default=None, help="override the preset's confidence threshold")
    p.add_argument("--min-consistent", type=int, default=None, help="override the preset's view count")
    p.add_argument("--rel-depth", type=float, default=None, help="override the preset's relative depth threshold")
    p.add_argument("--reproj-px", type=float, default=None, help="override the preset's reprojection threshold")
    p.add_argument("--ascii", action="store_true", help="ASCII PLY (default binary)")
    _add_speed_args(p)  # fusion runs no network: its geometry is float64 whatever --precision says
    p.set_defaults(func=_cmd_fuse)


def _cmd_fuse(args) -> int:
    from pathlib import Path

    import torch

    from mvsgeom.io import read_pfm, read_scene, write_ply
    from mvsgeom.fusion import FUSION_PRESETS, fuse_depth_maps

    from atvsnet.options import check_out_path

    check_out_path(args.out, kind="file")
    if args.preset not in FUSION_PRESETS:
        raise ValueError(f"--preset must be one of {sorted(FUSION_PRESETS)}, got {args.preset!r}")
    pred = Path(args.pred)
    names = sorted(p.stem for p in (pred / "depth").glob("*.pfm")) if (pred / "depth").is_dir() else []
    if not names:
        raise FileNotFoundError(f"--pred {pred}: no depth/*.pfm (run atvsnet predict first)")
    scene = read_scene(args.scene, format=args.format, views=names, load_depth=False)
    depths, confs = [], []
    for n in names:
        d = torch.from_numpy(read_pfm(pred / "depth" / f"{n}.pfm").copy())
        if tuple(d.shape) != scene.size:
            raise ValueError(f"{pred / 'depth' / (n + '.pfm')}: {tuple(d.shape)} but the scene's images are {scene.size}")
        depths.append(d[None])
        c = pred / "confidence" / f"{n}.pfm"
        confs.append(torch.from_numpy(read_pfm(c).copy())[None] if c.exists() else torch.ones_like(d)[None])
    th = dict(FUSION_PRESETS[args.preset])
    for key in ("conf_threshold", "min_consistent", "rel_depth", "reproj_px"):
        if getattr(args, key) is not None:
            th[key] = getattr(args, key)
    cloud = fuse_depth_maps(torch.stack(depths).double(), scene.K.double(), scene.cam_T_world.double(),
                            confidence=torch.stack(confs).double(), images=scene.images.double(), **th)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    write_ply(args.out, cloud.points, cloud.colors, binary=not args.ascii)
    print(f"fused {len(names)} depth maps into {len(cloud)} points ({args.preset}: {th}) -> {args.out}\n"
          f"rejections: {dict(cloud.report)}")
    return 0


def _add_demo(sub) -> None:
    p = sub.add_parser("demo", help="the shipped model on fresh synthetic scenes: a picture panel and metrics",
                       description="Render synthetic test scenes (never seen in training), predict their depth with "
                                   "the shipped tiny-synthetic weights, and write DIR/panel.png (reference, GT, "
                                   "prediction, error) and DIR/metrics.json (model vs the GT-median constant).")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--checkpoint", default="tiny-synthetic", help="weights (default tiny-synthetic, shipped)")
    p.add_argument("--scenes", type=int, default=4, help="number of scenes (default 4)")
    p.add_argument("--start", type=int, default=0, help="first test-split scene index (default 0)")
    p.add_argument("--device", default="cpu", help="cpu (default), cuda, auto")
    _add_speed_args(p)
    p.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")
    p.set_defaults(func=_cmd_demo)


def _cmd_demo(args) -> int:
    from atvsnet.demo import run_demo
    from atvsnet.distributed import select_device
    from atvsnet.options import check_out_path

    _check_counts(args, "scenes", "start")
    check_out_path(args.out, kind="dir")
    result = run_demo(args.out, checkpoint=args.checkpoint, scenes=args.scenes, start=args.start,
                      device=str(select_device(args.device)), progress=args.progress, precision=args.precision)
    keys = ("L1", "L1_rel", "sc_inv", "inlier_3")
    print(f"{'':<18}" + "".join(f"{k:>10}" for k in keys))
    for name, label in (("model", args.checkpoint), ("median_baseline", "GT-median const")):
        print(f"{label[:17]:<18}" + "".join(f"{result[name][k]:>10.4f}" for k in keys))
    print(f"wrote {args.out}/panel.png and {args.out}/metrics.json in {result['seconds']:.1f} s")
    return 0


def _add_adapt(sub) -> None:
    p = sub.add_parser("adapt", help="fine-tune a checkpoint on one scene without labels, then predict it",
                       description="Test-time adaptation (atvsnet.adapt): self-supervised fine-tuning on the scene "
                                   "itself (every view in turn the reference; photometric + geometric + smoothness "
                                   "loss of mvsgeom), then predict's outputs with the adapted weights, plus "
                                   "OUT/adapted.pt and OUT/adapt.json (loss per step, time).")
    p.add_argument("--checkpoint", required=True, help="checkpoint file, run folder or shipped name (tiny-synthetic)")
    p.add_argument("--scene", required=True, help="scene folder (any format read_scene detects)")
    p.add_argument("--format", default="auto", help="scene format (default: detected)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--steps", type=int, default=50, help="step budget (default 50)")
    p.add_argument("--max-seconds", type=float, default=None, help="time budget in seconds (default none)")
    p.add_argument("--trainable", choices=["all", "norm", "heads"], default="all", help="what adapts (default all)")
    p.add_argument("--lr", type=float, default=3e-4, help="Adam learning rate (default 3e-4)")
    p.add_argument("--bf16", action="store_true", help="run the network under bfloat16 autocast")
    _add_read_arg(p)
    _add_eval_args(p)
    _add_model_args(p)
    p.set_defaults(func=_cmd_adapt, baseline="model")


def _run_adapt(args, model, num_planes, device, *, steps: int) -> int:
    from atvsnet.adapt import adapt_folder
    from atvsnet.data import parse_size
    from atvsnet.options import parse_key_values

    rec = adapt_folder(model, args.scene, args.out, views=args.views, steps=steps,
                       max_seconds=getattr(args, "max_seconds", None), size=parse_size(args.size),
                       num_planes=num_planes, protocol=args.planes, format=args.format,
                       trainable=getattr(args, "trainable", "all"), lr=getattr(args, "lr", 3e-4),
                       bf16=getattr(args, "bf16", False), device=device, progress=args.progress,
                       read_options=parse_key_values(args.read, "--read"))
    loss = [h["loss"] for h in rec["history"]]
    print(f"adapted {rec['steps']} steps in {rec['seconds']:.1f} s (loss {loss[0]:.4f} -> {loss[-1]:.4f}); "
          f"wrote {len(rec['predictions'])} depth maps and adapted.pt to {args.out}" if loss else
          f"no adaptation steps; wrote {len(rec['predictions'])} depth maps to {args.out}")
    return 0


def _cmd_adapt(args) -> int:
    from atvsnet.options import check_out_path

    _check_counts(args, "views", "num_planes", "steps")
    check_out_path(args.out, kind="dir")
    model, config, ckpt, device = _load_for_inference(args)
    num_planes = args.num_planes or _train_info(ckpt).get("num_planes") or config.num_planes
    return _run_adapt(args, model, num_planes, device, steps=args.steps)


def build_parser() -> argparse.ArgumentParser:
    """The ``atvsnet`` argument parser with every subcommand."""
    parser = argparse.ArgumentParser(
        prog="atvsnet", description="A-TVSNet on mvsgeom: train, evaluate, predict, fuse, demo.",
        formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split("Examples::", 1)[1],
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    _add_train(sub)
    for name in ("_add_evaluate", "_add_predict", "_add_adapt", "_add_fuse", "_add_demo"):
        fn = globals().get(name)
        if fn is not None:
            fn(sub)
    from atvsnet.cli_reconstruct import add_reconstruct, add_sample

    add_reconstruct(sub)
    add_sample(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``atvsnet`` console script; returns the exit status.

    Errors in the user's input (bad options, missing files) print one line naming the problem
    and exit with status 2; ``ATVSNET_DEBUG=1`` shows the traceback instead.
    """
    import os

    from atvsnet.rundir import RunLockedError

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        from atvsnet.threads import set_threads

        set_threads(getattr(args, "threads", None))
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError, FileExistsError, NotADirectoryError, PermissionError, ImportError,
            RunLockedError) as e:
        if os.environ.get("ATVSNET_DEBUG"):
            raise
        print(f"atvsnet {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
