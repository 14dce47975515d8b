"""The ``atvsnet`` command line: ``train``, ``evaluate``, ``predict``, ``fuse``, ``demo``.

Every subcommand has ``--help``. ``python -m atvsnet ...`` is the same program. Heavy imports
happen inside the subcommands, so ``--help`` is quick.

Examples::

    atvsnet train --config tiny --data synthetic --stage 1 --steps 2000 --out runs/tiny
    atvsnet train --config tiny --data synthetic --stage 1 --steps 4000 --out runs/tiny --resume
    atvsnet evaluate --checkpoint tiny-synthetic --data synthetic:test --views 2 --out eval.json
    atvsnet predict --checkpoint tiny-synthetic --scene SCENE_DIR --views 2 --out pred/
    atvsnet demo --out out/demo
"""

from __future__ import annotations

import argparse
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


def _add_train(sub) -> None:
    from atvsnet.train import TrainOptions

    d = TrainOptions()
    p = sub.add_parser("train", help="train stage 1 (two views) or stage 2 (aggregation)",
                       description="Train A-TVSNet. Stage 1: the two-view network from scratch (V = 2, "
                                   "loss 0.8 l(d^R) + sum_k w_k l(d^k)). Stage 2: only AAM1/AAM2, the rest "
                                   "frozen, V = 3, loss 0.8 l(d^R). RMSProp, lr 1e-3 x 0.9 every 10K steps. "
                                   "Checkpoints go to OUT/checkpoint-last.pt (atomic), metrics to "
                                   "OUT/metrics.jsonl. Under torchrun it trains with DDP.")
    p.add_argument("--config", choices=["tiny", "paper"], default=d.config, help="base model config (default tiny)")
    p.add_argument("--data", default=d.data,
                   help="synthetic | FORMAT:PATH (mvsnet, colmap, deepmvs, demon_pairs, release, demon_h5) | "
                        "PATH (format detected); PATH a scene or a folder of scenes (default synthetic)")
    p.add_argument("--stage", type=int, choices=[1, 2], default=d.stage, help="training stage (default 1)")
    p.add_argument("--steps", type=int, default=d.steps, help=f"total optimizer steps (default {d.steps})")
    p.add_argument("--out", required=True, help="run folder (checkpoint-last.pt, metrics.jsonl, options.json)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint-last.pt if present")
    p.add_argument("--init", default=None, help="stage 2: stage-1 checkpoint (file, run folder or shipped name)")
    p.add_argument("--views", type=int, default=None, help="views per sample (default 2 in stage 1, 3 in stage 2)")
    p.add_argument("--batch-size", type=int, default=d.batch_size, help=f"per process (default {d.batch_size})")
    p.add_argument("--size", default=f"{d.height}x{d.width}", help="training size HxW, multiples of 32 "
                                                                   f"(default {d.height}x{d.width})")
    p.add_argument("--num-planes", type=int, default=None, help="D (default: the config's num_planes)")
    p.add_argument("--planes", default=d.planes, metavar="PROTOCOL",
                   help="plane protocol: camera (the scene's range; synthetic: exact GT min..max), demon_gt, "
                        "eth3d_sparse, gt_minmax (default camera)")
    p.add_argument("--lr", type=float, default=d.lr, help=f"learning rate (default {d.lr})")
    p.add_argument("--lr-decay", type=float, default=d.lr_decay, help=f"decay factor (default {d.lr_decay})")
    p.add_argument("--lr-decay-every", type=int, default=d.lr_decay_every, help=f"steps (default {d.lr_decay_every})")
    p.add_argument("--optimizer", choices=["rmsprop", "adam"], default=d.optimizer, help="default rmsprop (paper)")
    p.add_argument("--seed", type=int, default=d.seed, help="model init, sample order, augmentation (default 0)")
    p.add_argument("--no-augment", dest="augment", action="store_false", help="no photometric augmentation")
    p.add_argument("--synthetic", action="append", default=[], metavar="KEY=VALUE",
                   help="synthetic_scene option for --data synthetic, e.g. --synthetic num_objects=2,5")
    _add_read_arg(p)
    p.add_argument("--log-every", type=int, default=d.log_every, help=f"steps per metrics line (default {d.log_every})")
    p.add_argument("--checkpoint-every", type=int, default=d.checkpoint_every,
                   help=f"steps per checkpoint (default {d.checkpoint_every}; always at the end)")
    p.add_argument("--workers", type=int, default=d.workers, help="DataLoader workers (default 0)")
    amp = p.add_mutually_exclusive_group()
    amp.add_argument("--amp", dest="amp", action="store_true", default=None, help="mixed precision (default: on CUDA)")
    amp.add_argument("--no-amp", dest="amp", action="store_false", help="full precision on CUDA too")
    p.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")
    _add_model_args(p)
    p.set_defaults(func=_cmd_train)


