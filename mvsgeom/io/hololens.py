"""RGB-D sequences in the HoloLens / DeepVideoMVS layout (``shared/data/hololens-000``).

Per folder: ``images/NNNNN.jpg`` (or ``.png``) RGB frames, ``depth/NNNNN.png`` 16-bit depth in
millimetres (z along the optical axis, 0 = no measurement), ``K.txt`` one 3x3 K in pixels
shared by all frames (images already undistorted, integer pixel centres), ``poses.txt`` one
line of 16 numbers per frame in name order: the 4x4 **camera-to-world** matrix, row-major,
metres. Readers return world-to-camera extrinsics (``mvsgeom.Scene``'s convention).

A sequence has many near-duplicate frames, so the readers score sources by baseline and
overlap from the poses and the depth (:func:`mvsgeom.view_selection_scores_from_depth`), not
by index, and give each frame a plane range from its own depth: depth quantiles 1 % / 99 %
times 0.75 / 1.25 (MVSNet's sparse-point rule, here over the sensor's pixels). ``frames`` takes
a contiguous part of the sequence, ``"A:B"`` (positions in name order, as a Python slice), so
that train, dev and test frames never serve as each other's sources.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from ..core.scene import Scene
from ..core.viewselect import view_selection_scores_from_depth
from ._common import PathLike, SceneFormatError, as_tensor, clean_depth, read_image
from ._common import read_intrinsics_file, read_pose_lines, resolve_views, stack_images
from .cameras import SceneCameras

__all__ = ["is_hololens", "read_hololens", "read_hololens_cameras", "parse_frames", "DEPTH_SCALE"]

DEPTH_SCALE = 1000.0  # depth PNG units per metre (millimetres)
_QUANTILES, _MARGINS = (0.01, 0.99), (0.75, 1.25)


def is_hololens(path: Path) -> bool:
    """A folder with ``K.txt``, ``poses.txt``, ``images/`` and ``depth/``."""
    return (
        path.is_dir()
        and all((path / f).is_file() for f in ("K.txt", "poses.txt"))
        and (path / "images").is_dir()
    )


def parse_frames(frames: str | slice | None, count: int, where: PathLike) -> slice:
    """``"A:B"`` (either end may be empty; negative counts from the end) -> a slice of ``count`` frames.

    Example:
        >>> parse_frames("0:260", 373, "x"), parse_frames(":-57", 373, "x").indices(373)
        (slice(0, 260, None), (0, 316, 1))
    """
    if frames is None:
        return slice(None)
    if isinstance(frames, slice):
        s = frames
    else:
        m = re.fullmatch(r"\s*(-?\d*)\s*:\s*(-?\d*)\s*", str(frames))
        if m is None:
            raise SceneFormatError(
                where, f"frames must be 'A:B' (a slice of the frame list), got {frames!r}"
            )
        s = slice(*(int(g) if g else None for g in m.groups()))
    n = len(range(*s.indices(count)))
    if s.step not in (None, 1) or n < 1:
        raise SceneFormatError(
            where,
            f"frames {frames!r} selects {n} of the {count} frames (need a contiguous, "
            "non-empty range)",
        )
    return s


def _frame_names(root: Path) -> list[str]:
    folder = root / "images"
    names = sorted(
        f.stem for f in folder.iterdir() if re.fullmatch(r"\d+\.(jpg|jpeg|png)", f.name, re.I)
    )
    if not names:
        raise SceneFormatError(folder, "no NNNNN.jpg frames")
    return names


def _image_path(root: Path, name: str) -> Path:
    for suffix in (".jpg", ".jpeg", ".png", ".JPG", ".PNG"):
        if (f := root / "images" / f"{name}{suffix}").is_file():
            return f
    raise SceneFormatError(root / "images", f"missing frame {name}")


def _read_depth(root: Path, name: str, size: tuple[int, int], dtype: torch.dtype) -> torch.Tensor:
    """``(1, H, W)`` metres, 0 where the sensor has none or the file is missing."""
    f = root / "depth" / f"{name}.png"
    if not f.is_file():
        return torch.zeros(1, *size, dtype=dtype)
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(f) as im:
            a = np.asarray(im)
    except (OSError, UnidentifiedImageError, ValueError) as exc:
        raise SceneFormatError(f, f"unreadable depth PNG ({exc})") from None
    if a.ndim != 2 or a.dtype.kind not in "ui":
        raise SceneFormatError(
            f, f"depth must be a 1-channel 16-bit PNG in millimetres, got {a.dtype} {a.shape}"
        )
    if a.shape != tuple(size):
        raise SceneFormatError(f, f"depth map is {a.shape} but its frame is {tuple(size)}")
    return clean_depth(torch.from_numpy(a.astype(np.float64) / DEPTH_SCALE).to(dtype))[None]


def _depth_range(depth: torch.Tensor) -> torch.Tensor:
    """``(V, 2)`` disparity ``(d_min, d_max)`` per frame from its valid depth (module docstring); 0 if none."""
    out = depth.new_zeros(depth.shape[0], 2)
    for v in range(depth.shape[0]):
        z = depth[v][depth[v] > 0].double()
        if z.numel():
            lo, hi = (m * torch.quantile(z, q) for m, q in zip(_MARGINS, _QUANTILES))
            out[v] = torch.stack([1 / hi, 1 / lo]).to(depth.dtype)
    return out


def _calibration(
    root: Path, frames: str | slice | None
) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Names, K ``(3, 3)`` and world-to-camera ``(V, 4, 4)`` of the ``frames`` part (float64)."""
    if not is_hololens(root):
        raise SceneFormatError(
            root, "not a HoloLens-style sequence (needs K.txt, poses.txt, images/, depth/)"
        )
    names = _frame_names(root)
    K = read_intrinsics_file(root / "K.txt")
    world_T_cam = read_pose_lines(
        root / "poses.txt", len(names), numbers=16, views="frames", kind="camera-to-world"
    )
    part = parse_frames(frames, len(names), root)
    return names[part], K, np.linalg.inv(world_T_cam)[part]


