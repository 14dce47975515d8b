"""Cameras from plain photos (structure from motion with pycolmap) or from a stored model, and
the ``scene/`` folder in MVSNet layout that ``atvsnet reconstruct`` builds from them.

* :func:`sfm_cameras`: pycolmap (the optional extra ``sfm``): SIFT features (one shared
  camera, PINHOLE, focal from the default prior), exhaustive matching for up to
  ``EXHAUSTIVE_MAX`` photos, sequential matching (neighbours in name order) above, incremental
  mapping (the model with most registered images), undistortion to pinhole.
* :func:`photo_cameras`: those cameras, or an existing COLMAP model (text or binary,
  undistorted by pycolmap), or an MVSNet folder (``cams/``; its ``pair.txt`` and depth lines
  are used when present), as :class:`PhotoCameras`.
* :func:`write_photo_scene`: ``images/``, ``cams/``, ``pair.txt`` and ``names.json`` at the
  processing size; sources by MVSNet's view-selection score, depth ranges from the sparse points.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import torch

from ..camera import scale_intrinsics
from ..disparity import depth_to_disparity
from ..viewselect import depth_ranges_from_points, view_selection_scores
from ._common import MissingExtraError, PathLike
from .mvsnet import read_mvsnet_cameras, write_mvsnet_cam, write_pair

__all__ = ["EXHAUSTIVE_MAX", "PHOTO_SUFFIXES", "PhotoCameras", "list_photos", "sfm_cameras", "photo_cameras",
           "write_photo_scene"]

EXHAUSTIVE_MAX = 60  # photos up to which every pair is matched
PHOTO_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp")


def _pycolmap():
    try:
        import pycolmap
    except ImportError as exc:
        raise MissingExtraError("structure from motion needs the optional package 'pycolmap': "
                                "pip install mvsgeom-atvsnet[sfm] (or pass --cameras)") from exc
    return pycolmap


def list_photos(folder: PathLike) -> list[str]:
    """The sorted names of the photos (``PHOTO_SUFFIXES``) in ``folder``; at least 2.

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
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"PHOTOS {folder}: not a folder")
    names = sorted(p.name for p in folder.iterdir() if p.suffix.lower() in PHOTO_SUFFIXES)
    if len(names) < 2:
        raise ValueError(f"PHOTOS {folder}: found {len(names)} photo(s) ({'/'.join(PHOTO_SUFFIXES)}); need at least 2")
    return names


def sfm_cameras(photos: PathLike, work: PathLike, *, progress: bool = True, num_threads: int = 1,
                seed: int = 0) -> Path:
    """Structure from motion on a folder of photos; returns the undistorted model folder.

    Writes ``work/database.db``, ``work/sparse/`` (every model), ``work/best/`` (binary, the
    model with most registered images) and ``work/dense/`` (``images/`` undistorted to pinhole,
    ``sparse/`` binary). Skips what exists. ``progress=False`` keeps COLMAP's INFO log quiet.

    Deterministic by default: ``seed`` seeds COLMAP's random generator (``pycolmap.set_random_seed``,
    RANSAC in matching and mapping) and the mapper (``IncrementalPipelineOptions.random_seed``), and
    ``num_threads=1`` runs feature extraction, matching and mapping (bundle adjustment) on one
    thread each, so the same photos give a byte-identical model. ``num_threads`` > 1 (or -1: every
    core) is faster on many photos but not reproducible between runs (threads finish in any order).

    Raises:
        FileNotFoundError: not a folder. ValueError: fewer than 2 photos, ``num_threads`` 0 or
        below -1, or no image registered.

    Example:
        >>> sfm_cameras("no/such/folder", "work")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        FileNotFoundError: PHOTOS no/such/folder: not a folder
    """
    photos, work = Path(photos), Path(work)
    names = list_photos(photos)
    if num_threads == 0 or num_threads < -1:
        raise ValueError(f"num_threads must be >= 1 or -1 (every core), got {num_threads}")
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
    pycolmap.set_random_seed(seed)
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "PINHOLE"
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = num_threads
    pycolmap.extract_features(db, photos, image_names=names, camera_mode=pycolmap.CameraMode.SINGLE,
                              reader_options=reader, extraction_options=extraction, device=pycolmap.Device.cpu)
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = num_threads
    if len(names) <= EXHAUSTIVE_MAX:
        pycolmap.match_exhaustive(db, matching_options=matching, device=pycolmap.Device.cpu)
    else:
        pycolmap.match_sequential(db, matching_options=matching, device=pycolmap.Device.cpu)
    opts = pycolmap.IncrementalPipelineOptions()
    opts.random_seed = seed
    opts.num_threads = num_threads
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
    _undistort(work, best_dir, photos)
    return dense


def _undistort(work: Path, model: Path, photos: Path) -> None:
    """``work/dense`` from ``model`` (written under a temporary name, renamed when complete)."""
    tmp = work / "dense.tmp"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.parent.mkdir(parents=True, exist_ok=True)
    _pycolmap().undistort_images(tmp, model, photos)
    tmp.rename(work / "dense")


