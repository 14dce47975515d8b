"""From a folder of photos to a dense point cloud, on a CPU: ``atvsnet reconstruct PHOTOS --out DIR``.

Stages (each resumes: what is on disk already is kept):

1. **cameras**: ``mvsgeom.io.photo_cameras``: structure from motion with pycolmap (the
   optional extra ``sfm``, ``mvsgeom.io.sfm_cameras``) in ``DIR/sfm``, or ``cameras=`` an
   existing COLMAP model (text or binary) or an MVSNet folder (``cams/``).
2. **scene**: ``DIR/scene/`` in MVSNet layout at the processing size (longest side at most
   ``max_size``; ``mvsgeom.io.write_photo_scene``), so ``atvsnet predict`` / ``fuse`` take it.
3. **depth**: per reference view, ``DIR/depth/NAME.pfm`` and ``DIR/confidence/NAME.pfm``
   (the layout of ``atvsnet predict``) by ``method="classical"`` (``mvsgeom.classical_mvs``)
   or ``"atvsnet"`` (a checkpoint through ``atvsnet.predict.predict_scene``). One view and
   its sources are in memory at a time; views whose maps exist are skipped. Under ``torchrun``
   (``WORLD_SIZE`` > 1) rank r takes views r, r + W, ...; rank 0 writes the scene first and
   fuses after every rank is done (barriers only where a process group is initialised).
4. **fusion**: ``mvsgeom.fuse_depth_maps`` -> ``DIR/fused.ply`` and ``DIR/preview.png`` (the
   reference photo beside the cloud splatted into its camera, ``mvsgeom.splat_points``).
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist

import mvsgeom
# the only imports from the data package, in one place
from mvsgeom.io import (
    list_photos,
    photo_cameras,
    read_mvsnet,
    read_mvsnet_cameras,
    read_pair,
    read_pfm,
    write_pfm,
    write_photo_scene,
    write_ply,
)

__all__ = ["ReconstructOptions", "reconstruct"]

#: fusion's least number of agreeing views when the cameras come from structure from motion
SFM_MIN_CONSISTENT = 3


@dataclasses.dataclass(frozen=True)
class ReconstructOptions:
    """Options of :func:`reconstruct` (the ``atvsnet reconstruct`` flags).

    Attributes:
        cameras: ``None`` (structure from motion), a COLMAP model folder (text or binary) or an
            MVSNet folder with ``cams/``.
        method: ``"classical"`` or ``"atvsnet"`` (needs ``checkpoint``).
        checkpoint: weights for ``method="atvsnet"`` (file, run folder or shipped name).
        adapt: ``method="atvsnet"``: first adapt the network to the scene for this many
            self-supervised steps (:func:`atvsnet.adapt.adapt_scene`, every view in turn the
            reference; rerun when views are left to compute, on every rank alike).
        max_size: longest image side of the processing size (photos are downscaled to it).
        num_sources: source views per reference.
        num_planes: depth hypotheses D.
        scale: ``classical_mvs`` processing scale.
        preset: fusion thresholds (``mvsgeom.FUSION_PRESETS``); ``conf_threshold`` and
            ``min_consistent`` override it (``None``: the preset's; classical confidences are
            peak ratios, so ``classical`` defaults to ``conf_threshold=0``; with cameras from
            structure from motion and 4+ views ``min_consistent`` defaults to at least
            ``SFM_MIN_CONSISTENT`` = 3: on small photos SfM's focal length is a few % off, which
            bends every depth map slightly differently, and a third agreeing view drops the points
            that two bent maps happen to share).
        device: where the depth maps are computed.
        progress: show progress bars.
    """

    cameras: str | None = None
    method: str = "classical"
    checkpoint: str | None = None
    adapt: int = 0
    max_size: int = 640
    num_sources: int = 4
    num_planes: int = 96
    scale: float = 0.5
    preset: str = "default"
    conf_threshold: float | None = None
    min_consistent: int | None = None
    device: str = "cpu"
    progress: bool = True


def _sources(scene: Path, ids: list[str], num_sources: int) -> dict[str, list[str]]:
    pairs = read_pair(scene / "pair.txt")
    return {ids[r]: [ids[s] for s, _ in pairs.get(r, [])[:num_sources]] for r in range(len(ids))}


def _rank() -> tuple[int, int]:
    """This process's ``(rank, world_size)`` under ``torchrun``; ``(0, 1)`` without it."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    return (int(os.environ.get("RANK", "0")) if world > 1 else 0), max(world, 1)


def _barrier() -> None:
    if dist.is_available() and dist.is_initialized():
        dist.barrier()


