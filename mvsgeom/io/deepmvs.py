"""DeepMVS folders (what the A-TVSNet release trains from).

A dataset root holds ``num_images.json`` (a list: image count per sequence) and sequences
``0000/, 0001/, ...``; a sequence holds ``images/NNNN.png``, ``depths/NNNN.exr`` (one float
channel, z depth, 0 = invalid), ``poses/NNNN.json`` with ``f_x f_y c_x c_y`` (pixels, integer
pixel centres) and a 4x4 world-to-camera ``extrinsic``, and optionally ``neighbors/NNNN.json``
(a list of neighbour view indices, best first, or an object with a ``"neighbors"`` list).
EXR files are read through the OpenEXR package (``pip install mvsgeom-atvsnet[data]``).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from ..core.scene import Scene
from ._common import PathLike, SceneFormatError, as_tensor, check_intrinsics, check_pose
from ._common import read_depth_maps, require_dir, require_extra, require_file, resolve_views
from .cameras import SceneCameras, read_scene_views

__all__ = [
    "read_exr",
    "write_exr",
    "read_deepmvs_cameras",
    "read_deepmvs",
    "list_deepmvs_sequences",
    "is_deepmvs",
]

_DEPTH_CHANNELS = ("Z", "Y", "R", "depth", "D", "V")


def read_exr(path: PathLike) -> np.ndarray:
    """A single-channel EXR as float32 ``(H, W)`` (channel Z, Y, R, depth, D or V, or the only one).

    Raises:
        SceneFormatError: missing, unreadable, or no single depth channel.
        MissingExtraError: OpenEXR is not installed.
    """
    p = require_file(path, "EXR file")
    OpenEXR = require_extra("OpenEXR", "reading EXR depth maps")
    try:
        with OpenEXR.File(str(p)) as f:
            channels = {name: np.asarray(ch.pixels) for name, ch in f.channels().items()}
    except Exception as exc:  # the binding raises RuntimeError / OSError for broken files
        raise SceneFormatError(p, f"unreadable or truncated EXR ({exc})") from None
    for name in _DEPTH_CHANNELS:
        if name in channels:
            arr = channels[name]
            break
    else:
        if len(channels) != 1:
            raise SceneFormatError(
                p, f"no depth channel among {sorted(channels)} (expected one of {_DEPTH_CHANNELS})"
            )
        arr = next(iter(channels.values()))
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[..., 0]
    if arr.ndim != 2:
        raise SceneFormatError(p, f"depth channel has shape {arr.shape}, expected (H, W)")
    return arr.astype(np.float32)


def write_exr(path: PathLike, depth: np.ndarray, *, channel: str = "Z") -> None:
    """Write float32 ``(H, W)`` as a one-channel EXR (for tests and conversions)."""
    OpenEXR = require_extra("OpenEXR", "writing EXR depth maps")
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, {channel: np.ascontiguousarray(depth, dtype=np.float32)}) as f:
        f.write(str(path))


def is_deepmvs(path: Path) -> bool:
    """A sequence folder with ``images/`` and ``poses/*.json``."""
    return path.is_dir() and (path / "images").is_dir() and any((path / "poses").glob("*.json"))


def list_deepmvs_sequences(root: PathLike) -> list[Path]:
    """The sequence folders of a DeepMVS dataset root (``num_images.json`` + ``NNNN/``)."""
    r = Path(root)
    f = require_file(r / "num_images.json", "num_images.json")
    counts = _load_json(f)
    if not isinstance(counts, list) or not all(isinstance(c, int) for c in counts):
        raise SceneFormatError(f, "expected a JSON list of per-sequence image counts")
    return [r / f"{i:04d}" for i in range(len(counts))]


def _load_json(path: Path) -> object:
    try:
        return json.loads(require_file(path, "JSON file").read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise SceneFormatError(
            path, f"invalid or truncated JSON ({exc.msg} at line {exc.lineno})"
        ) from None
    except UnicodeDecodeError:
        raise SceneFormatError(path, "JSON file is not UTF-8 text") from None


def _pose(path: Path) -> tuple[np.ndarray, np.ndarray]:
    info = _load_json(path)
    if not isinstance(info, dict):
        raise SceneFormatError(path, "expected a JSON object with f_x, f_y, c_x, c_y, extrinsic")
    missing = [k for k in ("f_x", "f_y", "c_x", "c_y", "extrinsic") if k not in info]
    if missing:
        raise SceneFormatError(path, f"missing key(s) {missing}")
    try:
        fx, fy, cx, cy = (float(info[k]) for k in ("f_x", "f_y", "c_x", "c_y"))
        T = np.array(info["extrinsic"], dtype=np.float64)
    except (TypeError, ValueError):
        raise SceneFormatError(
            path, "f_x, f_y, c_x, c_y must be numbers and extrinsic a 4x4 list"
        ) from None
    if T.shape == (3, 4):
        T = np.vstack([T, [0.0, 0.0, 0.0, 1.0]])
    if T.shape != (4, 4):
        raise SceneFormatError(path, f"extrinsic must be 4x4, got shape {T.shape}")
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    return check_intrinsics(K, path), check_pose(T, path)


def _names(root: Path) -> list[str]:
    names = sorted(f.stem for f in (root / "poses").glob("*.json"))
    if not names:
        raise SceneFormatError(root / "poses", "no pose .json files")
    return names


def read_deepmvs_cameras(path: PathLike, *, dtype: torch.dtype = torch.float32) -> SceneCameras:
    """Cameras of a DeepMVS sequence; neighbour lists become ``pair_scores`` (rank scores)."""
    root = Path(path)
    if not (root / "poses").is_dir():
        raise SceneFormatError(root / "poses", "missing poses/ folder")
    names = _names(root)
    Ks, Ts = zip(*(_pose(root / "poses" / f"{n}.json") for n in names))
    scores = None
    nb = root / "neighbors"
    if nb.is_dir():
        V = len(names)
        scores = torch.zeros(V, V, dtype=dtype)
        for i, n in enumerate(names):
            f = nb / f"{n}.json"
            if not f.exists():
                continue
            lst = _load_json(f)
            if isinstance(lst, dict):
                lst = lst.get("neighbors")
            if not isinstance(lst, list) or not all(
                isinstance(j, int) and not isinstance(j, bool) for j in lst
            ):
                raise SceneFormatError(f, "expected a JSON list of neighbour indices")
            for rank, j in enumerate(lst):
                if not 0 <= j < V:
                    raise SceneFormatError(f, f"neighbour index {j} out of range for {V} views")
                scores[i, j] = float(len(lst) - rank)
    return SceneCameras(
        tuple(names), as_tensor(np.stack(Ks), dtype), as_tensor(np.stack(Ts), dtype), None, scores
    )


def read_deepmvs(
    path: PathLike,
    *,
    views: Sequence[int | str] | None = None,
    load_depth: bool = True,
    dtype: torch.dtype = torch.float32,
) -> Scene:
    """Read one DeepMVS sequence folder.

    Args:
        path: the sequence folder (``images/``, ``depths/``, ``poses/``, optional ``neighbors/``).
        views: names (``"0003"``) or indices, default all.
        load_depth: read ``depths/NNNN.exr`` when the folder exists (needs OpenEXR).
        dtype: floating dtype.

    Example:
        >>> import json, os, tempfile
        >>> from PIL import Image
        >>> d = tempfile.mkdtemp()
        >>> for sub in ("images", "poses"):
        ...     os.makedirs(os.path.join(d, sub))
        >>> pose = {"f_x": 50, "f_y": 50, "c_x": 16, "c_y": 12}
        >>> pose["extrinsic"] = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
        >>> for i in range(2):
        ...     Image.new("RGB", (32, 24)).save(os.path.join(d, "images", f"{i:04d}.png"))
        ...     _ = open(os.path.join(d, "poses", f"{i:04d}.json"), "w").write(json.dumps(pose))
        >>> read_deepmvs(d).names
        ('0000', '0001')
    """
    root = require_dir(path, "DeepMVS sequence folder")
    cams = read_deepmvs_cameras(root, dtype=dtype)
    idx = resolve_views(cams.names, views, root)

    def depth(names: list[str], size: tuple[int, int]) -> torch.Tensor | None:
        if not (load_depth and (root / "depths").is_dir()):
            return None
        return read_depth_maps(root / "depths", names, ".exr", read_exr, size, dtype=dtype)

    return read_scene_views(cams, idx, root / "images", depth, dtype=dtype, source=root)
