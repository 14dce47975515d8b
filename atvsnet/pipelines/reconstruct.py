"""From a folder of photos to a dense point cloud, on a CPU: ``atvsnet reconstruct PHOTOS --out DIR``.

Stages (cameras and ``DIR/scene``; a depth and a confidence map per reference view; their fusion into
``DIR/fused.ply``), what each stage records so that a rerun reuses only what was made from the same
inputs and settings, resuming and ranks under ``torchrun``: ``docs/reconstruct.md``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import torch
from tqdm.auto import tqdm

import mvsgeom
from mvsgeom import disparity_to_depth
from atvsnet.pipelines import adapt
from atvsnet.pipelines.checkpoint import checkpoint_name, load_checkpoint, model_from_checkpoint
from atvsnet.pipelines.distributed import DistContext, setup, teardown
from atvsnet.pipelines.options import ReconstructOptions
from atvsnet.pipelines.precision import describe
from atvsnet.pipelines.predict import predict_scene
from atvsnet.pipelines.predictions import (
    fuse_predictions,
    fusion_thresholds,
    has_prediction,
    write_prediction,
)
from atvsnet.pipelines.rundir import write_json
from atvsnet.pipelines.sfm import photo_cameras, write_photo_scene
from mvsgeom.io import read_mvsnet, read_mvsnet_cameras, read_pair
from mvsgeom.io.photos import file_digest, scan_photos

__all__ = ["ReconstructOptions", "reconstruct", "OUTPUTS"]

#: fusion's least number of agreeing views when the cameras come from structure from motion
SFM_MIN_CONSISTENT = 3
#: what reconstruct writes at the top of DIR (never taken for a photo when PHOTOS is DIR)
OUTPUTS = ("fused.ply", "preview.png", "reconstruct.json", "sfm", "scene", "depth", "confidence")


def _warn(message: str, warnings: list[str]) -> None:
    """One line on stderr, kept for reconstruct.json."""
    warnings.append(message)
    print(f"atvsnet reconstruct: warning: {message}", file=sys.stderr)


def _checkpoint(opts: ReconstructOptions) -> dict[str, Any] | None:
    """``method="atvsnet"``: the checkpoint, loaded and checked before any other work; else None."""
    return load_checkpoint(opts.checkpoint) if opts.method == "atvsnet" else None


def _model(scene: Path, ckpt: dict[str, Any] | None, opts: ReconstructOptions, needed: bool):
    """The checkpoint's network, first adapted to the whole scene if asked; None for ``classical``."""
    if ckpt is None or not needed:
        return None
    model = model_from_checkpoint(ckpt)[0].to(opts.device).eval()
    if opts.adapt:
        model = adapt.adapt_scene(
            model,
            read_mvsnet(scene, load_depth=False),
            steps=opts.adapt,
            num_planes=opts.num_planes,
            device=opts.device,
            precision=opts.precision,
            progress=opts.progress,
        ).model
    return model


def _estimate(
    view: mvsgeom.Scene, model, opts: ReconstructOptions
) -> tuple[torch.Tensor, torch.Tensor]:
    """Depth and confidence ``(H, W)`` of view 0: the network's, or ``classical_mvs``'s over its range."""
    if model is not None:
        pred = predict_scene(
            model,
            view.to(dtype=torch.float32),
            num_planes=opts.num_planes,
            device=opts.device,
            precision=opts.precision,
        )
        return pred.depth[0, 0], pred.confidence[0, 0]
    planes = mvsgeom.planes_from_range(view.disparity_range[0].double(), opts.num_planes)[0]
    disparity, confidence = mvsgeom.classical_mvs(
        view.images, view.K, view.cam_T_world, planes, scale=opts.scale
    )
    return disparity_to_depth(disparity)[0][0, 0], confidence[0, 0]


def _folder_digest(folder: Path) -> str:
    """SHA-256 over the names and contents of every file under ``folder`` (sorted)."""
    h = hashlib.sha256()
    for p in sorted(q for q in folder.rglob("*") if q.is_file() and q.name != "made.json"):
        h.update(str(p.relative_to(folder)).encode() + b"\0" + file_digest(p).encode())
    return h.hexdigest()


