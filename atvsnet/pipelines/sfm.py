"""Cameras from plain photos (structure from motion with pycolmap) or from a stored model, and
the ``scene/`` folder in MVSNet layout that ``atvsnet reconstruct`` builds from them.

* :func:`sfm_cameras`: pycolmap (the optional extra ``sfm``) on the readable photos
  (:func:`mvsgeom.io.photos.scan_photos`): SIFT features with one camera per physical camera
  (EXIF make, model and image size), a lens model with distortion (``camera_model``, default
  ``SIMPLE_RADIAL``), the focal prior from EXIF where present (or ``intrinsics``), photos smaller
  than ``SFM_MIN_SIDE`` enlarged by a whole factor for SfM (the cameras scaled back), exhaustive
  matching for up to ``EXHAUSTIVE_MAX`` photos, sequential matching above, incremental mapping
  (the model with most registered images), undistortion to pinhole. COLMAP's log goes to
  ``work/colmap.log``; what was asked and what came out is in ``work/sfm.json``, and a rerun with
  other photos or settings redoes the work.
* :func:`photo_cameras`: those cameras, or an existing COLMAP model (text or binary, checked and
  undistorted by pycolmap), an MVSNet folder (``cams/``) or a Middlebury ``*_par.txt``, as
  :class:`PhotoCameras`.
* :func:`write_photo_scene`: ``images/``, ``cams/``, ``pair.txt`` and ``names.json`` at the
  processing size; sources by MVSNet's view-selection score, depth ranges from the sparse points.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import shutil
import sqlite3
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch

from atvsnet.nn.model import disparity_to_depth
from atvsnet.pipelines.rundir import write_json
from mvsgeom import (
    depth_ranges_from_points,
    scale_intrinsics,
    view_selection_scores,
)
from mvsgeom.io import (
    MissingExtraError,
    PathLike,
    read_middlebury_par_cameras,
    read_mvsnet_cameras,
    write_mvsnet_cam,
    write_pair,
)
from mvsgeom.io.colmap import check_colmap_model
from mvsgeom.io.middlebury import find_middlebury_par
from mvsgeom.io.photos import PHOTO_SUFFIXES, check_photo, exif_camera, file_digest, scan_photos

__all__ = [
    "EXHAUSTIVE_MAX",
    "PHOTO_SUFFIXES",
    "CAMERA_MODELS",
    "PhotoCameras",
    "list_photos",
    "parse_intrinsics",
    "sfm_cameras",
    "photo_cameras",
    "write_photo_scene",
    "colmap_log",
]

EXHAUSTIVE_MAX = 60  # photos up to which every pair is matched
#: lens models SfM may estimate (COLMAP's names); "auto" is SIMPLE_RADIAL (one focal length and k1), or
#: OPENCV (fx, fy, k1, k2, p1, p2) when a K file gives fx != fy
RECONSTRUCT_PLANES = 96  # D of a reconstruction (its scene's cams and depth maps) unless told
CAMERA_MODELS = ("auto", "SIMPLE_PINHOLE", "PINHOLE", "SIMPLE_RADIAL", "RADIAL", "OPENCV")
_SINGLE_FOCAL = {"SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL"}
_EXTRA_PARAMS = {"SIMPLE_PINHOLE": 0, "PINHOLE": 0, "SIMPLE_RADIAL": 1, "RADIAL": 2, "OPENCV": 4}
_RECORD_VERSION = 3  # bump when the SfM recipe changes, so older work folders are redone
#: photos whose longer side is at most this many pixels get SIFT's peak threshold SMALL_PHOTO_PEAK_THRESHOLD
#: instead of COLMAP's 0.0067: about twice the features, and with them the focal length (docs/reconstruct.md)
SMALL_PHOTO_SIDE = 1600
SMALL_PHOTO_PEAK_THRESHOLD = 0.002
#: photos whose longer side is below this many pixels are matched and mapped on copies enlarged by the
#: smallest whole factor that reaches it (``work/images``; the cameras are scaled back after mapping): on
#: 320-px photos the rotations scattered (0.11 degrees with a focal prior), on 640-px copies not (docs/reconstruct.md)
SFM_MIN_SIDE = 640
#: a principal point further than this share of the size off a photo's centre, which a 90-degree turn of the
#: photo would bring to within half of it, means photos turned from the ones the cameras were made for
ROTATED_OFF_CENTRE = 0.1


def _pycolmap():
    try:
        import pycolmap
    except ImportError as exc:
        raise MissingExtraError(
            "structure from motion needs the optional package 'pycolmap': "
            "pip install mvsgeom-atvsnet[sfm] (or pass --cameras)"
        ) from exc
    return pycolmap


def list_photos(folder: PathLike) -> list[str]:
    """The sorted names of the readable photos (``PHOTO_SUFFIXES``) in ``folder``; at least 2
    (:func:`mvsgeom.io.photos.scan_photos`, whose ``bad`` names the files left out).

    Raises:
        FileNotFoundError: not a folder. ValueError: fewer than 2 photos.

    Example:
        >>> import tempfile
        >>> from PIL import Image
        >>> d = Path(tempfile.mkdtemp())
        >>> for n in ("b.JPG", "a.png", "notes.txt"):
        ...     Image.new("RGB", (4, 4)).save(d / n, format="PNG")
        >>> list_photos(d)
        ['a.png', 'b.JPG']
    """
    return scan_photos(folder).names


@contextlib.contextmanager
def colmap_log(path: PathLike, *, verbose: bool = False) -> Iterator[None]:
    """Send what the process writes to file descriptors 1 and 2 (COLMAP's glog lines and its
    ``std::cout``) to the end of ``path`` while the block runs; ``verbose=True`` leaves them be."""
    if verbose:
        yield
        return
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    sys.stdout.flush()
    sys.stderr.flush()
    saved = os.dup(1), os.dup(2)
    try:
        with open(path, "ab") as log:
            os.dup2(log.fileno(), 1)
            os.dup2(log.fileno(), 2)
            try:
                yield
            finally:
                sys.stdout.flush()
                sys.stderr.flush()
                os.dup2(saved[0], 1)
                os.dup2(saved[1], 2)
    finally:
        for fd in saved:
            os.close(fd)


def parse_intrinsics(text: str | None) -> dict[str, Any]:
    """``--intrinsics``: ``auto`` (EXIF where present, else COLMAP's prior of 1.2 x the longer side),
    ``exif`` (every photo must carry an EXIF focal length), a focal length in pixels (``1520``), or
    a file holding a 3 x 3 K (this project's pixel centres: the top-left pixel at (0, 0)).

    Returns:
        ``{"kind": "auto" | "exif" | "focal" | "K", "focal": float | None, "K": 3x3 list | None}``.

    Example:
        >>> parse_intrinsics("1520")["focal"], parse_intrinsics(None)["kind"]
        (1520.0, 'auto')
    """
    text = "auto" if text is None else str(text).strip()
    if text.lower() in ("auto", "exif"):
        return {"kind": text.lower(), "focal": None, "K": None}
    try:
        focal = float(text)
    except ValueError:
        focal = None
    if focal is not None:
        if not (np.isfinite(focal) and focal > 0):
            raise ValueError(
                f"--intrinsics: a focal length must be finite and > 0 pixels, got {text}"
            )
        return {"kind": "focal", "focal": focal, "K": None}
    path = Path(text)
    if not path.is_file():
        raise FileNotFoundError(
            f"--intrinsics {text}: not 'auto', 'exif', a focal length in pixels or a K file"
        )
    try:
        K = np.loadtxt(path, dtype=np.float64, ndmin=2)
    except ValueError as exc:
        raise ValueError(f"--intrinsics {path}: not a 3 x 3 matrix of numbers ({exc})") from None
    if (
        K.shape != (3, 3)
        or not np.isfinite(K).all()
        or K[0, 0] <= 0
        or K[1, 1] <= 0
        or not np.allclose(K[2], [0, 0, 1])
        or K[1, 0] != 0
    ):
        raise ValueError(
            f"--intrinsics {path}: expected a 3 x 3 K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with "
            f"fx, fy > 0, got {K.tolist()}"
        )
    return {"kind": "K", "focal": None, "K": K.tolist()}


def check_lens_options(camera_model: str, intrinsics: str | None) -> str:
    """The COLMAP lens model that ``--camera-model`` and ``--intrinsics`` ask for; ValueError
    naming the flag for a bad value (so it is refused before any work)."""
    return _lens_model(camera_model, parse_intrinsics(intrinsics))


def _lens_model(camera_model: str, intrinsics: dict[str, Any]) -> str:
    """The COLMAP model for ``camera_model`` ("auto": SIMPLE_RADIAL, or OPENCV for a K with fx != fy)."""
    if camera_model not in CAMERA_MODELS:
        raise ValueError(f"--camera-model must be one of {CAMERA_MODELS}, got {camera_model!r}")
    K = intrinsics["K"]
    square = K is None or abs(K[0][0] - K[1][1]) <= 1e-3 * K[0][0]
    if camera_model == "auto":
        return "SIMPLE_RADIAL" if square else "OPENCV"
    if not square and camera_model in _SINGLE_FOCAL:
        raise ValueError(
            f"--intrinsics gives fx {K[0][0]} != fy {K[1][1]}, which --camera-model {camera_model} "
            f"(one focal length) cannot hold; use PINHOLE or OPENCV"
        )
    return camera_model


def _colmap_params(model: str, width: int, height: int, focal: float | None, K: list | None) -> str:
    """COLMAP's ``camera_params`` string (its pixel centres: the top-left at (0.5, 0.5)); '' = its prior."""
    if K is not None:
        fx, fy, cx, cy = K[0][0], K[1][1], K[0][2] + 0.5, K[1][2] + 0.5
    elif focal is not None:
        fx = fy = focal
        cx, cy = width / 2, height / 2
    else:
        return ""
    head = [(fx + fy) / 2] if model in _SINGLE_FOCAL else [fx, fy]
    return ",".join(f"{v:.10g}" for v in [*head, cx, cy] + [0.0] * _EXTRA_PARAMS[model])


def _camera_groups(
    photos: Path, names: list[str], intrinsics: dict[str, Any]
) -> list[dict[str, Any]]:
    """The photos by physical camera (EXIF make, model, image size and EXIF focal), each with its
    focal prior and where it came from."""
    groups: dict[tuple, dict[str, Any]] = {}
    missing = []
    for n in names:
        ex = exif_camera(photos / n)
        if intrinsics["kind"] == "exif" and ex["focal_px"] is None:
            missing.append(n)
        focal, source = ex["focal_px"], ex["focal_from"]
        if intrinsics["kind"] == "focal":
            focal, source = intrinsics["focal"], "--intrinsics"
        elif intrinsics["kind"] == "K":
            focal, source = None, "--intrinsics (K file)"
        key = (
            ex["make"],
            ex["model"],
            ex["width"],
            ex["height"],
            None if focal is None else round(focal, 3),
        )
        g = groups.setdefault(
            key,
            {
                "make": ex["make"],
                "model": ex["model"],
                "width": ex["width"],
                "height": ex["height"],
                "focal_prior": focal,
                "focal_from": source or "COLMAP's prior (1.2 x the longer side)",
                "names": [],
            },
        )
        g["names"].append(n)
    if missing:
        raise ValueError(
            f"--intrinsics exif: no EXIF focal length (FocalLength with FocalPlaneXResolution, or "
            f"FocalLengthIn35mmFilm) in {', '.join(missing[:5])}{' ...' if len(missing) > 5 else ''}"
        )
    return list(groups.values())


def _inputs_record(photos: Path, names: list[str], **settings: Any) -> dict[str, Any]:
    """What an SfM run depends on: the photos' content and the settings."""
    return {
        "version": _RECORD_VERSION,
        "photos": {n: file_digest(photos / n) for n in names},
        **settings,
    }


def _database_summary(db: Path, names: list[str]) -> str:
    """Features per photo and verified pairs, for the message of a run that registered nothing."""
    try:
        with contextlib.closing(sqlite3.connect(db)) as con:
            feats = [r[0] for r in con.execute("SELECT rows FROM keypoints")]
            pairs = con.execute(
                "SELECT COUNT(*) FROM two_view_geometries WHERE rows > 0"
            ).fetchone()[0]
    except sqlite3.Error:
        return ""
    f = sorted(feats) or [0]
    total = len(names) * (len(names) - 1) // 2
    return (
        f"; SIFT features per photo: min {f[0]}, median {f[len(f) // 2]}; image pairs with verified matches: "
        f"{pairs} of {total}"
    )


def _clear(work: Path) -> None:
    for sub in ("database.db", "images", "sparse", "best", "dense", "dense.tmp", "sfm.json"):
        p = work / sub
        if p.is_dir():
            shutil.rmtree(p)
        elif p.exists():
            p.unlink()


def sfm_cameras(
    photos: PathLike,
    work: PathLike,
    *,
    names: list[str] | None = None,
    camera_model: str = "auto",
    intrinsics: str | None = "auto",
    refine_intrinsics: bool | None = None,
    progress: bool = True,
    verbose: bool = False,
    num_threads: int = 1,
    seed: int = 0,
) -> Path:
    """Structure from motion on a folder of photos; returns the undistorted model folder.

    Writes ``work/database.db``, ``work/images/`` (photos with a longer side under
    :data:`SFM_MIN_SIDE`, enlarged for SfM), ``work/sparse/`` (every model, at the enlarged size),
    ``work/best/`` (binary, the model with most registered images, at the photos' size),
    ``work/dense/`` (``images/`` undistorted to pinhole, ``sparse/`` binary), ``work/colmap.log``
    (COLMAP's log; ``verbose=True`` prints it instead) and
    ``work/sfm.json`` (``inputs``: the photos' SHA-256 and the settings; ``cameras``: each camera's
    model, parameters, focal prior and whether it was held fixed). A rerun with the same inputs
    reuses the model; with other photos or settings it starts again.

    Args:
        photos: the folder. names: the photos to use (default :func:`list_photos`).
        camera_model: a name of :data:`CAMERA_MODELS`.
        intrinsics: see :func:`parse_intrinsics`. ``refine_intrinsics``: let bundle adjustment
            move the focal length (and a K file's principal point stays where it is); default:
            refined for ``auto`` / ``exif``, held fixed for a focal length or a K file. The lens
            distortion of the model is always estimated.
        progress: a bar over the steps. num_threads, seed: see below.

    Deterministic by default: ``seed`` seeds COLMAP's random generator (``pycolmap.set_random_seed``,
    RANSAC in matching and mapping) and the mapper (``IncrementalPipelineOptions.random_seed``), and
    ``num_threads=1`` runs feature extraction, matching and mapping (bundle adjustment) on one
    thread each, so the same photos give a byte-identical model. ``num_threads`` > 1 (or -1: every
    core) is faster on many photos but not reproducible between runs (threads finish in any order).

    Raises:
        FileNotFoundError: not a folder. ValueError: fewer than 2 photos, ``num_threads`` 0 or
        below -1, bad ``intrinsics``, or no image registered (the message says what was tried).

    Example:
        >>> sfm_cameras("no/such/folder", "work")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        FileNotFoundError: PHOTOS no/such/folder: not a folder
    """
    from tqdm.auto import tqdm

    photos, work = Path(photos), Path(work)
    names = list_photos(photos) if names is None else list(names)
    if num_threads == 0 or num_threads < -1:
        raise ValueError(f"num_threads must be >= 1 or -1 (every core), got {num_threads}")
    intr = parse_intrinsics(intrinsics)
    model = _lens_model(camera_model, intr)
    fixed = intr["kind"] in ("focal", "K") if refine_intrinsics is None else not refine_intrinsics
    record = _inputs_record(
        photos,
        names,
        camera_model=model,
        intrinsics=intr,
        fixed=fixed,
        seed=seed,
        sfm_min_side=SFM_MIN_SIDE,
    )
    dense = work / "dense"
    done = work / "sfm.json"
    if (
        (dense / "sparse" / "images.bin").is_file()
        and done.is_file()
        and json.loads(done.read_text()).get("inputs") == record
    ):
        return dense
    pycolmap = _pycolmap()
    groups = _camera_groups(
        photos, names, intr
    )  # may refuse (--intrinsics exif): before the old work goes
    _clear(work)
    work.mkdir(parents=True, exist_ok=True)
    log = work / "colmap.log"
    db = work / "database.db"
    pycolmap.set_random_seed(seed)
    factor = _sfm_factor(groups)
    steps = ["features", "matching", "mapping", "undistortion"]
    bar = tqdm(total=len(steps), desc="structure from motion", unit="step", disable=not progress)
    with bar:
        bar.set_postfix_str(steps[0])
        sfm_photos = _enlarged_photos(photos, names, work / "images", factor)
        with colmap_log(log, verbose=verbose):
            for g in groups:
                _extract(pycolmap, db, sfm_photos, g, model, intr, num_threads, factor)
        bar.update()
        bar.set_postfix_str(steps[1])
        with colmap_log(log, verbose=verbose):
            _match(pycolmap, db, len(names), num_threads)
        bar.update()
        bar.set_postfix_str(steps[2])
        with colmap_log(log, verbose=verbose):
            models = _map(
                pycolmap,
                db,
                sfm_photos,
                work / "sparse",
                fixed=fixed,
                num_threads=num_threads,
                seed=seed,
            )
        if not models:
            raise ValueError(
                f"PHOTOS {photos}: structure from motion registered no images of the {len(names)} photos "
                f"tried ({_shorten(names)}; {model} cameras){_database_summary(db, names)}; "
                f"too little overlap or texture? COLMAP's log: {log}"
            )
        best = max(models.values(), key=lambda r: r.num_reg_images())
        _shrink_model(best, factor)
        best_dir = work / "best"
        best_dir.mkdir(exist_ok=True)
        best.write(best_dir)
        bar.update()
        bar.set_postfix_str(steps[3])
        with colmap_log(log, verbose=verbose):
            _undistort(work, best_dir, photos)
        bar.update()
    report = {
        "tried": names,
        "registered": sorted(im.name for im in best.images.values() if im.has_pose),
        "cameras": _camera_report(best, groups, fixed),
        "log": str(log),
    }
    write_json({"inputs": record, "report": report}, done)
    return dense


def _sfm_factor(groups: list[dict[str, Any]]) -> int:
    """The whole factor by which SfM enlarges the photos: the smallest that brings the smallest
    camera's longer side to :data:`SFM_MIN_SIDE` (1: photos that large already)."""
    side = min(max(g["width"], g["height"]) for g in groups)
    return max(1, -(-SFM_MIN_SIDE // side))


def _enlarged_photos(photos: Path, names: list[str], out: Path, factor: int) -> Path:
    """``out`` with each photo enlarged ``factor`` times (bicubic, JPEG quality 100 without chroma
    subsampling, or PNG), under the same names; ``photos`` itself for ``factor`` 1."""
    from PIL import Image

    if factor == 1:
        return photos
    out.mkdir(parents=True, exist_ok=True)
    for n in names:
        with Image.open(photos / n) as im:
            big = im.convert("RGB").resize(
                (im.width * factor, im.height * factor), Image.Resampling.BICUBIC
            )
        kw = (
            {"quality": 100, "subsampling": 0}
            if Path(n).suffix.lower() in (".jpg", ".jpeg")
            else {}
        )
        (out / n).parent.mkdir(parents=True, exist_ok=True)
        big.save(out / n, **kw)
    return out


def _shrink_model(rec, factor: int) -> None:
    """Cameras and 2-D points of a model mapped on photos enlarged ``factor`` times, brought back to the
    photos' pixels (COLMAP's pixel corners scale exactly; the radial parameters are normalised, so only
    the focal length and the principal point change)."""
    if factor == 1:
        return
    for cam in rec.cameras.values():
        cam.rescale(cam.width // factor, cam.height // factor)
    for im in rec.images.values():
        for p in im.points2D:
            p.xy = p.xy / factor


def _shorten(names: list[str]) -> str:
    return (
        ", ".join(names)
        if len(names) <= 6
        else f"{', '.join(names[:3])}, ..., {', '.join(names[-2:])}"
    )


def _extract(
    pycolmap,
    db: Path,
    photos: Path,
    group: dict[str, Any],
    model: str,
    intr: dict[str, Any],
    num_threads: int,
    factor: int = 1,
) -> None:
    """SIFT features of one physical camera's photos (in ``photos``, enlarged ``factor`` times), as one
    COLMAP camera with its prior (small photos: a lower peak threshold, :data:`SMALL_PHOTO_SIDE`)."""
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = model
    f, K = group["focal_prior"], intr["K"]
    if (
        factor != 1
    ):  # COLMAP's pixel corners scale exactly: ours (centres) as (c + 0.5) factor - 0.5
        f = None if f is None else f * factor
        K = None if K is None else [[v * factor for v in K[0]], [v * factor for v in K[1]], K[2]]
        if K is not None:
            K[0][2], K[1][2] = K[0][2] + 0.5 * (factor - 1), K[1][2] + 0.5 * (factor - 1)
    reader.camera_params = _colmap_params(
        model, group["width"] * factor, group["height"] * factor, f, K
    )
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = num_threads
    if max(group["width"], group["height"]) <= SMALL_PHOTO_SIDE:
        extraction.sift.peak_threshold = SMALL_PHOTO_PEAK_THRESHOLD
    pycolmap.extract_features(
        db,
        photos,
        image_names=group["names"],
        camera_mode=pycolmap.CameraMode.SINGLE,
        reader_options=reader,
        extraction_options=extraction,
        device=pycolmap.Device.cpu,
    )


def _match(pycolmap, db: Path, num_photos: int, num_threads: int) -> None:
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = num_threads
    if num_photos <= EXHAUSTIVE_MAX:
        pycolmap.match_exhaustive(db, matching_options=matching, device=pycolmap.Device.cpu)
    else:
        pycolmap.match_sequential(db, matching_options=matching, device=pycolmap.Device.cpu)


def _map(
    pycolmap, db: Path, photos: Path, sparse: Path, *, fixed: bool, num_threads: int, seed: int
) -> dict:
    opts = pycolmap.IncrementalPipelineOptions()
    opts.random_seed = seed
    opts.num_threads = num_threads
    opts.mapper.init_min_tri_angle = 4.0  # photo sets with short baselines still initialise
    if (
        fixed
    ):  # the given focal length (and principal point) stays; the distortion is still estimated
        opts.ba_refine_focal_length = False
        opts.ba_refine_principal_point = False
        opts.mapper.abs_pose_refine_focal_length = False
    sparse.mkdir(parents=True)
    return pycolmap.incremental_mapping(db, photos, sparse, options=opts)


def _camera_report(rec, groups: list[dict[str, Any]], fixed: bool) -> list[dict[str, Any]]:
    """Per camera of the model: its lens model and parameters, the prior, held fixed or refined."""
    out = []
    by_image = {im.name: im.camera_id for im in rec.images.values()}
    for g in groups:
        ids = {by_image[n] for n in g["names"] if n in by_image}
        for cid in sorted(ids):
            cam = rec.cameras[cid]
            fx, fy = float(cam.focal_length_x), float(cam.focal_length_y)
            out.append(
                {
                    "camera_id": int(cid),
                    "model": cam.model_name,
                    "params": [float(v) for v in cam.params],
                    "params_info": cam.params_info,
                    "fx": fx,
                    "fy": fy,
                    "width": int(cam.width),
                    "height": int(cam.height),
                    "make": g["make"],
                    "model_name": g["model"],
                    "focal_prior": g["focal_prior"],
                    "focal_from": g["focal_from"],
                    "intrinsics": "held fixed" if fixed else "refined",
                    "photos": len(g["names"]),
                }
            )
    return out


def _undistort(work: Path, model: Path, photos: Path, names: list[str] | None = None) -> None:
    """``work/dense`` from ``model`` (written under a temporary name, renamed when complete)."""
    tmp = work / "dense.tmp"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.parent.mkdir(parents=True, exist_ok=True)
    _pycolmap().undistort_images(tmp, model, photos, image_names=names or [], num_threads=1)
    if (work / "dense").exists():
        shutil.rmtree(work / "dense")
    tmp.rename(work / "dense")


@dataclasses.dataclass(frozen=True)
class PhotoCameras:
    """The cameras of V photos, as :func:`photo_cameras` finds them.

    Attributes:
        names: photo names. paths: the images (undistorted) at the pixels of ``K``.
        K: ``(V, 3, 3)`` float64. cam_T_world: ``(V, 4, 4)`` float64.
        points: ``(P, 3)`` sparse points, visibility ``(V, P)`` bool (from a COLMAP model).
        depth_range: ``(V, 2)`` depth min, max; pair_scores ``(V, V)`` (from MVSNet files).
        report: what was found on the way (``skipped``: file -> why it was left out;
            ``rescaled``: notes on intrinsics brought to the photos' size; ``sfm``: the SfM record).

    Example:
        >>> c = PhotoCameras(["a.jpg", "b.jpg"], [Path("a.jpg"), Path("b.jpg")],
        ...                  torch.eye(3).expand(2, 3, 3), torch.eye(4).expand(2, 4, 4))
        >>> c.num_views, c.points is None
        (2, True)
    """

    names: list[str]
    paths: list[Path]
    K: torch.Tensor
    cam_T_world: torch.Tensor
    points: torch.Tensor | None = None
    visibility: torch.Tensor | None = None
    depth_range: torch.Tensor | None = None
    pair_scores: torch.Tensor | None = None
    report: dict[str, Any] = dataclasses.field(default_factory=dict)

    @property
    def num_views(self) -> int:
        """V."""
        return len(self.names)


def _colmap_cameras(
    model: Path, image_dir: Path, report: dict[str, Any] | None = None
) -> PhotoCameras:
    """Cameras and sparse points of an undistorted (pinhole) COLMAP model, text or binary; images
    missing from ``image_dir`` (left out of the undistortion) are left out."""
    pycolmap = _pycolmap()
    rec = pycolmap.Reconstruction(model)
    images = sorted(
        (im for im in rec.images.values() if im.has_pose and (image_dir / im.name).is_file()),
        key=lambda im: im.name,
    )
    _need_two(len(images), f"COLMAP model {model}", "registered image(s) with a readable photo")
    Ks, Ts = [], []
    for im in images:
        cam = im.camera
        if cam.model_name not in ("PINHOLE", "SIMPLE_PINHOLE"):
            raise ValueError(
                f"COLMAP model {model}: camera {cam.camera_id} is {cam.model_name}, not pinhole (undistort first)"
            )
        K = np.array(cam.calibration_matrix(), dtype=np.float64)
        K[:2, 2] -= 0.5  # COLMAP's top-left pixel centre is (0.5, 0.5); ours is (0, 0)
        Ks.append(K)
        Ts.append(
            np.vstack([np.asarray(im.cam_from_world().matrix(), dtype=np.float64), [0, 0, 0, 1]])
        )
    row = {im.image_id: i for i, im in enumerate(images)}
    pts, hits = [], []
    for col, (pid, p) in enumerate(rec.points3D.items()):
        pts.append(np.asarray(p.xyz, dtype=np.float64))
        hits += [(row[e.image_id], col) for e in p.track.elements if e.image_id in row]
    vis = torch.zeros(len(images), len(pts), dtype=torch.bool)
    if hits:
        rc = torch.tensor(hits)
        vis[rc[:, 0], rc[:, 1]] = True
    return PhotoCameras(
        [im.name for im in images],
        [image_dir / im.name for im in images],
        torch.tensor(np.stack(Ks)),
        torch.tensor(np.stack(Ts)),
        torch.tensor(np.array(pts).reshape(-1, 3)),
        vis,
        report=report or {},
    )


def _photo_size(path: Path) -> tuple[int, int]:
    from PIL import Image

    with Image.open(path) as im:
        return im.size


def _keep_readable(paths: list[Path]) -> dict[str, str]:
    """Name -> why, for the ``paths`` that are not usable photos."""
    return {str(p): why for p in paths if (why := check_photo(p)) is not None}


def _listed(skipped: dict[str, str]) -> str:
    """``path: why; ...`` of :func:`_keep_readable`'s result ("" for none)."""
    return "; ".join(f"{p}: {w}" for p, w in skipped.items())


def _need_two(
    count: int, where: str, what: str = "view(s) with a readable photo", skipped: str | None = None
) -> None:
    """Refuse a camera set of ``count < 2`` ``what``, the message naming ``where`` (the model or the
    ``--cameras`` folder) and, when given, the ``skipped`` photos."""
    if count < 2:
        tail = "" if skipped is None else f" (skipped: {skipped})"
        raise ValueError(f"{where}: {count} {what}; need at least 2{tail}")


def _matched_size(
    K: torch.Tensor, photo: Path, reference: Path | None, flag: str
) -> tuple[torch.Tensor, str | None]:
    """K for ``photo``'s size: rescaled (and a note saying so) when ``reference`` (the image the cam
    file was written for) has another size by one factor; a principal point outside the photo is refused."""
    w, h = _photo_size(photo)
    if reference is not None and reference.is_file() and reference.resolve() != photo.resolve():
        rw, rh = _photo_size(reference)
        if (rw, rh) != (w, h):
            sx, sy = w / rw, h / rh
            if abs(sx - sy) > 0.01 * max(sx, sy):
                raise ValueError(
                    f"{flag}: photo {photo} is {w}x{h} but the camera was made for {reference} at "
                    f"{rw}x{rh}, a different aspect ratio; give the photos the cameras were made for"
                )
            return (
                scale_intrinsics(K[None], sx, sy)[0],
                f"{photo.name}: {w}x{h}, the cameras' images are {rw}x{rh}: K rescaled by {sx:.4g} x {sy:.4g}",
            )
    cx, cy = float(K[0, 2]), float(K[1, 2])
    if not (0 <= cx < w and 0 <= cy < h):
        raise ValueError(
            f"{flag}: photo {photo} is {w}x{h} but its camera's principal point ({cx:.1f}, {cy:.1f}) "
            f"lies outside it; are the photos at the size the cameras were made for?"
        )
    off = max(abs(cx - (w - 1) / 2) / w, abs(cy - (h - 1) / 2) / h)
    off_turned = max(abs(cx - (h - 1) / 2) / h, abs(cy - (w - 1) / 2) / w)
    if w != h and off > ROTATED_OFF_CENTRE and off_turned < ROTATED_OFF_CENTRE / 2:
        raise ValueError(
            f"{flag}: photo {photo} is {w}x{h} but its camera's principal point ({cx:.1f}, {cy:.1f}) is "
            f"{off:.0%} off its centre and fits a {h}x{w} image; are the photos turned by 90 degrees "
            f"from the ones the cameras were made for? (turn them back)"
        )
    return K, None


def _mvsnet_cameras(root: Path, photos: Path) -> PhotoCameras:
    cams = read_mvsnet_cameras(root, dtype=torch.float64)
    found = {}
    for n in cams.names:
        cand = [
            d / f"{n}{s}"
            for d in (photos, root / "images")
            for s in PHOTO_SUFFIXES
            if (d / f"{n}{s}").is_file()
        ]
        if not cand:
            raise FileNotFoundError(
                f"--cameras {root}: no image for view {n} in {photos} or {root / 'images'}"
            )
        found[n] = cand[0]
    skipped = _keep_readable(list(found.values()))
    keep = [i for i, n in enumerate(cams.names) if str(found[n]) not in skipped]
    _need_two(len(keep), f"--cameras {root}", skipped=_listed(skipped))
    Ks, notes = [], []
    for i in keep:
        n = cams.names[i]
        refs = [
            root / "images" / f"{n}{s}"
            for s in PHOTO_SUFFIXES
            if (root / "images" / f"{n}{s}").is_file()
        ]
        K, note = _matched_size(cams.K[i], found[n], refs[0] if refs else None, f"--cameras {root}")
        Ks.append(K)
        notes += [note] if note else []
    rng = None
    if cams.disparity_range is not None:
        rng = disparity_to_depth(cams.disparity_range[keep].flip(-1))[0]  # (min, max) depth
    scores = cams.pair_scores[keep][:, keep] if cams.pair_scores is not None else None
    return PhotoCameras(
        [cams.names[i] for i in keep],
        [found[cams.names[i]] for i in keep],
        torch.stack(Ks),
        cams.cam_T_world[keep],
        depth_range=rng,
        pair_scores=scores,
        report={"skipped": skipped, "rescaled": notes},
    )


def _par_cameras(par: Path, photos: Path) -> PhotoCameras:
    """A Middlebury ``*_par.txt``: the photos by name from ``photos`` (else beside the file)."""
    cams = read_middlebury_par_cameras(par, dtype=torch.float64)
    paths = []
    for n in cams.names:
        cand = [d / n for d in (photos, par.parent) if (d / n).is_file()]
        if not cand:
            raise FileNotFoundError(f"--cameras {par}: no photo {n} in {photos} or {par.parent}")
        paths.append(cand[0])
    skipped = _keep_readable(paths)
    keep = [i for i, p in enumerate(paths) if str(p) not in skipped]
    _need_two(len(keep), f"--cameras {par}")
    for i in keep:
        _matched_size(cams.K[i], paths[i], None, f"--cameras {par}")
    return PhotoCameras(
        [cams.names[i] for i in keep],
        [paths[i] for i in keep],
        cams.K[keep],
        cams.cam_T_world[keep],
        report={"skipped": skipped, "rescaled": []},
    )


def _checked_colmap_model(model: Path, photos: Path) -> tuple[list[str], dict[str, str]]:
    """The registered image names of a stored COLMAP model whose photos are readable and at the
    size of their camera, and the skipped ones (name -> why); a malformed model file is named."""
    check_colmap_model(model)
    pycolmap = _pycolmap()
    try:
        rec = pycolmap.Reconstruction(model)
    except Exception as exc:  # noqa: BLE001 - COLMAP's own reader; re-raised naming the folder
        raise ValueError(
            f"--cameras {model}: COLMAP cannot read this model ({type(exc).__name__}: {exc})"
        ) from None
    good, skipped = [], {}
    for im in sorted(rec.images.values(), key=lambda im: im.name):
        if not im.has_pose:
            continue
        path = photos / im.name
        why = "missing" if not path.is_file() else check_photo(path)
        if why is not None:
            skipped[str(path)] = why
            continue
        w, h = _photo_size(path)
        cam = im.camera
        if (w, h) != (cam.width, cam.height):
            raise ValueError(
                f"--cameras {model}: photo {path} is {w}x{h} but its camera {cam.camera_id} in the model "
                f"is {cam.width}x{cam.height}; give the photos the model was made from"
            )
        good.append(im.name)
    what = f"registered image(s) with a readable photo in {photos}"
    _need_two(len(good), f"--cameras {model}", what, skipped=_listed(skipped) or "none")
    return good, skipped


def photo_cameras(
    photos: PathLike,
    work: PathLike,
    *,
    cameras: PathLike | None = None,
    names: list[str] | None = None,
    progress: bool = True,
    verbose: bool = False,
    num_threads: int = 1,
    seed: int = 0,
    **sfm: Any,
) -> PhotoCameras:
    """The cameras of the photos in ``photos``: by :func:`sfm_cameras` in ``work`` (``cameras=None``;
    ``names``, ``num_threads``, ``seed`` and ``**sfm`` are its), from a COLMAP model folder
    (checked, then undistorted into ``work/dense``), from an MVSNet folder (``cams/``) or from a
    Middlebury ``*_par.txt`` (the file or its folder). Photos that are not readable are left out
    (``report["skipped"]``); photos at another size than their cameras are refused (COLMAP) or
    their K is rescaled (``report["rescaled"]``, MVSNet cam files beside their ``images/``).

    Example:
        >>> import tempfile
        >>> from mvsgeom.io import write_mvsnet
        >>> from mvsgeom.synthetic import synthetic_scene
        >>> d = Path(tempfile.mkdtemp())
        >>> write_mvsnet(d / "s", synthetic_scene(1, views=3, height=16, width=16, natural_textures=0))
        >>> c = photo_cameras(d / "s" / "images", d / "work", cameras=d / "s")
        >>> c.num_views, c.K.shape, bool((c.depth_range[:, 1] > c.depth_range[:, 0]).all())
        (3, torch.Size([3, 3, 3]), True)
    """
    photos, work = Path(photos), Path(work)
    if cameras is None:
        dense = sfm_cameras(
            photos,
            work,
            names=names,
            progress=progress,
            verbose=verbose,
            num_threads=num_threads,
            seed=seed,
            **sfm,
        )
        record = json.loads((work / "sfm.json").read_text())
        return _colmap_cameras(
            dense / "sparse",
            dense / "images",
            {"sfm": record["report"], "skipped": {}, "rescaled": []},
        )
    cam_path = Path(cameras)
    if (cam_path / "cams").is_dir():
        return _mvsnet_cameras(cam_path, photos)
    par = find_middlebury_par(cam_path)
    if par is not None:
        return _par_cameras(par, photos)
    if not cam_path.is_dir():
        raise FileNotFoundError(
            f"--cameras {cam_path}: not a folder (a COLMAP model or an MVSNet scene) or a "
            f"Middlebury *_par.txt"
        )
    _pycolmap()
    good, skipped = _checked_colmap_model(cam_path, photos)
    record = {
        "model": str(cam_path.resolve()),
        "photos": {n: file_digest(photos / n) for n in good},
        "model_files": {p.name: file_digest(p) for p in sorted(cam_path.iterdir()) if p.is_file()},
    }
    stamp = work / "model.json"
    if not (
        (work / "dense" / "sparse" / "images.bin").is_file()
        and stamp.is_file()
        and json.loads(stamp.read_text()) == record
    ):
        with colmap_log(work / "colmap.log", verbose=verbose):
            _undistort(work, cam_path, photos, good)
        write_json(record, stamp)
    return _colmap_cameras(
        work / "dense" / "sparse", work / "dense" / "images", {"skipped": skipped, "rescaled": []}
    )


def _pairs(scores: torch.Tensor | None, V: int) -> dict[int, list[tuple[int, float]]]:
    """Up to 10 sources per view by score (or, without scores, the nearest ids)."""
    pairs = {}
    for i in range(V):
        if scores is not None and bool((scores[i] > 0).any()):
            order = [
                j
                for j in torch.argsort(scores[i], descending=True).tolist()
                if j != i and scores[i, j] > 0
            ]
            pairs[i] = [(j, float(scores[i, j])) for j in order[:10]]
        else:
            pairs[i] = [(j, 1.0) for j in sorted(range(V), key=lambda j: abs(j - i)) if j != i][:10]
    return pairs


def write_photo_scene(
    cams: PhotoCameras,
    scene: PathLike,
    *,
    max_size: int = 640,
    num_planes: int = RECONSTRUCT_PLANES,
    depth_range: tuple[float, float] | None = None,
) -> None:
    """``scene/`` in MVSNet layout at the processing size (longest side at most ``max_size``).

    Sources per view by MVSNet's view-selection score (``mvsgeom.view_selection_scores``), depth
    ranges from the sparse points (``mvsgeom.depth_ranges_from_points``; views that see none get
    the range of all others), else the cameras' own, else ``depth_range`` (min, max for every
    view). ``names.json`` maps the view ids to the photo names; ``pair.txt`` is written last
    (= complete), and a scene that has one is kept (the caller removes a stale scene).

    Raises:
        ValueError: no depth range (no sparse points in front of the cameras, no depth line).

    Example:
        >>> import tempfile
        >>> from PIL import Image
        >>> d = Path(tempfile.mkdtemp())
        >>> photos = [d / f"photo{i}.png" for i in range(3)]
        >>> for p in photos:
        ...     Image.new("RGB", (24, 16)).save(p)
        >>> poses = torch.eye(4, dtype=torch.float64).repeat(3, 1, 1)
        >>> poses[:, 0, 3] = torch.tensor([0.0, -0.1, -0.2])  # a row of cameras, 0.1 apart
        >>> K = torch.tensor([[20.0, 0, 11.5], [0, 20.0, 7.5], [0, 0, 1]], dtype=torch.float64).expand(3, 3, 3)
        >>> ranges = torch.tensor([[1.0, 5.0]], dtype=torch.float64).expand(3, 2)
        >>> write_photo_scene(PhotoCameras([p.name for p in photos], photos, K, poses, depth_range=ranges), d / "out",
        ...                   max_size=12)
        >>> read_mvsnet_cameras(d / "out").names, Image.open(d / "out" / "images" / "00000002.png").size
        (('00000000', '00000001', '00000002'), (12, 8))
        >>> json.loads((d / "out" / "names.json").read_text())["00000002"]  # the view's name in the input
        'photo2.png'
    """
    from PIL import Image

    scene = Path(scene)
    if (scene / "pair.txt").is_file():
        return
    V = len(cams.names)
    ids = [f"{i:08d}" for i in range(V)]
    ranges = cams.depth_range
    if cams.points is not None and cams.points.shape[0]:
        ranges = depth_ranges_from_points(cams.points, cams.visibility, cams.cam_T_world)
        scores = view_selection_scores(cams.points, cams.visibility, cams.cam_T_world)
    else:
        scores = cams.pair_scores
    if ranges is None and depth_range is not None:
        ranges = torch.tensor([list(depth_range)], dtype=torch.float64).expand(V, 2)
    if ranges is not None:
        ok = (ranges[:, 1] > ranges[:, 0]) & (ranges[:, 0] > 0)
        if bool(ok.any()) and not bool(
            ok.all()
        ):  # views that see no sparse point: the range of all others
            union = torch.stack([ranges[ok, 0].min(), ranges[ok, 1].max()])
            ranges = torch.where(ok[:, None], ranges, union)
    if ranges is None or not bool((ranges[:, 1] > ranges[:, 0]).all() and (ranges[:, 0] > 0).all()):
        raise ValueError(
            "no depth range: the cameras carry no sparse points seen in front of them and no depth "
            "line (give MVSNet cam files with a depth range, or --depth-range MIN,MAX)"
        )
    (scene / "images").mkdir(parents=True, exist_ok=True)
    (scene / "cams").mkdir(exist_ok=True)
    for i, (vid, path) in enumerate(zip(ids, cams.paths)):
        im = Image.open(path).convert("RGB")
        W, H = im.size
        s = min(1.0, max_size / max(W, H))
        K = cams.K[i : i + 1]
        if s < 1:
            w, h = max(1, round(W * s)), max(1, round(H * s))
            im = im.resize((w, h), Image.Resampling.LANCZOS)
            K = scale_intrinsics(K, w / W, h / H)
        im.save(scene / "images" / f"{vid}.png")
        write_mvsnet_cam(
            scene / "cams" / f"{vid}_cam.txt",
            K[0],
            cams.cam_T_world[i],
            depth_min=float(ranges[i, 0]),
            depth_max=float(ranges[i, 1]),
            num_planes=num_planes,
            form="interval",
        )
    write_json(dict(zip(ids, cams.names)), scene / "names.json")
    write_pair(scene / "pair.txt", _pairs(scores, V))
