"""Shared helpers of the readers: the named error, token parsing, image files, lazy extras."""

from __future__ import annotations

import importlib
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..core.disparity import usable

__all__ = [
    "SceneFormatError",
    "MissingExtraError",
    "require_extra",
    "read_image",
    "write_png",
    "read_depth_maps",
    "read_images",
    "require_file",
    "require_dir",
    "read_text_lines",
    "read_pose_lines",
    "load_npy",
    "parse_numbers",
    "check_matrix",
    "check_pose",
    "IMAGE_SUFFIXES",
    "find_image",
    "PathLike",
]

PathLike = str | os.PathLike
IMAGE_SUFFIXES = (
    ".png",
    ".jpg",
    ".jpeg",
    ".JPG",
    ".JPEG",
    ".PNG",
    ".bmp",
    ".tif",
    ".tiff",
    ".webp",
)


class SceneFormatError(ValueError):
    """A scene file is missing or malformed. The message names the file and the problem.

    Attributes:
        path: the offending file (or folder).
        reason: what was wrong with it.
    """

    def __init__(self, path: PathLike, reason: str) -> None:
        self.path = str(path)
        self.reason = reason
        super().__init__(f"{self.path}: {reason}")


class MissingExtraError(ImportError):
    """An optional dependency of a reader is not installed."""


def require_extra(module: str, what: str) -> Any:
    """Import ``module`` or fail naming the ``data`` extra that provides it."""
    try:
        return importlib.import_module(module)
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise MissingExtraError(
            f"{what} needs the optional package {module.split('.')[0]!r}: "
            f"pip install mvsgeom-atvsnet[data]"
        ) from exc


def require_file(path: PathLike, what: str = "file") -> Path:
    """``path`` as a Path, or a SceneFormatError saying it is missing."""
    p = Path(path)
    if not p.is_file():
        raise SceneFormatError(p, f"missing {what}" if not p.exists() else f"{what} is not a file")
    return p


def require_dir(path: PathLike, what: str = "folder") -> Path:
    """``path`` as a Path, or a SceneFormatError saying the folder is missing."""
    p = Path(path)
    if not p.is_dir():
        raise SceneFormatError(p, f"missing {what}")
    return p


def read_text_lines(path: PathLike, what: str = "file") -> list[str]:
    """All lines of a text file (stripped of trailing whitespace)."""
    p = require_file(path, what)
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise SceneFormatError(
            p, f"{what} is not UTF-8 text ({exc.reason} at byte {exc.start})"
        ) from None
    return [line.rstrip() for line in text.splitlines()]


def parse_numbers(
    tokens: Sequence[str],
    path: PathLike,
    where: str,
    *,
    count: int | None = None,
    allowed: Sequence[int] | None = None,
) -> list[float]:
    """Parse tokens as floats; check their count; name the file and place on error."""
    n = len(tokens)
    if count is not None and n != count:
        raise SceneFormatError(path, f"{where}: expected {count} numbers, got {n}")
    if allowed is not None and n not in allowed:
        raise SceneFormatError(
            path, f"{where}: expected {' or '.join(map(str, allowed))} numbers, got {n}"
        )
    out = []
    for tok in tokens:
        try:
            out.append(float(tok))
        except ValueError:
            raise SceneFormatError(path, f"{where}: {tok!r} is not a number") from None
    return out


def check_matrix(m: np.ndarray, path: PathLike, what: str) -> np.ndarray:
    """Reject non-finite matrices, naming the file."""
    if not np.all(np.isfinite(m)):
        raise SceneFormatError(path, f"non-finite {what} matrix")
    return m


def check_pose(T: np.ndarray, path: PathLike, what: str = "extrinsic") -> np.ndarray:
    """A world-to-camera 4x4: finite, last row (0, 0, 0, 1), rotation block orthonormal."""
    check_matrix(T, path, what)
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=1e-6):
        raise SceneFormatError(path, f"{what}: last row is {T[3].tolist()}, not (0, 0, 0, 1)")
    R = T[:3, :3]
    err = np.abs(R @ R.T - np.eye(3)).max()
    if not err < 1e-3 or np.linalg.det(R) <= 0:
        raise SceneFormatError(
            path, f"{what}: rotation block is not a rotation (|R R^T - I| = {err:.3g})"
        )
    return T