def _depth_maps(scene: Path, out: Path, opts: ReconstructOptions) -> dict[str, Any]:
    from tqdm.auto import tqdm

    ids = list(read_mvsnet_cameras(scene).names)
    rank, world = _rank()
    sources = _sources(scene, ids, opts.num_sources)
    model = None
    if opts.method == "atvsnet":
        from atvsnet.checkpoint import load_checkpoint, model_from_checkpoint

        if opts.checkpoint is None:
            raise ValueError("--method atvsnet needs --checkpoint (a file, a run folder or a shipped name)")
        model, _ = model_from_checkpoint(load_checkpoint(opts.checkpoint))
        model = model.to(opts.device).eval()
        todo = [v for v in ids[rank::world] if not (out / "depth" / f"{v}.pfm").is_file()]
        if opts.adapt and todo:
            from atvsnet.adapt import adapt_scene

            whole = read_mvsnet(scene, load_depth=False)
            model = adapt_scene(model, whole, steps=opts.adapt, num_planes=opts.num_planes, device=opts.device,
                                progress=opts.progress).model
    for sub in ("depth", "confidence"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    done = skipped = 0
    mine = ids[rank::world]
    desc = "depth maps" if world == 1 else f"depth maps (rank {rank} of {world})"
    for vid in tqdm(mine, desc=desc, unit="view", disable=not opts.progress):
        dfile, cfile = out / "depth" / f"{vid}.pfm", out / "confidence" / f"{vid}.pfm"
        if dfile.is_file() and cfile.is_file():
            skipped += 1
            continue
        view = read_mvsnet(scene, views=[vid] + sources[vid], load_depth=False, dtype=torch.float64)
        H, W = view.size
        if view.num_views < 2:
            depth = conf = torch.zeros(H, W)
        elif model is not None:
            from atvsnet.predict import predict_scene

            pred = predict_scene(model, view.replace(images=view.images.float(), K=view.K.float(),
                                                     cam_T_world=view.cam_T_world.float(),
                                                     disparity_range=view.disparity_range.float()),
                                 num_planes=opts.num_planes, device=opts.device)
            depth, conf = pred.depth[0, 0], pred.confidence[0, 0]
        else:
            lo, hi = (float(x) for x in view.disparity_range[0])
            planes = mvsgeom.disparity_planes_from_depth(
                torch.tensor([1 / hi], dtype=torch.float64), torch.tensor([1 / lo], dtype=torch.float64),
                opts.num_planes)[0]
            disp, c = mvsgeom.classical_mvs(view.images, view.K, view.cam_T_world, planes, scale=opts.scale)
            depth, conf = mvsgeom.depth_to_disparity(disp)[0][0, 0], c[0, 0]
        write_pfm(dfile, depth.float().numpy())
        write_pfm(cfile, conf.float().numpy())
        done += 1
    return {"views": len(mine), "computed": done, "skipped": skipped, "rank": rank, "world_size": world}


def _fuse(scene: Path, out: Path, opts: ReconstructOptions) -> dict[str, Any]:
    from PIL import Image

    ids = list(read_mvsnet_cameras(scene).names)
    full = read_mvsnet(scene, load_depth=False, dtype=torch.float64)
    depths = torch.stack([torch.from_numpy(read_pfm(out / "depth" / f"{v}.pfm").copy()) for v in ids])[:, None]
    confs = torch.stack([torch.from_numpy(read_pfm(out / "confidence" / f"{v}.pfm").copy()) for v in ids])[:, None]
    th = dict(mvsgeom.FUSION_PRESETS[opts.preset])
    if opts.method == "classical":
        th["conf_threshold"] = 0.0
    if opts.cameras is None and len(ids) >= 4:  # cameras from structure from motion: one more agreeing view
        th["min_consistent"] = max(th["min_consistent"], SFM_MIN_CONSISTENT)
    if opts.conf_threshold is not None:
        th["conf_threshold"] = opts.conf_threshold
    if opts.min_consistent is not None:
        th["min_consistent"] = opts.min_consistent
    cloud = mvsgeom.fuse_depth_maps(depths.double(), full.K, full.cam_T_world, confidence=confs.double(),
                                    images=full.images, **th)
    write_ply(out / "fused.ply", cloud.points, cloud.colors)
    img, _ = mvsgeom.splat_points(cloud.points, cloud.colors, full.K[0], full.cam_T_world[0], full.size)
    side = torch.cat([full.images[0], img], -1).clamp(0, 1)
    Image.fromarray((side.permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)).save(out / "preview.png")
    return {"points": len(cloud), "thresholds": th, "report": dict(cloud.report)}


def reconstruct(photos: str | Path, out: str | Path, options: ReconstructOptions | None = None) -> dict[str, Any]:
    """Photos to ``out/fused.ply`` (stages in the module docstring); returns a summary dict.

    The summary (also ``out/reconstruct.json``) holds the number of photos, of registered
    views, the depth-map counts (computed / skipped on resume) and the fused point count.

    Example:
        >>> reconstruct("no/such/folder", "out")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        FileNotFoundError: PHOTOS no/such/folder: not a folder
    """
    opts = options or ReconstructOptions()
    if opts.method not in ("classical", "atvsnet"):
        raise ValueError(f"--method must be classical or atvsnet, got {opts.method!r}")
    if opts.adapt < 0 or (opts.adapt and opts.method != "atvsnet"):
        raise ValueError(f"--adapt must be >= 0 and needs --method atvsnet, got {opts.adapt} with {opts.method}")
    if opts.preset not in mvsgeom.FUSION_PRESETS:
        raise ValueError(f"--preset must be one of {sorted(mvsgeom.FUSION_PRESETS)}, got {opts.preset!r}")
    if opts.max_size < 32 or opts.num_sources < 1 or opts.num_planes < 2:
        raise ValueError(f"--max-size >= 32, --num-sources >= 1 and --num-planes >= 2 expected, got "
                         f"{opts.max_size}, {opts.num_sources}, {opts.num_planes}")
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
    if rank > 0:
        return {"photos": num_photos, "registered": len(cams.names), "depth_maps": depth, "method": opts.method,
                "scene": str(scene)}
    fused = _fuse(scene, out, opts)
    summary = {"photos": num_photos, "registered": len(cams.names), "depth_maps": depth, "fused": fused,
               "method": opts.method, "scene": str(scene), "ply": str(out / "fused.ply"),
               "preview": str(out / "preview.png")}
    (out / "reconstruct.json").write_text(json.dumps(summary, indent=2, default=float) + "\n")
    return summary