def _cameras_digest(cams) -> str:
    """SHA-256 of everything the scene is made from: names, photos' content, K, poses, sparse points, ranges."""
    h = hashlib.sha256()
    for n, p in zip(cams.names, cams.paths):
        h.update(n.encode() + b"\0" + file_digest(p).encode())
    for t in (
        cams.K,
        cams.cam_T_world,
        cams.points,
        cams.visibility,
        cams.depth_range,
        cams.pair_scores,
    ):
        h.update(b"-" if t is None else t.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def _scene(cams, out: Path, opts: ReconstructOptions) -> tuple[Path, bool]:
    """``DIR/scene`` for these cameras and settings: kept when ``scene/made.json`` says it was made
    from the same, else made again; returns (scene, remade)."""
    scene = out / "scene"
    made = {
        "cameras": _cameras_digest(cams),
        "max_size": opts.max_size,
        "num_planes": opts.num_planes,
        "depth_range": opts.depth_range,
    }
    stamp = scene / "made.json"
    if (scene / "pair.txt").is_file() and stamp.is_file() and json.loads(stamp.read_text()) == made:
        return scene, False
    if scene.exists():
        shutil.rmtree(scene)
    write_photo_scene(
        cams,
        scene,
        max_size=opts.max_size,
        num_planes=opts.num_planes,
        depth_range=opts.depth_range_values,
    )
    write_json(made, stamp)
    return scene, True


def map_record(
    scene: Path, ckpt: dict[str, Any] | None, opts: ReconstructOptions
) -> dict[str, Any]:
    """How this run makes its depth maps (each map's ``DIR/depth/NAME.json``): the method, the
    checkpoint's content, every setting that changes a map, and the scene's content."""
    rec: dict[str, Any] = {
        "method": opts.method,
        "num_planes": opts.num_planes,
        "num_sources": opts.num_sources,
        "scene": _folder_digest(scene),
    }
    if ckpt is None:
        rec["scale"] = opts.scale
    else:
        rec.update(
            checkpoint=str(checkpoint_name(opts.checkpoint)),
            checkpoint_sha256=file_digest(ckpt["path"]),
            adapt=opts.adapt,
            precision=describe(opts.precision, opts.device),  # what auto ran as
        )
        if opts.adapt:  # the adaptation's own defaults change its maps too
            rec.update(adapt_views=adapt.ADAPT_VIEWS, pseudo_weight=adapt.PSEUDO_WEIGHT)
    return rec


def _depth_maps(
    scene: Path, out: Path, ckpt: dict[str, Any] | None, opts: ReconstructOptions, ctx: DistContext
) -> dict[str, Any]:
    ids = list(read_mvsnet_cameras(scene).names)
    pairs = read_pair(scene / "pair.txt")
    rank, world = ctx.rank, ctx.world_size
    mine = ids[rank::world]
    record = map_record(scene, ckpt, opts)
    todo = [v for v in mine if not has_prediction(out, v, record=record)]
    stale = [v for v in todo if has_prediction(out, v)]  # maps made otherwise: replaced
    model = _model(scene, ckpt, opts, bool(todo))
    desc = "depth maps" if world == 1 else f"depth maps (rank {rank} of {world})"
    for vid in tqdm(todo, desc=desc, unit="view", disable=not opts.progress):
        sources = [ids[s] for s, _ in pairs.get(ids.index(vid), [])[: opts.num_sources]]
        view = read_mvsnet(scene, views=[vid, *sources], load_depth=False, dtype=torch.float64)
        depth, conf = (
            _estimate(view, model, opts) if view.num_views >= 2 else (torch.zeros(view.size),) * 2
        )
        write_prediction(out, vid, depth, conf, record=record)
    return {
        "views": len(mine),
        "computed": len(todo),
        "skipped": len(mine) - len(todo),
        "replaced": len(stale),
        "rank": rank,
        "world_size": world,
        "record": record,
    }


def _fuse(
    scene: Path, out: Path, record: dict[str, Any], opts: ReconstructOptions
) -> dict[str, Any]:
    full = read_mvsnet(scene, load_depth=False, dtype=torch.float64)
    base: dict[str, Any] = {"conf_threshold": 0.0} if opts.method == "classical" else {}
    if opts.cameras is None and full.num_views >= 4:  # SfM cameras: one more agreeing view
        least = mvsgeom.FUSION_PRESETS[opts.preset]["min_consistent"]
        base["min_consistent"] = max(least, SFM_MIN_CONSISTENT)
    th = fusion_thresholds(
        opts.preset, base, conf_threshold=opts.conf_threshold, min_consistent=opts.min_consistent
    )
    cloud = fuse_predictions(
        full, out, out / "fused.ply", preview=out / "preview.png", record=record, **th
    )
    return {"points": len(cloud), "thresholds": th, "report": dict(cloud.report)}


def _remove_temporaries(out: Path) -> list[str]:
    """Temporaries ``.NAME.*.tmp`` that a killed run left in DIR, DIR/depth and DIR/confidence."""
    gone = []
    for folder in (out, out / "depth", out / "confidence", out / "scene"):
        for p in folder.glob(".*.tmp") if folder.is_dir() else ():
            if p.is_file():
                p.unlink()
                gone.append(str(p))
    return gone


def _photos(photos: Path, out: Path, opts: ReconstructOptions, warnings: list[str]):
    """The readable photos (a scan; the others named in a warning), before any other work."""
    if opts.cameras is not None and not photos.is_dir():
        return None
    same = photos.resolve() == out.resolve()
    scan = scan_photos(
        photos, exclude=OUTPUTS if same else (), least=2 if opts.cameras is None else 0
    )
    if (
        scan.bad and opts.cameras is None
    ):  # with --cameras, the views left out are named once they are known
        _warn(scan.warning(), warnings)
    return scan


def _sfm_options(opts: ReconstructOptions) -> dict[str, Any]:
    if opts.cameras is not None:
        return {}
    return {
        "camera_model": opts.camera_model,
        "intrinsics": opts.intrinsics,
        "refine_intrinsics": opts.refine_intrinsics,
    }


def reconstruct(photos: str | Path, out: str | Path, **settings: Any) -> dict[str, Any]:
    """Photos to ``out/fused.ply`` (stages in the module docstring); returns the summary (also
    ``out/reconstruct.json``, written atomically): photos, skipped files, registered views,
    cameras, depth maps computed / kept / replaced and how they were made, fused points, seconds
    per stage. ``settings`` are the fields of :class:`ReconstructOptions` (``method``,
    ``checkpoint``, ``num_planes``, ``device``, ``precision``, ``preset``, ...; defaults and checks
    there), all checked before any work. Under ``torchrun`` the ranks split the reference views.

    Example:
        >>> reconstruct("no/such/folder", "out")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        FileNotFoundError: PHOTOS no/such/folder: not a folder
    """
    opts = ReconstructOptions(photos=str(photos), out=str(out), **settings)
    ctx = setup(opts.device)  # under torchrun: a process group; the ranks split the reference views
    try:
        opts = dataclasses.replace(
            opts, device=str(ctx.device), progress=opts.progress and ctx.is_main
        )
        return _reconstruct(Path(photos), Path(out), opts, ctx)
    finally:
        teardown(ctx)


def _reconstruct(
    photos: Path, out: Path, opts: ReconstructOptions, ctx: DistContext
) -> dict[str, Any]:
    start, seconds, warnings = time.perf_counter(), {}, []
    ckpt = _checkpoint(opts)
    scan = _photos(photos, out, opts, warnings)
    out.mkdir(parents=True, exist_ok=True)
    rank = ctx.rank
    if rank > 0:  # rank 0 makes the cameras and the scene; the others then read them
        ctx.barrier()
    else:
        _remove_temporaries(out)
    t = time.perf_counter()
    cams = photo_cameras(
        photos,
        out / "sfm",
        cameras=opts.cameras,
        names=scan.names if opts.cameras is None else None,
        progress=opts.progress,
        verbose=opts.verbose,
        **_sfm_options(opts),
    )
    for note in cams.report.get("rescaled", []):
        _warn(note, warnings)
    if cams.report.get("skipped"):
        _warn(
            f"--cameras: left out {len(cams.report['skipped'])} view(s) without a usable photo ("
            + "; ".join(f"{p}: {why}" for p, why in cams.report["skipped"].items())
            + ")",
            warnings,
        )
    seconds["cameras"] = time.perf_counter() - t
    t = time.perf_counter()
    scene, _ = _scene(cams, out, opts)  # other ranks (after the barrier) find it made
    seconds["scene"] = time.perf_counter() - t
    if rank == 0:
        ctx.barrier()
    t = time.perf_counter()
    depth = _depth_maps(scene, out, ckpt, opts, ctx)
    seconds["depth"] = time.perf_counter() - t
    ctx.barrier()
    skipped = scan.bad if opts.cameras is None else cams.report.get("skipped", {})
    counts = {
        "photos": len(scan.names) if scan else 0,
        "skipped_files": skipped,
        "registered": len(cams.names),
        "depth_maps": depth,
        "method": opts.method,
        "scene": str(scene),
    }
    if rank > 0:
        return {**counts, "seconds": seconds}
    t = time.perf_counter()
    fused = _fuse(scene, out, depth["record"], opts)
    seconds["fusion"] = time.perf_counter() - t
    seconds["total"] = time.perf_counter() - start
    summary = {
        **counts,
        "fused": fused,
        "cameras": cams.report.get("sfm", {"from": str(opts.cameras)}),
        "ply": str(out / "fused.ply"),
        "preview": str(out / "preview.png"),
        "warnings": warnings,
        "seconds": {k: round(v, 3) for k, v in seconds.items()},
    }
    write_json(summary, out / "reconstruct.json", default=float)
    return summary
