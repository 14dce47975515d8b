"""From a folder of photos to a dense point cloud, on a CPU: ``atvsnet reconstruct PHOTOS --out DIR``.

Stages (cameras and ``DIR/scene``; a depth and a confidence map per reference view; their fusion into
``DIR/fused.ply``), resuming and ranks under ``torchrun``: ``docs/reconstruct.md``.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist
from tqdm.auto import tqdm

import mvsgeom
from atvsnet import adapt, weights
from atvsnet.checkpoint import load_model
from atvsnet.options import ReconstructOptions
from atvsnet.predict import predict_scene
from mvsgeom.io import (fuse_predictions, has_prediction, list_photos, photo_cameras, read_mvsnet, read_mvsnet_cameras,
                        read_pair, write_photo_scene, write_prediction)

__all__ = ["ReconstructOptions", "reconstruct"]

#: fusion's least number of agreeing views when the cameras come from structure from motion
SFM_MIN_CONSISTENT = 3


def _rank() -> tuple[int, int]:  # under torchrun; (0, 1) without it
    world = int(os.environ.get("WORLD_SIZE", "1"))
    return (int(os.environ.get("RANK", "0")) if world > 1 else 0), max(world, 1)


def _barrier() -> None:  # only where a process group is initialised
    if dist.is_available() and dist.is_initialized():
        dist.barrier()


def _model(scene: Path, opts: ReconstructOptions, needed: bool):
    """The checkpoint's network (``method="atvsnet"``), first adapted to the whole scene if asked; else None."""
    if opts.method != "atvsnet":
        return None
    model = load_model(weights.DEFAULT if opts.checkpoint is None else opts.checkpoint)[0].to(opts.device).eval()
    if opts.adapt and needed:
        model = adapt.adapt_scene(model, read_mvsnet(scene, load_depth=False), steps=opts.adapt,
                                  num_planes=opts.num_planes, device=opts.device, progress=opts.progress).model
    return model


def _estimate(view: mvsgeom.Scene, model, opts: ReconstructOptions) -> tuple[torch.Tensor, torch.Tensor]:
    """Depth and confidence ``(H, W)`` of view 0: the network's, or ``classical_mvs``'s over its range."""
    if model is not None:
        pred = predict_scene(model, view.to(dtype=torch.float32), num_planes=opts.num_planes, device=opts.device)
        return pred.depth[0, 0], pred.confidence[0, 0]
    planes = mvsgeom.planes_from_range(view.disparity_range[0].double(), opts.num_planes)[0]
    disparity, confidence = mvsgeom.classical_mvs(view.images, view.K, view.cam_T_world, planes, scale=opts.scale)
    return mvsgeom.depth_to_disparity(disparity)[0][0, 0], confidence[0, 0]


def _depth_maps(scene: Path, out: Path, opts: ReconstructOptions) -> dict[str, Any]:
    ids = list(read_mvsnet_cameras(scene).names)
    pairs = read_pair(scene / "pair.txt")
    rank, world = _rank()
    mine = ids[rank::world]
    todo = [v for v in mine if not has_prediction(out, v)]
    model = _model(scene, opts, bool(todo))
    desc = "depth maps" if world == 1 else f"depth maps (rank {rank} of {world})"
    for vid in tqdm(todo, desc=desc, unit="view", disable=not opts.progress):
        sources = [ids[s] for s, _ in pairs.get(ids.index(vid), [])[:opts.num_sources]]
        view = read_mvsnet(scene, views=[vid, *sources], load_depth=False, dtype=torch.float64)
        depth, conf = _estimate(view, model, opts) if view.num_views >= 2 else (torch.zeros(view.size),) * 2
        write_prediction(out, vid, depth, conf)
    return {"views": len(mine), "computed": len(todo), "skipped": len(mine) - len(todo), "rank": rank,
            "world_size": world}


def _fuse(scene: Path, out: Path, opts: ReconstructOptions) -> dict[str, Any]:
    full = read_mvsnet(scene, load_depth=False, dtype=torch.float64)
    th = dict(mvsgeom.FUSION_PRESETS[opts.preset])
    if opts.method == "classical":
        th["conf_threshold"] = 0.0
    if opts.cameras is None and full.num_views >= 4:  # cameras from structure from motion: one more agreeing view
        th["min_consistent"] = max(th["min_consistent"], SFM_MIN_CONSISTENT)
    th.update({k: getattr(opts, k) for k in ("conf_threshold", "min_consistent") if getattr(opts, k) is not None})
    cloud = fuse_predictions(full, out, out / "fused.ply", preview=out / "preview.png", **th)
    return {"points": len(cloud), "thresholds": th, "report": dict(cloud.report)}


def reconstruct(photos: str | Path, out: str | Path, options: ReconstructOptions | None = None) -> dict[str, Any]:
    """Photos to ``out/fused.ply`` (stages in the module docstring); returns the summary (also
    ``out/reconstruct.json``): photos, registered views, depth maps computed / skipped, fused points.

    Example:
        >>> reconstruct("no/such/folder", "out")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        FileNotFoundError: PHOTOS no/such/folder: not a folder
    """
    opts = options or ReconstructOptions()
    photos, out = Path(photos), Path(out)
    num_photos = len(list_photos(photos)) if opts.cameras is None or photos.is_dir() else 0
    out.mkdir(parents=True, exist_ok=True)
    rank, _ = _rank()
    if rank > 0:  # rank 0 makes the cameras and the scene; the others then read them
        _barrier()
    cams = photo_cameras(photos, out / "sfm", cameras=opts.cameras, progress=opts.progress)
    scene = out / "scene"
    write_photo_scene(cams, scene, max_size=opts.max_size, num_planes=opts.num_planes)
    if rank == 0:
        _barrier()
    depth = _depth_maps(scene, out, opts)
    _barrier()
    counts = {"photos": num_photos, "registered": len(cams.names), "depth_maps": depth}
    if rank > 0:
        return {**counts, "method": opts.method, "scene": str(scene)}
    summary = {**counts, "fused": _fuse(scene, out, opts), "method": opts.method, "scene": str(scene),
               "ply": str(out / "fused.ply"), "preview": str(out / "preview.png")}
    (out / "reconstruct.json").write_text(json.dumps(summary, indent=2, default=float) + "\n")
    return summary
