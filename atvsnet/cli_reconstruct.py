"""The ``reconstruct`` and ``sample`` subcommands of ``atvsnet`` (registered by :mod:`atvsnet.cli`).

Heavy imports happen inside the commands, so ``--help`` stays quick.
"""

from __future__ import annotations

import argparse
import json

__all__ = ["add_reconstruct", "add_sample"]

# the defaults of atvsnet.reconstruct.ReconstructOptions (a test keeps them equal; no torch import here)
DEFAULTS = dict(method="classical", max_size=640, num_sources=4, num_planes=96, scale=0.5, preset="default",
                device="cpu")


def add_reconstruct(sub) -> None:
    """Register ``atvsnet reconstruct PHOTOS --out DIR``."""
    d = argparse.Namespace(**DEFAULTS)
    p = sub.add_parser("reconstruct", help="photos -> cameras (pycolmap) -> depth maps -> fused PLY point cloud",
                       description="From a folder of photos to a dense point cloud on the CPU. Cameras by structure "
                                   "from motion (pycolmap, pip install mvsgeom-atvsnet[sfm]) or --cameras; sources and "
                                   "depth ranges from the sparse points (MVSNet's view selection); depth maps by "
                                   "--method; fusion. Writes DIR/scene (MVSNet layout, for predict / fuse), "
                                   "DIR/depth, DIR/confidence, DIR/fused.ply, DIR/preview.png, DIR/reconstruct.json. "
                                   "Re-running resumes: finished stages and views are skipped. Under torchrun the ranks "
                                   "split the reference views.",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("photos", metavar="PHOTOS", help="folder of photos (jpg, png, tif)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--cameras", default=None, help="an existing COLMAP model (text or binary) or MVSNet folder (cams/) "
                                                   "instead of structure from motion")
    p.add_argument("--method", choices=["classical", "atvsnet"], default=d.method,
                   help="depth maps: classical (mvsgeom.classical_mvs, training-free) or atvsnet (--checkpoint)")
    p.add_argument("--checkpoint", default=None, help="weights for --method atvsnet (file, run folder, shipped name)")
    p.add_argument("--adapt", type=int, default=0, metavar="STEPS",
                   help="--method atvsnet: first adapt the network to the scene (self-supervised, atvsnet adapt)")
    p.add_argument("--max-size", type=int, default=d.max_size, help="longest image side of the processing size")
    p.add_argument("--num-sources", type=int, default=d.num_sources, help="source views per reference")
    p.add_argument("--num-planes", type=int, default=d.num_planes, help="depth hypotheses D")
    p.add_argument("--scale", type=float, default=d.scale, help="classical: processing scale of classical_mvs")
    p.add_argument("--preset", default=d.preset, help="fusion thresholds: default, release, mvsnet")
    p.add_argument("--conf-threshold", type=float, default=None, help="override the preset's (classical: 0)")
    p.add_argument("--min-consistent", type=int, default=None, help="override the preset's view count "
                   "(default: the preset's; at least 3 with SfM cameras and 4+ views)")
    p.add_argument("--device", default=d.device, help="cpu, cuda, auto")
    p.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bars")
    p.set_defaults(func=_cmd_reconstruct)


def _cmd_reconstruct(args) -> int:
    from atvsnet.distributed import setup, teardown
    from atvsnet.reconstruct import ReconstructOptions, reconstruct

    ctx = setup(args.device)  # under torchrun: a process group; the ranks split the reference views
    opts = ReconstructOptions(cameras=args.cameras, method=args.method, checkpoint=args.checkpoint, adapt=args.adapt,
                              max_size=args.max_size, num_sources=args.num_sources, num_planes=args.num_planes,
                              scale=args.scale, preset=args.preset, conf_threshold=args.conf_threshold,
                              min_consistent=args.min_consistent, device=str(ctx.device),
                              progress=args.progress and ctx.is_main)
    try:
        s = reconstruct(args.photos, args.out, opts)
    finally:
        teardown(ctx)
    if not ctx.is_main:
        return 0
    d = s["depth_maps"]
    ranks = f" by rank 0 of {d['world_size']}" if d["world_size"] > 1 else ""
    print(f"registered {s['registered']} of {s['photos']} photos; depth maps: {d['computed']} computed, "
          f"{d['skipped']} kept{ranks}; fused {s['fused']['points']} points -> {s['ply']} "
          f"(preview {s['preview']}, scene {s['scene']})")
    return 0


def add_sample(sub) -> None:
    """Register ``atvsnet sample --out DIR``."""
    p = sub.add_parser("sample", help="write a rendered sample: an MVSNet scene and a folder of plain photos",
                       description="Render one photo-textured synthetic scene and write DIR/scene (MVSNet layout with "
                                   "exact depth, for predict / fuse / evaluate), DIR/photos (plain JPEGs, no cameras, "
                                   "for reconstruct) and DIR/gt_points.ply (the exact surface points).",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--views", type=int, default=12, help="number of views")
    p.add_argument("--size", default="240x320", help="image size HxW")
    p.add_argument("--seed", type=int, default=3, help="scene seed")
    p.set_defaults(func=_cmd_sample)


def _cmd_sample(args) -> int:
    h, sep, w = args.size.lower().partition("x")
    if not sep or not h.isdigit() or not w.isdigit():
        raise ValueError(f"--size must be HxW, e.g. 240x320, got {args.size!r}")
    from mvsgeom.synthetic import write_sample

    info = write_sample(args.out, seed=args.seed, views=args.views, height=int(h), width=int(w))
    print(json.dumps(info))
    return 0