def _cmd_train(args) -> int:
    from atvsnet.inputs import parse_size
    from atvsnet.train import TrainOptions, parse_overrides, train

    h, w = parse_size(args.size)
    synth = _kv_options(args.synthetic, "--synthetic")
    opts = TrainOptions(
        config=args.config, overrides=parse_overrides(args.overrides), data=args.data, stage=args.stage,
        steps=args.steps, out=args.out, resume=args.resume, init=args.init, views=args.views,
        batch_size=args.batch_size, height=h, width=w, num_planes=args.num_planes, planes=args.planes, lr=args.lr,
        lr_decay=args.lr_decay, lr_decay_every=args.lr_decay_every, optimizer=args.optimizer, seed=args.seed,
        augment=args.augment, synthetic=synth, read=_kv_options(args.read, "--read"), log_every=args.log_every, checkpoint_every=args.checkpoint_every,
        workers=args.workers, device=args.device, amp=args.amp, progress=args.progress, precision=args.precision,
    )
    summary = train(opts)
    if summary.get("world_size", 1) == 1 or _rank() == 0:
        print(json.dumps(summary))
    return 0


def _kv_options(items: list[str], flag: str) -> dict:
    """``["a=1", "b=x,y"]`` -> ``{"a": 1, "b": ("x", "y")}`` for ``--synthetic`` / ``--read``."""
    from atvsnet.train import _parse_value

    out = {}
    for item in items:
        k, sep, v = item.partition("=")
        if not sep or not k.strip():
            raise ValueError(f"{flag} {item!r}: expected key=value")
        out[k.strip()] = _parse_value(v)
    if isinstance(out.get("dtype"), str):  # --read dtype=float64
        import torch

        if not isinstance(getattr(torch, out["dtype"], None), torch.dtype):
            raise ValueError(f"{flag} dtype={out['dtype']}: not a torch dtype")
        out["dtype"] = getattr(torch, out["dtype"])
    return out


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
    from atvsnet.train import parse_overrides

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
    from atvsnet.inputs import parse_size
    from atvsnet.sources import open_source

    model, config, ckpt, device = _load_for_inference(args, need_model=args.baseline != "median")
    info = _train_info(ckpt)
    size = parse_size(args.size)
    num_planes = args.num_planes or info.get("num_planes") or (config.num_planes if config else None)
    spec = "synthetic:test" if args.data == "synthetic" else args.data
    synth = {"natural_textures": 0.0, **dict(info.get("synthetic") or {}), **_kv_options(args.synthetic, "--synthetic")}
    if spec.startswith("synthetic") and size is None:
        size = (int(info.get("height", 64)), int(info.get("width", 96)))
    source = open_source(spec, views=args.views, size=size, start=args.start, shuffle=False, synthetic_options=synth,
                         read_options=_kv_options(args.read, "--read"))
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
    _add_read_arg(p)
    _add_eval_args(p)
    _add_model_args(p)
    p.set_defaults(func=_cmd_predict, baseline="model")


def _cmd_predict(args) -> int:
    from atvsnet.inputs import parse_size
    from atvsnet.predict import predict_folder

    model, config, ckpt, device = _load_for_inference(args)
    num_planes = args.num_planes or _train_info(ckpt).get("num_planes") or config.num_planes
    summary = predict_folder(model, args.scene, args.out, views=args.views, num_planes=num_planes,
                             size=parse_size(args.size), protocol=args.planes, format=args.format,
                             device=device, progress=args.progress, read_options=_kv_options(args.read, "--read"),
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

    from atvsnet.data.formats import read_pfm, read_scene
    from mvsgeom.fusion import FUSION_PRESETS, fuse_depth_maps
    from mvsgeom.ply import write_ply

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
    print(f"fused {len(names)} depth maps into {len(cloud)} points ({args.preset}: {th}) -> {args.out}")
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

    result = run_demo(args.out, checkpoint=args.checkpoint, scenes=args.scenes, start=args.start,
                      device=str(select_device(args.device)), progress=args.progress, precision=args.precision)
    keys = ("L1", "L1_rel", "sc_inv", "inlier_3")
    print(f"{'':<18}" + "".join(f"{k:>10}" for k in keys))
    for name, label in (("model", args.checkpoint), ("median_baseline", "GT-median const")):
        print(f"{label[:17]:<18}" + "".join(f"{result[name][k]:>10.4f}" for k in keys))
    print(f"wrote {args.out}/panel.png and {args.out}/metrics.json in {result['seconds']:.1f} s")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The ``atvsnet`` argument parser with every subcommand."""
    parser = argparse.ArgumentParser(
        prog="atvsnet", description="A-TVSNet on mvsgeom: train, evaluate, predict, fuse, demo.",
        formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split("Examples::", 1)[1],
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    _add_train(sub)
    for name in ("_add_evaluate", "_add_predict", "_add_fuse", "_add_demo"):
        fn = globals().get(name)
        if fn is not None:
            fn(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``atvsnet`` console script; returns the exit status.

    Errors in the user's input (bad options, missing files) print one line naming the problem
    and exit with status 2; ``ATVSNET_DEBUG=1`` shows the traceback instead.
    """
    import os

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        from atvsnet.threads import set_threads

        set_threads(getattr(args, "threads", None))
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError, FileExistsError, ImportError) as e:
        if os.environ.get("ATVSNET_DEBUG"):
            raise
        print(f"atvsnet {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
