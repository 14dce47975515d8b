"""From a folder of photos to a dense point cloud, on a CPU: ``atvsnet reconstruct PHOTOS --out DIR``.

Stages (each resumes: what is on disk already is kept):

1. **cameras**: structure from motion with pycolmap (the optional extra ``sfm``): SIFT features
   (one shared camera, PINHOLE, focal from the default prior), exhaustive matching for up to
   ``EXHAUSTIVE_MAX`` photos, sequential matching (neighbours in name order, quadratic overlap)
   above, incremental mapping (the model with most registered images), undistortion to pinhole.
   Or ``cameras=`` an existing COLMAP model (text or binary, undistorted by pycolmap) or an
   MVSNet folder (``cams/``; its ``pair.txt`` and depth lines are used when present).
2. **scene**: ``DIR/scene/`` in MVSNet layout (``images/``, ``cams/``, ``pair.txt``) at the
   processing size (longest side at most ``max_size``), so ``atvsnet predict`` / ``fuse`` take
   it. Sources per view by MVSNet's view-selection score (``mvsgeom.view_selection_scores``),
   depth ranges from the sparse points (``mvsgeom.depth_ranges_from_points``).
   ``DIR/scene/names.json`` maps the view ids to the photo names.
3. **depth**: per reference view, ``DIR/depth/NAME.pfm`` and ``DIR/confidence/NAME.pfm``
   (the layout of ``atvsnet predict``) by ``method="classical"`` (``mvsgeom.classical_mvs``)
   or ``"atvsnet"`` (a checkpoint through ``atvsnet.predict.predict_scene``). One view and
   its sources are in memory at a time; views whose maps exist are skipped.
4. **fusion**: ``mvsgeom.fuse_depth_maps`` -> ``DIR/fused.ply`` and ``DIR/preview.png`` (the
   reference photo beside the cloud splatted into its camera, ``mvsgeom.splat_points``).
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import torch

import mvsgeom
import mvsgeom.io
# the only imports from the data package, in one place
from mvsgeom.io import (
    read_mvsnet,
    read_mvsnet_cameras,
    read_pair,
    read_pfm,
    write_mvsnet_cam,
    write_pair,
    write_pfm,
)
from mvsgeom.io import MissingExtraError

__all__ = ["ReconstructOptions", "reconstruct", "sfm_cameras", "EXHAUSTIVE_MAX"]

EXHAUSTIVE_MAX = 60  # photos up to which every pair is matched
PHOTO_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp")


@dataclasses.dataclass(frozen=True)
class ReconstructOptions:
    """Options of :func:`reconstruct` (the ``atvsnet reconstruct`` flags).

    Attributes:
        cameras: ``None`` (structure from motion), a COLMAP model folder (text or binary) or an
            MVSNet folder with ``cams/``.
        method: ``"classical"`` or ``"atvsnet"`` (needs ``checkpoint``).
        checkpoint: weights for ``method="atvsnet"`` (file, run folder or shipped name).
        max_size: longest image side of the processing size (photos are downscaled to it).
        num_sources: source views per reference.
        num_planes: depth hypotheses D.
        scale: ``classical_mvs`` processing scale.
        preset: fusion thresholds (``mvsgeom.FUSION_PRESETS``); ``conf_threshold`` and
            ``min_consistent`` override it (``None``: the preset's; classical confidences are
            peak ratios, so ``classical`` defaults to ``conf_threshold=0``).
        device: where the depth maps are computed.
        progress: show progress bars.
    """

    cameras: str | None = None
    method: str = "classical"
    checkpoint: str | None = None
    max_size: int = 640
    num_sources: int = 4
    num_planes: int = 96
    scale: float = 0.5
    preset: str = "default"
    conf_threshold: float | None = None
    min_consistent: int | None = None
    device: str = "cpu"
    progress: bool = True


def _pycolmap():
    try:
        import pycolmap
    except ImportError as exc:
        raise MissingExtraError("structure from motion needs the optional package 'pycolmap': "
                                "pip install mvsgeom-atvsnet[sfm] (or pass --cameras)") from exc
    return pycolmap


def _photos(folder: Path) -> list[str]:
    if not folder.is_dir():
        raise FileNotFoundError(f"PHOTOS {folder}: not a folder")
    names = sorted(p.name for p in folder.iterdir() if p.suffix.lower() in PHOTO_SUFFIXES)
    if len(names) < 2:
        raise ValueError(f"PHOTOS {folder}: found {len(names)} photo(s) ({'/'.join(PHOTO_SUFFIXES)}); need at least 2")
    return names


def sfm_cameras(photos: str | Path, work: str | Path, *, progress: bool = True) -> Path:
    """Structure from motion on a folder of photos; returns the undistorted model folder.

    Writes ``work/database.db``, ``work/sparse/`` (every model), ``work/best/`` (binary, the
    model with most registered images) and ``work/dense/`` (``images/`` undistorted to pinhole,
    ``sparse/`` binary). Skips what exists. ``progress=False`` keeps COLMAP's INFO log quiet.

    Example:
        >>> sfm_cameras("no/such/folder", "work")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        FileNotFoundError: PHOTOS no/such/folder: not a folder
    """
    photos, work = Path(photos), Path(work)
    names = _photos(photos)
    dense = work / "dense"
    if (dense / "sparse" / "images.bin").is_file():
        return dense
    pycolmap = _pycolmap()
    if not progress:  # COLMAP's own log lines are its progress report
        pycolmap.logging.minloglevel = max(int(pycolmap.logging.minloglevel), 1)
    work.mkdir(parents=True, exist_ok=True)
    db = work / "database.db"
    if db.exists():
        db.unlink()  # a half-made database from an interrupted run
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "PINHOLE"
    pycolmap.extract_features(db, photos, image_names=names, camera_mode=pycolmap.CameraMode.SINGLE,
                              reader_options=reader, device=pycolmap.Device.cpu)
    if len(names) <= EXHAUSTIVE_MAX:
        pycolmap.match_exhaustive(db, device=pycolmap.Device.cpu)
    else:
        pycolmap.match_sequential(db, device=pycolmap.Device.cpu)
    opts = pycolmap.IncrementalPipelineOptions()
    opts.random_seed = 0
    opts.mapper.init_min_tri_angle = 4.0  # photo sets with short baselines still initialise
    sparse = work / "sparse"
    if sparse.exists():
        shutil.rmtree(sparse)
    sparse.mkdir(parents=True)
    models = pycolmap.incremental_mapping(db, photos, sparse, options=opts)
    if not models:
        raise ValueError(f"PHOTOS {photos}: structure from motion registered no images (too little overlap or texture?)")
    best = max(models.values(), key=lambda r: r.num_reg_images())
    best_dir = work / "best"
    best_dir.mkdir(exist_ok=True)
    best.write(best_dir)
    tmp = work / "dense.tmp"
    if tmp.exists():
        shutil.rmtree(tmp)
    pycolmap.undistort_images(tmp, best_dir, photos)
    tmp.rename(dense)
    return dense


@dataclasses.dataclass(frozen=True)
class _Cameras:
    names: list[str]  # photo names
    paths: list[Path]  # images (undistorted)
    K: torch.Tensor  # (V, 3, 3) float64, pixels of the images at paths
    cam_T_world: torch.Tensor  # (V, 4, 4) float64
    points: torch.Tensor | None = None  # (P, 3)
    visibility: torch.Tensor | None = None  # (V, P)
    depth_range: torch.Tensor | None = None  # (V, 2) depth min, max
    pair_scores: torch.Tensor | None = None


def _colmap_cameras(model: Path, image_dir: Path) -> _Cameras:
    """Cameras and sparse points of an undistorted (pinhole) COLMAP model, text or binary."""
    pycolmap = _pycolmap()
    rec = pycolmap.Reconstruction(model)
    images = sorted((im for im in rec.images.values() if im.has_pose), key=lambda im: im.name)
    if len(images) < 2:
        raise ValueError(f"COLMAP model {model}: {len(images)} registered image(s); need at least 2")
    Ks, Ts = [], []
    for im in images:
        cam = im.camera
        if cam.model_name not in ("PINHOLE", "SIMPLE_PINHOLE"):
            raise ValueError(f"COLMAP model {model}: camera {cam.camera_id} is {cam.model_name}, not pinhole (undistort first)")
        K = np.array(cam.calibration_matrix(), dtype=np.float64)
        K[:2, 2] -= 0.5  # COLMAP's top-left pixel centre is (0.5, 0.5); ours is (0, 0)
        Ks.append(K)
        Ts.append(np.vstack([np.asarray(im.cam_from_world().matrix(), dtype=np.float64), [0, 0, 0, 1]]))
    row = {im.image_id: i for i, im in enumerate(images)}
    pts, hits = [], []
    for col, (pid, p) in enumerate(rec.points3D.items()):
        pts.append(np.asarray(p.xyz, dtype=np.float64))
        hits += [(row[e.image_id], col) for e in p.track.elements if e.image_id in row]
    vis = torch.zeros(len(images), len(pts), dtype=torch.bool)
    if hits:
        rc = torch.tensor(hits)
        vis[rc[:, 0], rc[:, 1]] = True
    return _Cameras([im.name for im in images], [image_dir / im.name for im in images],
                    torch.tensor(np.stack(Ks)), torch.tensor(np.stack(Ts)),
                    torch.tensor(np.array(pts).reshape(-1, 3)), vis)


def _mvsnet_cameras(root: Path, photos: Path) -> _Cameras:
    cams = read_mvsnet_cameras(root, dtype=torch.float64)
    paths = []
    for n in cams.names:
        found = [d / f"{n}{s}" for d in (photos, root / "images") for s in PHOTO_SUFFIXES if (d / f"{n}{s}").is_file()]
        if not found:
            raise FileNotFoundError(f"--cameras {root}: no image for view {n} in {photos} or {root / 'images'}")
        paths.append(found[0])
    rng = None
    if cams.disparity_range is not None:
        rng = torch.stack([1 / cams.disparity_range[:, 1], 1 / cams.disparity_range[:, 0]], -1)
    return _Cameras(list(cams.names), paths, cams.K, cams.cam_T_world, depth_range=rng, pair_scores=cams.pair_scores)


def _load_cameras(photos: Path, out: Path, opts: ReconstructOptions) -> _Cameras:
    if opts.cameras is None:
        dense = sfm_cameras(photos, out / "sfm", progress=opts.progress)
        return _colmap_cameras(dense / "sparse", dense / "images")
    cam_path = Path(opts.cameras)
    if (cam_path / "cams").is_dir():
        return _mvsnet_cameras(cam_path, photos)
    if not cam_path.is_dir():
        raise FileNotFoundError(f"--cameras {cam_path}: not a folder (a COLMAP model or an MVSNet scene)")
    pycolmap = _pycolmap()
    dense = out / "sfm" / "dense"
    if not (dense / "sparse" / "images.bin").is_file():
        tmp = out / "sfm" / "dense.tmp"
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.parent.mkdir(parents=True, exist_ok=True)
        pycolmap.undistort_images(tmp, cam_path, photos)
        tmp.rename(dense)
    return _colmap_cameras(dense / "sparse", dense / "images")


def _write_scene(cams: _Cameras, scene: Path, opts: ReconstructOptions) -> None:
    """DIR/scene in MVSNet layout at the processing size; pair.txt is written last (= complete)."""
    from PIL import Image

    if (scene / "pair.txt").is_file():
        return
    V = len(cams.names)
    ids = [f"{i:08d}" for i in range(V)]
    depth_range = cams.depth_range
    if cams.points is not None and cams.points.shape[0]:
        depth_range = mvsgeom.depth_ranges_from_points(cams.points, cams.visibility, cams.cam_T_world)
        scores = mvsgeom.view_selection_scores(cams.points, cams.visibility, cams.cam_T_world)
    else:
        scores = cams.pair_scores
    if depth_range is not None:
        ok = (depth_range[:, 1] > depth_range[:, 0]) & (depth_range[:, 0] > 0)
        if bool(ok.any()) and not bool(ok.all()):  # views that see no sparse point: the range of all others
            union = torch.stack([depth_range[ok, 0].min(), depth_range[ok, 1].max()])
            depth_range = torch.where(ok[:, None], depth_range, union)
    if depth_range is None or not bool((depth_range[:, 1] > depth_range[:, 0]).all() and (depth_range[:, 0] > 0).all()):
        raise ValueError("no depth range: the cameras carry no sparse points seen in front of them and no depth "
                         "line (give MVSNet cam files with a depth range)")
    (scene / "images").mkdir(parents=True, exist_ok=True)
    (scene / "cams").mkdir(exist_ok=True)
    for i, (vid, path) in enumerate(zip(ids, cams.paths)):
        im = Image.open(path).convert("RGB")
        W, H = im.size
        s = min(1.0, opts.max_size / max(W, H))
        K = cams.K[i:i + 1]
        if s < 1:
            w, h = max(1, round(W * s)), max(1, round(H * s))
            im = im.resize((w, h), Image.Resampling.LANCZOS)
            K = mvsgeom.scale_intrinsics(K, w / W, h / H)
        im.save(scene / "images" / f"{vid}.png")
        write_mvsnet_cam(scene / "cams" / f"{vid}_cam.txt", K[0], cams.cam_T_world[i],
                         depth_min=float(depth_range[i, 0]), depth_max=float(depth_range[i, 1]),
                         num_planes=opts.num_planes, form="interval")
    pairs = {}
    for i in range(V):
        if scores is not None and bool((scores[i] > 0).any()):
            order = [j for j in torch.argsort(scores[i], descending=True).tolist() if j != i and scores[i, j] > 0]
            pairs[i] = [(j, float(scores[i, j])) for j in order[:10]]
        else:
            pairs[i] = [(j, 1.0) for j in sorted(range(V), key=lambda j: abs(j - i)) if j != i][:10]
    (scene / "names.json").write_text(json.dumps(dict(zip(ids, cams.names)), indent=1) + "\n")
    write_pair(scene / "pair.txt", pairs)


def _sources(scene: Path, ids: list[str], num_sources: int) -> dict[str, list[str]]:
    pairs = read_pair(scene / "pair.txt")
    return {ids[r]: [ids[s] for s, _ in pairs.get(r, [])[:num_sources]] for r in range(len(ids))}


def _depth_maps(scene: Path, out: Path, opts: ReconstructOptions) -> dict[str, Any]:
    from tqdm.auto import tqdm

    ids = list(read_mvsnet_cameras(scene).names)
    sources = _sources(scene, ids, opts.num_sources)
    model = None
    if opts.method == "atvsnet":
        from atvsnet.checkpoint import load_checkpoint, model_from_checkpoint

        if opts.checkpoint is None:
            raise ValueError("--method atvsnet needs --checkpoint (a file, a run folder or a shipped name)")
        model, _ = model_from_checkpoint(load_checkpoint(opts.checkpoint))
        model = model.to(opts.device).eval()
    for sub in ("depth", "confidence"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    done = skipped = 0
    for vid in tqdm(ids, desc="depth maps", unit="view", disable=not opts.progress):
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
            ok = disp > 0
            depth = torch.where(ok, 1 / torch.where(ok, disp, torch.ones_like(disp)), torch.zeros_like(disp))[0, 0]
            conf = c[0, 0]
        write_pfm(dfile, depth.float().numpy())
        write_pfm(cfile, conf.float().numpy())
        done += 1
    return {"views": len(ids), "computed": done, "skipped": skipped}


def _fuse(scene: Path, out: Path, opts: ReconstructOptions) -> dict[str, Any]:
    from PIL import Image

    ids = list(read_mvsnet_cameras(scene).names)
    full = read_mvsnet(scene, load_depth=False, dtype=torch.float64)
    depths = torch.stack([torch.from_numpy(read_pfm(out / "depth" / f"{v}.pfm").copy()) for v in ids])[:, None]
    confs = torch.stack([torch.from_numpy(read_pfm(out / "confidence" / f"{v}.pfm").copy()) for v in ids])[:, None]
    th = dict(mvsgeom.FUSION_PRESETS[opts.preset])
    if opts.method == "classical":
        th["conf_threshold"] = 0.0
    if opts.conf_threshold is not None:
        th["conf_threshold"] = opts.conf_threshold
    if opts.min_consistent is not None:
        th["min_consistent"] = opts.min_consistent
    cloud = mvsgeom.fuse_depth_maps(depths.double(), full.K, full.cam_T_world, confidence=confs.double(),
                                    images=full.images, **th)
    mvsgeom.io.write_ply(out / "fused.ply", cloud.points, cloud.colors)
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
    if opts.preset not in mvsgeom.FUSION_PRESETS:
        raise ValueError(f"--preset must be one of {sorted(mvsgeom.FUSION_PRESETS)}, got {opts.preset!r}")
    if opts.max_size < 32 or opts.num_sources < 1 or opts.num_planes < 2:
        raise ValueError(f"--max-size >= 32, --num-sources >= 1 and --num-planes >= 2 expected, got "
                         f"{opts.max_size}, {opts.num_sources}, {opts.num_planes}")
    photos, out = Path(photos), Path(out)
    num_photos = len(_photos(photos)) if opts.cameras is None or photos.is_dir() else 0
    out.mkdir(parents=True, exist_ok=True)
    cams = _load_cameras(photos, out, opts)
    scene = out / "scene"
    _write_scene(cams, scene, opts)
    depth = _depth_maps(scene, out, opts)
    fused = _fuse(scene, out, opts)
    summary = {"photos": num_photos, "registered": len(cams.names), "depth_maps": depth, "fused": fused,
               "method": opts.method, "scene": str(scene), "ply": str(out / "fused.ply"),
               "preview": str(out / "preview.png")}
    (out / "reconstruct.json").write_text(json.dumps(summary, indent=2, default=float) + "\n")
    return summary