def check_intrinsics(K: np.ndarray, path: PathLike, what: str = "intrinsic") -> np.ndarray:
    """A pinhole K: finite, positive focal lengths, last row (0, 0, 1)."""
    check_matrix(K, path, what)
    if K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0.0, 0.0, 1.0], atol=1e-9):
        raise SceneFormatError(path, f"{what}: not a pinhole matrix {K.tolist()}")
    return K


def read_pose_lines(
    path: PathLike, count: int, *, numbers: int, views: str = "images", kind: str | None = None
) -> np.ndarray:
    """``(count, 4, 4)`` float64 poses from a text file of one matrix per non-blank line, row-major:
    12 numbers (a 3x4 ``[R | t]``) or 16 (a 4x4), each checked by :func:`check_pose` (``kind``,
    e.g. ``"camera-to-world"``, is named in its errors); ``views`` names what the poses are of."""
    lines = [ln for ln in read_text_lines(path, "poses file") if ln.strip()]
    if len(lines) != count:
        raise SceneFormatError(path, f"{len(lines)} poses for {count} {views}")
    poses = []
    for i, ln in enumerate(lines):
        where = f"pose line {i + 1}"
        T = np.eye(4)
        T[: numbers // 4] = np.array(parse_numbers(ln.split(), path, where, count=numbers)).reshape(
            -1, 4
        )
        poses.append(check_pose(T, path, where if kind is None else f"{where} ({kind})"))
    return np.stack(poses)


def load_npy(path: Path, what: str) -> np.ndarray:
    """A ``.npy`` array (no pickles), or a SceneFormatError naming ``what`` is missing or broken."""
    if not path.is_file():
        raise SceneFormatError(path, f"missing {what}")
    try:
        return np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise SceneFormatError(path, f"unreadable or truncated .npy {what} ({exc})") from None


def read_intrinsics_file(path: PathLike) -> np.ndarray:
    """A text file of one 3x3 pinhole K in pixels (3 rows of 3 numbers), checked; float64."""
    rows = [ln.split() for ln in read_text_lines(path, "intrinsics file") if ln.strip()]
    if len(rows) != 3:
        raise SceneFormatError(path, f"expected 3 rows of K, got {len(rows)}")
    return check_intrinsics(
        np.array([parse_numbers(r, path, f"row {i + 1}", count=3) for i, r in enumerate(rows)]),
        path,
    )


