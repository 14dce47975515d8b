"""COLMAP text models (``cameras.txt``, ``images.txt``, ``points3D.txt``), e.g. ETH3D's
``dslr_calibration_undistorted``.

* ``cameras.txt``: ``CAMERA_ID MODEL WIDTH HEIGHT PARAMS...``. Pinhole models (SIMPLE_PINHOLE,
  PINHOLE) are read as they are; models with distortion are accepted only when every distortion
  coefficient is 0 (undistort first, e.g. ``colmap image_undistorter``), unless
  ``ignore_distortion=True``.
* ``images.txt``: two lines per image, ``IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME`` (world to
  camera, Hamilton quaternion) and the 2-D points ``X Y POINT3D_ID ...`` (may be empty).
* ``points3D.txt``: ``POINT3D_ID X Y Z R G B ERROR (IMAGE_ID POINT2D_IDX)...``.

Pixel centres: COLMAP puts the centre of the top-left pixel at (0.5, 0.5); this project puts it
at (0, 0), so the reader subtracts ``pixel_center = 0.5`` from ``cx`` and ``cy``.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from kornia.geometry.conversions import quaternion_to_rotation_matrix

from ..core.scene import Scene
from ._common import PathLike, SceneFormatError, as_tensor, check_matrix, parse_numbers, read_image
from ._common import read_text_lines, resolve_views, stack_images
from .cameras import SceneCameras

__all__ = [
    "read_colmap_cameras",
    "read_colmap",
    "find_colmap_model",
    "is_colmap",
    "quaternion_to_rotation",
    "check_colmap_model",
]

# model -> (number of params, index of fx, fy, cx, cy (fy None = same as fx), first distortion index)
_MODELS = {
    "SIMPLE_PINHOLE": (3, 0, None, 1, 2, 3),
    "PINHOLE": (4, 0, 1, 2, 3, 4),
    "SIMPLE_RADIAL": (4, 0, None, 1, 2, 3),
    "RADIAL": (5, 0, None, 1, 2, 3),
    "OPENCV": (8, 0, 1, 2, 3, 4),
    "FULL_OPENCV": (12, 0, 1, 2, 3, 4),
    "SIMPLE_RADIAL_FISHEYE": (4, 0, None, 1, 2, 3),
    "RADIAL_FISHEYE": (5, 0, None, 1, 2, 3),
    "OPENCV_FISHEYE": (8, 0, 1, 2, 3, 4),
    "THIN_PRISM_FISHEYE": (12, 0, 1, 2, 3, 4),
}
_FISHEYE = {"SIMPLE_RADIAL_FISHEYE", "RADIAL_FISHEYE", "OPENCV_FISHEYE", "THIN_PRISM_FISHEYE"}
# COLMAP's binary model ids -> number of params (colmap/sensor/models.h)
_MODEL_PARAMS = {0: 3, 1: 4, 2: 4, 3: 5, 4: 8, 5: 8, 6: 12, 7: 5, 8: 4, 9: 5, 10: 12, 11: 16}


def quaternion_to_rotation(qw: float, qx: float, qy: float, qz: float) -> np.ndarray:
    """Rotation matrix of a Hamilton quaternion ``(w, x, y, z)``, as COLMAP stores it (normalised
    first; Kornia's conversion)."""
    q = torch.tensor([qw, qx, qy, qz], dtype=torch.float64)
    return quaternion_to_rotation_matrix(q / q.norm()).numpy()


def find_colmap_model(path: Path) -> Path:
    """The folder holding ``cameras.txt`` and ``images.txt``: ``path`` itself or a usual subfolder."""
    for cand in (
        path,
        path / "sparse",
        path / "sparse" / "0",
        path / "dslr_calibration_undistorted",
    ):
        if (cand / "cameras.txt").is_file() and (cand / "images.txt").is_file():
            return cand
    raise SceneFormatError(
        path / "cameras.txt", "missing COLMAP text model (cameras.txt and images.txt)"
    )


def is_colmap(path: Path) -> bool:
    try:
        find_colmap_model(path)
    except SceneFormatError:
        return False
    return True


def _content(path: Path, what: str) -> list[tuple[int, str]]:
    return [
        (i + 1, ln)
        for i, ln in enumerate(read_text_lines(path, what))
        if not ln.lstrip().startswith("#")
    ]


def _layout_error(path: Path, no: int, layout: str, tok: list[str]) -> SceneFormatError:
    """The error of a record line whose tokens do not fit its ``layout``."""
    return SceneFormatError(path, f"line {no}: expected '{layout}', got {len(tok)} tokens")


def _finite_numbers(
    tokens: list[str], path: Path, no: int, field: str, what: str, *, count: int
) -> list[float]:
    """The ``count`` numbers of a record's ``field`` on line ``no``, all finite (else an error
    saying the line has a non-finite ``what``)."""
    v = parse_numbers(tokens, path, f"line {no} ({field})", count=count)
    if not all(math.isfinite(x) for x in v):
        raise SceneFormatError(path, f"line {no}: non-finite {what}")
    return v


def _read_cameras_txt(
    path: Path, ignore_distortion: bool, pixel_center: float
) -> dict[int, tuple[np.ndarray, int, int]]:
    cams = {}
    for no, ln in _content(path, "cameras.txt"):
        tok = ln.split()
        if not tok:
            continue
        if len(tok) < 5:
            raise _layout_error(path, no, "CAMERA_ID MODEL WIDTH HEIGHT PARAMS...", tok)
        model = tok[1]
        if model not in _MODELS:
            raise SceneFormatError(path, f"line {no}: unknown camera model {model!r}")
        n, ifx, ify, icx, icy, idist = _MODELS[model]
        try:
            cid, w, h = int(tok[0]), int(tok[2]), int(tok[3])
        except ValueError:
            raise SceneFormatError(
                path, f"line {no}: CAMERA_ID, WIDTH and HEIGHT must be integers"
            ) from None
        params = _finite_numbers(tok[4:], path, no, f"{model} params", "camera parameter", count=n)
        if model in _FISHEYE and not ignore_distortion:
            raise SceneFormatError(
                path, f"line {no}: fisheye model {model} is not a pinhole camera (undistort first)"
            )
        if any(v != 0 for v in params[idist:]) and not ignore_distortion:
            raise SceneFormatError(
                path,
                f"line {no}: camera {cid} ({model}) has non-zero distortion "
                f"{params[idist:]}; undistort the images first or pass ignore_distortion=True",
            )
        fx = params[ifx]
        fy = params[ify] if ify is not None else fx
        K = np.array(
            [
                [fx, 0.0, params[icx] - pixel_center],
                [0.0, fy, params[icy] - pixel_center],
                [0.0, 0.0, 1.0],
            ]
        )
        if fx <= 0 or fy <= 0 or w <= 0 or h <= 0:
            raise SceneFormatError(path, f"line {no}: non-positive focal length or size")
        cams[cid] = (K, w, h)
    if not cams:
        raise SceneFormatError(path, "no cameras")
    return cams


def _read_images_txt(path: Path) -> list[tuple[int, str, np.ndarray, int, list[int]]]:
    lines = _content(path, "images.txt")
    # blank lines are skipped only where a record line is expected (a POINTS2D line may be empty)
    out = []
    i = 0
    while i < len(lines):
        no, ln = lines[i]
        tok = ln.split()
        if not tok:
            i += 1
            continue
        if len(tok) < 10:
            raise _layout_error(path, no, "IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME", tok)
        v = _finite_numbers(tok[1:8], path, no, "pose", "pose", count=7)
        if math.sqrt(sum(x * x for x in v[:4])) < 1e-12:
            raise SceneFormatError(path, f"line {no}: zero quaternion")
        try:
            iid, cid = int(tok[0]), int(tok[8])
        except ValueError:
            raise SceneFormatError(
                path, f"line {no}: IMAGE_ID and CAMERA_ID must be integers"
            ) from None
        T = np.eye(4)
        T[:3, :3] = quaternion_to_rotation(*v[:4])
        T[:3, 3] = v[4:7]
        check_matrix(T, path, f"line {no} pose")
        pts_no, pts = lines[i + 1] if i + 1 < len(lines) else (no + 1, "")
        ptok = pts.split()
        if len(ptok) % 3:
            raise SceneFormatError(
                path,
                f"line {pts_no}: POINTS2D needs triples 'X Y POINT3D_ID', got {len(ptok)} tokens",
            )
        try:
            ids = [int(t) for t in ptok[2::3]]
        except ValueError:
            raise SceneFormatError(path, f"line {pts_no}: POINT3D_ID must be integers") from None
        out.append((iid, " ".join(tok[9:]), T, cid, ids))
        i += 2
    if not out:
        raise SceneFormatError(path, "no images")
    return out


def _read_points_txt(path: Path) -> tuple[np.ndarray, list[set[int]]]:
    xyz, tracks = [], []
    for no, ln in _content(path, "points3D.txt"):
        tok = ln.split()
        if not tok:
            continue
        if len(tok) < 8 or (len(tok) - 8) % 2:
            layout = "POINT3D_ID X Y Z R G B ERROR (IMAGE_ID POINT2D_IDX)..."
            raise _layout_error(path, no, layout, tok)
        p = _finite_numbers(tok[1:4], path, no, "XYZ", "point", count=3)
        try:
            tracks.append({int(t) for t in tok[8::2]})
        except ValueError:
            raise SceneFormatError(
                path, f"line {no}: IMAGE_ID in the track must be integers"
            ) from None
        xyz.append(p)
    return np.array(xyz, dtype=np.float64).reshape(-1, 3), tracks


def _model(path: PathLike, ignore_distortion: bool, pixel_center: float):
    model = find_colmap_model(Path(path))
    cams = _read_cameras_txt(model / "cameras.txt", ignore_distortion, pixel_center)
    images = sorted(_read_images_txt(model / "images.txt"), key=lambda r: r[1])
    for iid, name, _, cid, _ in images:
        if cid not in cams:
            raise SceneFormatError(
                model / "images.txt", f"image {iid} ({name}) uses camera {cid}, not in cameras.txt"
            )
    names = [r[1] for r in images]
    if len(set(names)) != len(names):
        raise SceneFormatError(model / "images.txt", "duplicate image names")
    return model, cams, images


def read_colmap_cameras(
    path: PathLike,
    *,
    ignore_distortion: bool = False,
    pixel_center: float = 0.5,
    dtype: torch.dtype = torch.float32,
) -> SceneCameras:
    """Cameras of a COLMAP text model, sorted by image name; K in pixels of the model's cameras."""
    _, cams, images = _model(path, ignore_distortion, pixel_center)
    K = np.stack([cams[r[3]][0] for r in images])
    T = np.stack([r[2] for r in images])
    return SceneCameras(
        tuple(r[1] for r in images), as_tensor(K, dtype), as_tensor(T, dtype), None, None
    )


def _image_root(model: Path, image_dir: PathLike | None, first: str) -> Path:
    if image_dir is not None:
        return Path(image_dir)
    for cand in (
        model / "images",
        model.parent / "images",
        model.parent.parent / "images",
        model.parent,
    ):
        if (cand / first).is_file():
            return cand
    raise SceneFormatError(
        model.parent / "images" / first, "missing image (pass image_dir= to say where images are)"
    )


def read_colmap(
    path: PathLike,
    *,
    views: Sequence[int | str] | None = None,
    image_dir: PathLike | None = None,
    load_points: bool = True,
    ignore_distortion: bool = False,
    pixel_center: float = 0.5,
    dtype: torch.dtype = torch.float32,
) -> Scene:
    """Read a COLMAP text model and its images.

    Args:
        path: the model folder, or a scene folder with ``sparse/``, ``sparse/0/`` or
            ``dslr_calibration_undistorted/`` (ETH3D).
        views: image names (as in ``images.txt``) or indices in name order; default all.
        image_dir: folder the NAMEs are relative to (default: ``images/`` next to the model or
            one or two levels up).
        load_points: read ``points3D.txt`` into ``points`` / ``point_visibility`` (for the
            sparse plane protocol).
        ignore_distortion: read distorted models as pinhole (wrong near the borders).
        pixel_center: COLMAP's pixel-centre offset subtracted from cx, cy (0.5).
        dtype: floating dtype.

    Returns:
        Scene without depth (COLMAP models carry none), with sparse points when present.

    Example:
        >>> import os, tempfile
        >>> from PIL import Image
        >>> d = tempfile.mkdtemp(); os.makedirs(os.path.join(d, "images"))
        >>> Image.new("RGB", (40, 30)).save(os.path.join(d, "images", "a.png"))
        >>> _ = open(os.path.join(d, "cameras.txt"), "w").write("1 PINHOLE 40 30 50 50 20 15\\n")
        >>> _ = open(os.path.join(d, "images.txt"), "w").write("1 1 0 0 0 0 0 0 1 a.png\\n\\n")
        >>> read_colmap(d).K[0].tolist()
        [[50.0, 0.0, 19.5], [0.0, 50.0, 14.5], [0.0, 0.0, 1.0]]
    """
    model, cams, images = _model(path, ignore_distortion, pixel_center)
    names = [r[1] for r in images]
    idx = resolve_views(names, views, model / "images.txt")
    root = _image_root(model, image_dir, names[idx[0]])
    imgs = []
    for i in idx:
        iid, name, T, cid, _ = images[i]
        im = read_image(root / name, dtype=dtype)
        K, w, h = cams[cid]
        if tuple(im.shape[-2:]) != (h, w):
            raise SceneFormatError(
                root / name,
                f"image is {im.shape[-1]}x{im.shape[-2]} but camera {cid} "
                f"in cameras.txt is {w}x{h}",
            )
        imgs.append(im)
    images_t = stack_images(imgs, root)
    K = as_tensor(np.stack([cams[images[i][3]][0] for i in idx]), dtype)
    T = as_tensor(np.stack([images[i][2] for i in idx]), dtype)
    points = vis = None
    if load_points and (model / "points3D.txt").is_file():
        xyz, tracks = _read_points_txt(model / "points3D.txt")
        points = as_tensor(xyz, dtype)
        row_of = {images[i][0]: row for row, i in enumerate(idx)}
        hits = [(row_of[iid], col) for col, tr in enumerate(tracks) for iid in tr if iid in row_of]
        vis = torch.zeros(len(idx), len(tracks), dtype=torch.bool)
        if hits:
            rc = torch.tensor(hits, dtype=torch.long)
            vis[rc[:, 0], rc[:, 1]] = True
    return Scene(
        images_t,
        K,
        T,
        names=tuple(names[i] for i in idx),
        points=points,
        point_visibility=vis,
        source=str(model),
    )


class _Bytes:
    """A cursor over a binary model file that names the file and the record when it runs out."""

    def __init__(self, path: Path) -> None:
        self.path, self.data, self.at = path, path.read_bytes(), 0

    def take(self, fmt: str, what: str) -> tuple:
        size = struct.calcsize(fmt)
        if self.at + size > len(self.data):
            raise SceneFormatError(
                self.path,
                f"truncated: {what} needs bytes {self.at}..{self.at + size} of a "
                f"{len(self.data)}-byte file",
            )
        values = struct.unpack_from(fmt, self.data, self.at)
        self.at += size
        return values

    def name(self, what: str) -> str:
        end = self.data.find(b"\0", self.at)
        if end < 0:
            raise SceneFormatError(self.path, f"truncated: {what} has no end")
        text, self.at = self.data[self.at : end].decode("utf-8", "replace"), end + 1
        return text

    def done(self) -> None:
        if self.at != len(self.data):
            raise SceneFormatError(
                self.path, f"{len(self.data) - self.at} unexpected bytes after the last record"
            )


def _walk_cameras_bin(path: Path) -> set[int]:
    f = _Bytes(path)
    (n,) = f.take("<Q", "the camera count")
    ids = set()
    for i in range(n):
        cid, model, _, _ = f.take("<iiQQ", f"camera {i + 1} of {n}")
        if model not in _MODEL_PARAMS:
            raise SceneFormatError(path, f"camera {i + 1} of {n}: unknown camera model id {model}")
        f.take(f"<{_MODEL_PARAMS[model]}d", f"camera {i + 1} of {n}'s parameters")
        ids.add(cid)
    f.done()
    return ids


def _walk_images_bin(path: Path, cameras: set[int]) -> int:
    f = _Bytes(path)
    (n,) = f.take("<Q", "the image count")
    for i in range(n):
        what = f"image {i + 1} of {n}"
        values = f.take("<I7dI", what)
        name = f.name(what + "'s name")
        if values[-1] not in cameras:
            raise SceneFormatError(
                path, f"{what} ({name}) uses camera {values[-1]}, which cameras.bin lacks"
            )
        (m,) = f.take("<Q", what + "'s 2-D point count")
        f.take(f"<{24 * m}x", f"{what}'s {m} 2-D points")
    f.done()
    return n


def _walk_points_bin(path: Path) -> None:
    f = _Bytes(path)
    (n,) = f.take("<Q", "the point count")
    for i in range(n):
        *_, length = f.take("<Q3d3BdQ", f"point {i + 1} of {n}")
        f.take(f"<{8 * length}x", f"point {i + 1} of {n}'s track")
    f.done()


def check_colmap_model(path: PathLike) -> None:
    """Check a stored COLMAP model folder before COLMAP reads it (its own reader aborts or raises
    ``IndexError`` on a cut file): binary files are walked record by record, text files parsed.

    Raises:
        SceneFormatError: naming the file and the record that is missing, truncated or malformed.

    Example:
        >>> import tempfile
        >>> d = Path(tempfile.mkdtemp())
        >>> _ = (d / "cameras.bin").write_bytes(struct.pack("<QiiQQ", 1, 1, 1, 40, 30) + bytes(10))
        >>> _ = (d / "images.bin").write_bytes(struct.pack("<Q", 0))
        >>> check_colmap_model(d)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        mvsgeom.io._common.SceneFormatError: .../cameras.bin: truncated: camera 1 of 1's parameters needs bytes ...
    """
    path = Path(path)
    if (path / "cameras.bin").is_file() or (path / "images.bin").is_file():
        for name in ("cameras.bin", "images.bin"):
            if not (path / name).is_file():
                raise SceneFormatError(path / name, "missing file of a binary COLMAP model")
        if not _walk_images_bin(path / "images.bin", _walk_cameras_bin(path / "cameras.bin")):
            raise SceneFormatError(path / "images.bin", "no images")
        if (path / "points3D.bin").is_file():
            _walk_points_bin(path / "points3D.bin")
        return
    model, cams, images = _model(path, True, 0.5)
    if (model / "points3D.txt").is_file():
        _read_points_txt(model / "points3D.txt")