def read_hololens_cameras(
    path: PathLike,
    *,
    frames: str | slice | None = None,
    stride: int = 16,
    dtype: torch.dtype = torch.float32,
) -> SceneCameras:
    """Cameras of the frames ``frames`` of a sequence, with depth-based pair scores and plane ranges.

    ``stride`` is the grid step of the points that score the sources (reads every depth map once).
    """
    root = Path(path)
    names, K, cam_T_world = _calibration(root, frames)
    size = tuple(read_image(_image_path(root, names[0])).shape[-2:])
    depth = torch.stack([_read_depth(root, n, size, torch.float64) for n in names])
    Kt = as_tensor(np.repeat(K[None], len(names), axis=0), torch.float64)
    Tt = as_tensor(cam_T_world, torch.float64)
    scores = view_selection_scores_from_depth(depth, Kt, Tt, stride=stride)
    return SceneCameras(
        tuple(names), Kt.to(dtype), Tt.to(dtype), _depth_range(depth).to(dtype), scores.to(dtype)
    )


def read_hololens(
    path: PathLike,
    *,
    views: Sequence[int | str] | None = None,
    frames: str | slice | None = None,
    load_depth: bool = True,
    dtype: torch.dtype = torch.float32,
) -> Scene:
    """Read frames of a HoloLens-style RGB-D sequence.

    Args:
        path: the sequence folder.
        views: frame names (``"00003"``) or indices into the ``frames`` part, default all of it.
        frames: ``"A:B"``, the part of the sequence (module docstring), default all.
        load_depth: read ``depth/NNNNN.png`` (metres in the scene).
        dtype: floating dtype.

    Example:
        >>> from pathlib import Path
        >>> p = Path(__file__).parents[3].parent / "shared/data/hololens-000"
        >>> s = read_hololens(p, views=["00003", "00009"]) if p.is_dir() else None
        >>> s is None or (tuple(s.images.shape), s.names) == ((2, 3, 360, 540), ("00003", "00009"))
        True
    """
    root = Path(path)
    names, K, cam_T_world = _calibration(root, frames)
    idx = resolve_views(names, views, root)
    images = stack_images([read_image(_image_path(root, names[i]), dtype=dtype) for i in idx], root)
    size = tuple(images.shape[-2:])
    depth = torch.stack([_read_depth(root, names[i], size, torch.float64) for i in idx])
    Kt = as_tensor(np.repeat(K[None], len(idx), axis=0), torch.float64)
    Tt = as_tensor(cam_T_world[idx], torch.float64)
    scores = view_selection_scores_from_depth(
        depth, Kt, Tt
    )  # among the views read (cheap for a sample)
    return Scene(
        images,
        Kt.to(dtype),
        Tt.to(dtype),
        depth=depth.to(dtype) if load_depth else None,
        disparity_range=_depth_range(depth).to(dtype),
        names=tuple(names[i] for i in idx),
        pair_scores=scores.to(dtype),
        source=str(root),
    )