def read_image(path: PathLike, *, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """An image file as ``(3, H, W)`` in [0, 1] (grey is repeated; alpha dropped; 16 bit kept)."""
    p = require_file(path, "image")
    return _decode(p, p, "unreadable or truncated image", dtype)


def decode_image_bytes(
    data: bytes, path: PathLike, *, dtype: torch.dtype = torch.float32
) -> torch.Tensor:
    """An encoded image (png / jpeg / webp bytes) as ``(3, H, W)`` in [0, 1]."""
    import io

    return _decode(io.BytesIO(data), path, "undecodable image bytes", dtype)


def _decode(source, path: PathLike, problem: str, dtype: torch.dtype) -> torch.Tensor:
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(source) as img:
            img.load()
            arr = _pil_to_array(img)
    except (
        Image.DecompressionBombError
    ) as exc:  # declared size above PIL's limit: refused before decoding
        raise SceneFormatError(path, f"image too large to decode safely ({exc})") from None
    except (UnidentifiedImageError, OSError, SyntaxError) as exc:
        raise SceneFormatError(path, f"{problem} ({exc})") from None
    return torch.from_numpy(arr).to(dtype)


def _pil_to_array(img: Any) -> np.ndarray:
    if img.mode in ("I;16", "I;16B", "I;16L", "I"):
        a = np.asarray(img, dtype=np.float64) / 65535.0
        a = np.repeat(a[None], 3, axis=0)
    elif img.mode == "F":
        a = np.repeat(np.asarray(img, dtype=np.float64)[None], 3, axis=0)
    else:
        a = np.asarray(img.convert("RGB"), dtype=np.float64) / 255.0
        a = np.ascontiguousarray(a.transpose(2, 0, 1))
    return a


def write_png(path: PathLike, image: torch.Tensor) -> None:
    """Write ``(3, H, W)`` in [0, 1] as an 8-bit PNG (values rounded to the nearest 1/255)."""
    from PIL import Image

    a = image.detach().to("cpu", torch.float64).clamp(0, 1).mul(255).round().to(torch.uint8)
    Image.fromarray(a.permute(1, 2, 0).numpy()).save(Path(path))


def find_image(folder: Path, stem: str, what: str = "image") -> Path:
    """The image file ``folder/stem.<any image suffix>``."""
    for suffix in IMAGE_SUFFIXES:
        p = folder / f"{stem}{suffix}"
        if p.is_file():
            return p
    raise SceneFormatError(folder / f"{stem}.*", f"missing {what}")


def as_tensor(a: np.ndarray | float, dtype: torch.dtype) -> torch.Tensor:
    """A numpy array as a tensor of ``dtype`` (a copy)."""
    return torch.as_tensor(np.asarray(a, dtype=np.float64)).to(dtype)


def resolve_views(
    names: Sequence[str], views: Sequence[int | str] | None, where: PathLike
) -> list[int]:
    """Indices of ``views`` (names or indices; default all) among ``names``."""
    if views is None:
        return list(range(len(names)))
    out = []
    for v in views:
        if isinstance(v, str):
            if v not in names:
                shown = ", ".join(list(names)[:6]) + (", ..." if len(names) > 6 else "")
                raise SceneFormatError(where, f"no view named {v!r} (views: {shown})")
            out.append(list(names).index(v))
        else:
            if not 0 <= int(v) < len(names):
                raise SceneFormatError(where, f"view index {v} out of range for {len(names)} views")
            out.append(int(v))
    if not out:
        raise SceneFormatError(where, "no views selected")
    return out


def read_images(folder: Path, names: Sequence[str], *, dtype: torch.dtype) -> torch.Tensor:
    """``(V, 3, H, W)``: the images ``folder/<name>.<any image suffix>`` (:func:`find_image`),
    stacked (:func:`stack_images`)."""
    return stack_images([read_image(find_image(folder, n), dtype=dtype) for n in names], folder)


def stack_images(images: Sequence[torch.Tensor], where: PathLike) -> torch.Tensor:
    """Stack ``(3, H, W)`` images, failing with the folder's name when sizes differ."""
    shapes = sorted({tuple(im.shape[-2:]) for im in images})
    if len(shapes) > 1:
        raise SceneFormatError(where, f"images of different sizes {shapes}")
    return torch.stack(list(images))


def clean_depth(d: torch.Tensor) -> torch.Tensor:
    """Non-finite and non-positive depth -> 0 (unknown)."""
    return torch.where(usable(d), d, torch.zeros_like(d))


def read_depth_maps(
    folder: Path,
    names: Sequence[str],
    suffix: str,
    read: Any,
    size: tuple[int, int],
    *,
    dtype: torch.dtype,
    resample: str = "error",
) -> torch.Tensor:
    """``(V, 1, H, W)`` depth maps ``folder/<name><suffix>`` read by ``read(path) -> (H, W)``
    array; 0 where a file is missing (unknown), cleaned by :func:`clean_depth`. A map of another
    size than its image is resampled ``nearest-exact`` when ``resample="nearest"``, else an error."""
    H, W = size
    maps = []
    for name in names:
        f = folder / f"{name}{suffix}"
        if not f.exists():
            maps.append(torch.zeros(1, H, W, dtype=dtype))
            continue
        d = read(f)
        if d.ndim != 2:
            raise SceneFormatError(f, f"depth map must have 1 channel, got shape {d.shape}")
        dt = clean_depth(torch.from_numpy(d).to(dtype))[None]
        if dt.shape[-2:] != (H, W):
            if resample != "nearest":
                raise SceneFormatError(
                    f,
                    f"depth map is {tuple(dt.shape[-2:])} but its image is {(H, W)} "
                    "(pass depth_resample='nearest' to resample it)",
                )
            dt = torch.nn.functional.interpolate(dt[None], size=(H, W), mode="nearest-exact")[0]
        maps.append(dt)
    return torch.stack(maps)
