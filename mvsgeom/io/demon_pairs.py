"""DeMoN pairs in the layout of DPSNet's converted test data (``shared/data/demon-pairs``).

Per folder: ``0000.jpg, 0001.jpg, ...`` (view 0000 the reference), ``0000.npy, ...`` float32
``(H, W)`` metric depth (z; 0 or non-finite = none), ``cam.txt`` one 3x3 K in pixels shared by all
views, ``poses.txt`` one line of 12 numbers per view: the 3x4 world-to-camera ``[R | t]``,
row-major.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from ..core.scene import Scene
from ._common import (
    PathLike,
    SceneFormatError,
    as_tensor,
    check_pose,
    clean_depth,
    find_image,
    read_intrinsics_file,
)
from ._common import parse_numbers, read_image, read_text_lines, resolve_views, stack_images
from .cameras import SceneCameras

__all__ = ["read_demon_pairs_cameras", "read_demon_pairs", "is_demon_pairs"]


def is_demon_pairs(path: Path) -> bool:
    """A folder with ``cam.txt`` and ``poses.txt``."""
    return path.is_dir() and (path / "cam.txt").is_file() and (path / "poses.txt").is_file()


def _names(root: Path) -> list[str]:
    names = sorted(
        {f.stem for f in root.iterdir() if re.fullmatch(r"\d+\.(jpg|jpeg|png)", f.name, re.I)}
    )
    if not names:
        raise SceneFormatError(root, "no NNNN.jpg images")
    return names


def read_demon_pairs_cameras(path: PathLike, *, dtype: torch.dtype = torch.float32) -> SceneCameras:
    """Cameras of a demon-pairs folder."""
    root = Path(path)
    names = _names(root)
    K = read_intrinsics_file(root / "cam.txt")
    pf = root / "poses.txt"
    lines = [ln for ln in read_text_lines(pf, "poses file") if ln.strip()]
    if len(lines) != len(names):
        raise SceneFormatError(pf, f"{len(lines)} poses for {len(names)} images")
    poses = []
    for i, ln in enumerate(lines):
        v = parse_numbers(ln.split(), pf, f"pose line {i + 1}", count=12)
        T = np.eye(4)
        T[:3] = np.array(v).reshape(3, 4)
        poses.append(check_pose(T, pf, f"pose line {i + 1}"))
    Kt = as_tensor(np.repeat(K[None], len(names), axis=0), dtype)
    return SceneCameras(tuple(names), Kt, as_tensor(np.stack(poses), dtype), None, None)


def read_demon_pairs(
    path: PathLike,
    *,
    views: Sequence[int | str] | None = None,
    load_depth: bool = True,
    dtype: torch.dtype = torch.float32,
) -> Scene:
    """Read a demon-pairs folder.

    Args:
        path: the pair folder.
        views: names (``"0000"``) or indices, default all.
        load_depth: read ``NNNN.npy`` where present.
        dtype: floating dtype.

    Example:
        >>> from pathlib import Path
        >>> p = Path(__file__).parents[3].parent / "shared/data/demon-pairs/mvs_test_00000"
        >>> s = read_demon_pairs(p) if p.is_dir() else None
        >>> s is None or tuple(s.images.shape) == (2, 3, 480, 640)
        True
    """
    root = Path(path)
    if not root.is_dir():
        raise SceneFormatError(root, "missing demon-pairs folder")
    cams = read_demon_pairs_cameras(root, dtype=dtype)
    idx = resolve_views(cams.names, views, root)
    images = [read_image(find_image(root, cams.names[i]), dtype=dtype) for i in idx]
    images = stack_images(images, root)
    H, W = images.shape[-2:]
    depth = None
    if load_depth:
        maps = []
        for i in idx:
            f = root / f"{cams.names[i]}.npy"
            if not f.exists():
                maps.append(torch.zeros(1, H, W, dtype=dtype))
                continue
            try:
                d = np.load(f, allow_pickle=False)
            except (ValueError, OSError, EOFError) as exc:
                raise SceneFormatError(f, f"unreadable or truncated depth .npy ({exc})") from None
            if d.shape != (H, W) or not np.issubdtype(d.dtype, np.floating):
                raise SceneFormatError(
                    f, f"depth must be floating ({H}, {W}) like its image, got {d.dtype} {d.shape}"
                )
            dt = torch.from_numpy(d.astype(np.float64)).to(dtype)
            maps.append(clean_depth(dt)[None])
        depth = torch.stack(maps)
    sel = torch.tensor(idx)
    return Scene(
        images,
        cams.K[sel],
        cams.cam_T_world[sel],
        depth=depth,
        names=tuple(cams.names[i] for i in idx),
        source=str(root),
    )