@dataclasses.dataclass(frozen=True)
class PhotoCameras:
    """The cameras of V photos, as :func:`photo_cameras` finds them.

    Attributes:
        names: photo names. paths: the images (undistorted) at the pixels of ``K``.
        K: ``(V, 3, 3)`` float64. cam_T_world: ``(V, 4, 4)`` float64.
        points: ``(P, 3)`` sparse points, visibility ``(V, P)`` bool (from a COLMAP model).
        depth_range: ``(V, 2)`` depth min, max; pair_scores ``(V, V)`` (from MVSNet files).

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

    @property
    def num_views(self) -> int:
        """V."""
        return len(self.names)


def _colmap_cameras(model: Path, image_dir: Path) -> PhotoCameras:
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
    return PhotoCameras([im.name for im in images], [image_dir / im.name for im in images],
                        torch.tensor(np.stack(Ks)), torch.tensor(np.stack(Ts)),
                        torch.tensor(np.array(pts).reshape(-1, 3)), vis)


def _mvsnet_cameras(root: Path, photos: Path) -> PhotoCameras:
    cams = read_mvsnet_cameras(root, dtype=torch.float64)
    paths = []
    for n in cams.names:
        found = [d / f"{n}{s}" for d in (photos, root / "images") for s in PHOTO_SUFFIXES if (d / f"{n}{s}").is_file()]
        if not found:
            raise FileNotFoundError(f"--cameras {root}: no image for view {n} in {photos} or {root / 'images'}")
        paths.append(found[0])
    rng = None
    if cams.disparity_range is not None:
        rng = depth_to_disparity(cams.disparity_range.flip(-1))[0]  # (max, min) disparity -> (min, max) depth
    return PhotoCameras(list(cams.names), paths, cams.K, cams.cam_T_world, depth_range=rng, pair_scores=cams.pair_scores)


def photo_cameras(photos: PathLike, work: PathLike, *, cameras: PathLike | None = None,
                  progress: bool = True, num_threads: int = 1, seed: int = 0) -> PhotoCameras:
    """The cameras of the photos in ``photos``: by :func:`sfm_cameras` in ``work`` (``cameras=None``;
    ``num_threads`` and ``seed`` are its), from a COLMAP model folder (undistorted into
    ``work/dense``) or from an MVSNet folder (``cams/``).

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
        dense = sfm_cameras(photos, work, progress=progress, num_threads=num_threads, seed=seed)
        return _colmap_cameras(dense / "sparse", dense / "images")
    cam_path = Path(cameras)
    if (cam_path / "cams").is_dir():
        return _mvsnet_cameras(cam_path, photos)
    if not cam_path.is_dir():
        raise FileNotFoundError(f"--cameras {cam_path}: not a folder (a COLMAP model or an MVSNet scene)")
    _pycolmap()
    if not (work / "dense" / "sparse" / "images.bin").is_file():
        _undistort(work, cam_path, photos)
    return _colmap_cameras(work / "dense" / "sparse", work / "dense" / "images")


def _pairs(scores: torch.Tensor | None, V: int) -> dict[int, list[tuple[int, float]]]:
    """Up to 10 sources per view by score (or, without scores, the nearest ids)."""
    pairs = {}
    for i in range(V):
        if scores is not None and bool((scores[i] > 0).any()):
            order = [j for j in torch.argsort(scores[i], descending=True).tolist() if j != i and scores[i, j] > 0]
            pairs[i] = [(j, float(scores[i, j])) for j in order[:10]]
        else:
            pairs[i] = [(j, 1.0) for j in sorted(range(V), key=lambda j: abs(j - i)) if j != i][:10]
    return pairs


def write_photo_scene(cams: PhotoCameras, scene: PathLike, *, max_size: int = 640, num_planes: int = 96) -> None:
    """``scene/`` in MVSNet layout at the processing size (longest side at most ``max_size``).

    Sources per view by MVSNet's view-selection score (``mvsgeom.view_selection_scores``), depth
    ranges from the sparse points (``mvsgeom.depth_ranges_from_points``; views that see none get
    the range of all others), else the cameras' own. ``names.json`` maps the view ids to the
    photo names; ``pair.txt`` is written last (= complete), and a scene that has one is kept.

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
    depth_range = cams.depth_range
    if cams.points is not None and cams.points.shape[0]:
        depth_range = depth_ranges_from_points(cams.points, cams.visibility, cams.cam_T_world)
        scores = view_selection_scores(cams.points, cams.visibility, cams.cam_T_world)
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
        s = min(1.0, max_size / max(W, H))
        K = cams.K[i:i + 1]
        if s < 1:
            w, h = max(1, round(W * s)), max(1, round(H * s))
            im = im.resize((w, h), Image.Resampling.LANCZOS)
            K = scale_intrinsics(K, w / W, h / H)
        im.save(scene / "images" / f"{vid}.png")
        write_mvsnet_cam(scene / "cams" / f"{vid}_cam.txt", K[0], cams.cam_T_world[i],
                         depth_min=float(depth_range[i, 0]), depth_max=float(depth_range[i, 1]),
                         num_planes=num_planes, form="interval")
    (scene / "names.json").write_text(json.dumps(dict(zip(ids, cams.names)), indent=1) + "\n")
    write_pair(scene / "pair.txt", _pairs(scores, V))
