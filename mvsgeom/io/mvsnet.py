"""MVSNet scene folders: ``images/``, ``cams/XXXXXXXX_cam.txt``, ``pair.txt``, ``depths/*.pfm``.

Camera file::

    extrinsic
    r11 r12 r13 t1          (world to camera, 4 lines)
    ...
    0 0 0 1

    intrinsic
    fx 0 cx                 (3 lines, pixels)
    ...

    DEPTH_MIN DEPTH_INTERVAL [DEPTH_NUM DEPTH_MAX]     or     DEPTH_MIN DEPTH_MAX

The depth line is *detected*, not guessed: 3 or 4 numbers are the interval form; of 2 numbers
``a b`` the second is an interval when ``b < a`` (a maximum below the minimum is impossible) and
a maximum when ``b > a`` (an interval that large would mean a depth range over ``num_planes : 1``,
which no MVS camera file has); ``b == a`` is ambiguous and an error. ``depth_line="interval"``
or ``"min_max"`` forces a reading.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from ..core.scene import Scene
from ._common import PathLike, SceneFormatError, as_tensor, check_intrinsics, check_pose
from ._common import parse_numbers, read_depth_maps, read_text_lines, require_dir
from ._common import resolve_views, write_png
from .cameras import SceneCameras, read_scene_views, rescale_file_intrinsics
from .pfm import read_pfm, write_pfm

__all__ = [
    "MVSNetCam",
    "read_mvsnet_cam",
    "write_mvsnet_cam",
    "read_pair",
    "write_pair",
    "read_mvsnet_cameras",
    "read_mvsnet",
    "write_mvsnet",
    "is_mvsnet",
]

DEFAULT_NUM_PLANES = 192  # MVSNet's DTU setting, used when an interval line gives no count


@dataclasses.dataclass(frozen=True)
class MVSNetCam:
    """One parsed camera file (float64 numpy). ``depth_*`` are None without a depth line.

    ``form`` is ``"interval"`` or ``"min_max"`` (what the depth line held).
    """

    cam_T_world: np.ndarray
    K: np.ndarray
    depth_min: float | None = None
    depth_max: float | None = None
    depth_interval: float | None = None
    depth_num: int | None = None
    form: str | None = None


def read_mvsnet_cam(
    path: PathLike, *, depth_line: str = "auto", num_planes: int = DEFAULT_NUM_PLANES
) -> MVSNetCam:
    """Parse an MVSNet ``*_cam.txt``.

    Args:
        path: the camera file.
        depth_line: ``"auto"`` (detect, see the module docstring), ``"interval"`` or ``"min_max"``.
        num_planes: plane count for an interval line without ``DEPTH_NUM``:
            ``depth_max = depth_min + (num_planes - 1) * interval``.

    Raises:
        SceneFormatError: missing file, missing section, wrong token count, non-finite or
            non-rigid extrinsic, non-pinhole intrinsic, impossible depth line.

    Example:
        >>> import numpy as np, tempfile, os
        >>> f = os.path.join(tempfile.mkdtemp(), "00000000_cam.txt")
        >>> write_mvsnet_cam(f, np.diag([500., 500, 1]), np.eye(4), depth_min=1.0, depth_max=9.0)
        >>> cam = read_mvsnet_cam(f)
        >>> cam.depth_min, cam.depth_max, cam.form
        (1.0, 9.0, 'interval')
    """
    if depth_line not in ("auto", "interval", "min_max"):
        raise ValueError(f"depth_line must be 'auto', 'interval' or 'min_max', got {depth_line!r}")
    p = Path(path)
    lines = [
        (i + 1, ln.strip()) for i, ln in enumerate(read_text_lines(p, "camera file")) if ln.strip()
    ]
    if not lines:
        raise SceneFormatError(p, "empty camera file")
    keys = {ln.lower(): k for k, (_, ln) in enumerate(lines)}
    for section in ("extrinsic", "intrinsic"):
        if section not in keys:
            raise SceneFormatError(p, f"missing '{section}' section")
    e, k = keys["extrinsic"], keys["intrinsic"]
    rows_e = lines[e + 1 : e + 5]
    rows_k = lines[k + 1 : k + 4]
    if len(rows_e) < 4 or any(not _numeric(ln) for _, ln in rows_e):
        raise SceneFormatError(
            p, f"truncated extrinsic: expected 4 rows of 4 numbers after line {lines[e][0]}"
        )
    if len(rows_k) < 3 or any(not _numeric(ln) for _, ln in rows_k):
        raise SceneFormatError(
            p, f"truncated intrinsic: expected 3 rows of 3 numbers after line {lines[k][0]}"
        )
    T = np.array(
        [parse_numbers(ln.split(), p, f"extrinsic row (line {no})", count=4) for no, ln in rows_e]
    )
    K = np.array(
        [parse_numbers(ln.split(), p, f"intrinsic row (line {no})", count=3) for no, ln in rows_k]
    )
    check_pose(T, p)
    check_intrinsics(K, p)
    used = {e, k, *range(e + 1, e + 5), *range(k + 1, k + 4)}
    rest = [(no, ln) for j, (no, ln) in enumerate(lines) if j not in used]
    if not rest:
        return MVSNetCam(T, K)
    if len(rest) > 1:
        raise SceneFormatError(p, f"unexpected content at line {rest[1][0]}: {rest[1][1][:40]!r}")
    no, ln = rest[0]
    vals = parse_numbers(ln.split(), p, f"depth line (line {no})", allowed=(2, 3, 4))
    if not all(math.isfinite(v) for v in vals):
        raise SceneFormatError(p, f"depth line (line {no}): non-finite value {vals}")
    d_min = vals[0]
    if d_min <= 0:
        raise SceneFormatError(p, f"depth line (line {no}): DEPTH_MIN {d_min} must be > 0")
    form = depth_line
    if form == "auto":
        if len(vals) >= 3 or vals[1] < d_min:
            form = "interval"
        elif vals[1] > d_min:
            form = "min_max"
        else:
            raise SceneFormatError(
                p,
                f"depth line (line {no}): {ln!r} is ambiguous (second value equals "
                "the first); pass depth_line='interval' or 'min_max'",
            )
    if form == "min_max":
        if len(vals) != 2:
            raise SceneFormatError(
                p, f"depth line (line {no}): the min_max form has 2 numbers, got {len(vals)}"
            )
        d_max = vals[1]
        if not d_max > d_min:
            raise SceneFormatError(
                p, f"depth line (line {no}): DEPTH_MAX {d_max} <= DEPTH_MIN {d_min}"
            )
        return MVSNetCam(T, K, d_min, d_max, None, None, "min_max")
    interval = vals[1]
    if interval <= 0:
        raise SceneFormatError(p, f"depth line (line {no}): DEPTH_INTERVAL {interval} must be > 0")
    num = None
    if len(vals) >= 3:
        if vals[2] != int(vals[2]) or vals[2] < 1:
            raise SceneFormatError(
                p, f"depth line (line {no}): DEPTH_NUM {vals[2]} is not a positive integer"
            )
        num = int(vals[2])
    if len(vals) == 4:
        d_max = vals[3]
        if not d_max > d_min:
            raise SceneFormatError(
                p, f"depth line (line {no}): DEPTH_MAX {d_max} <= DEPTH_MIN {d_min}"
            )
    else:
        d_max = d_min + ((num or num_planes) - 1) * interval
    return MVSNetCam(T, K, d_min, d_max, interval, num, "interval")


def _numeric(line: str) -> bool:
    tok = line.split()
    if not tok:
        return False
    try:
        float(tok[0])
    except ValueError:
        return False
    return True


def _fmt(x: float) -> str:
    return repr(float(x))


def write_mvsnet_cam(
    path: PathLike,
    K: np.ndarray | torch.Tensor,
    cam_T_world: np.ndarray | torch.Tensor,
    *,
    depth_min: float | None = None,
    depth_max: float | None = None,
    num_planes: int = DEFAULT_NUM_PLANES,
    form: str = "interval",
) -> None:
    """Write an MVSNet camera file (full float64 precision, so it reads back exactly).

    Args:
        path: output file.
        K: ``(3, 3)`` intrinsics.
        cam_T_world: ``(4, 4)`` world to camera.
        depth_min, depth_max: the depth range (both or neither).
        num_planes: ``DEPTH_NUM`` of the interval form; the interval is
            ``(depth_max - depth_min) / (num_planes - 1)``.
        form: ``"interval"`` writes ``MIN INTERVAL NUM MAX``, ``"min_max"`` writes ``MIN MAX``.
    """
    K = np.asarray(torch.as_tensor(K, dtype=torch.float64).cpu())
    T = np.asarray(torch.as_tensor(cam_T_world, dtype=torch.float64).cpu())
    out = ["extrinsic"] + [" ".join(_fmt(v) for v in row) for row in T] + ["", "intrinsic"]
    out += [" ".join(_fmt(v) for v in row) for row in K] + [""]
    if (depth_min is None) != (depth_max is None):
        raise ValueError("write_mvsnet_cam: give both depth_min and depth_max, or neither")
    if depth_min is not None:
        if form == "interval":
            interval = (depth_max - depth_min) / max(num_planes - 1, 1)
            out.append(f"{_fmt(depth_min)} {_fmt(interval)} {int(num_planes)} {_fmt(depth_max)}")
        elif form == "min_max":
            out.append(f"{_fmt(depth_min)} {_fmt(depth_max)}")
        else:
            raise ValueError(f"form must be 'interval' or 'min_max', got {form!r}")
    Path(path).write_text("\n".join(out) + "\n", encoding="utf-8")


def read_pair(path: PathLike) -> dict[int, list[tuple[int, float]]]:
    """Parse ``pair.txt``: reference id -> [(source id, score), ...] in file order.

    Raises:
        SceneFormatError: missing file, truncated, non-integer ids, wrong counts, duplicate
            references, a view listed as its own source or a source listed twice for one view
            (the message names the file and the line).
    """
    p = Path(path)
    tokens = [
        (tok, i + 1)
        for i, line in enumerate(read_text_lines(p, "pair file"))
        for tok in line.split()
    ]
    pos = 0

    def take(what: str) -> tuple[str, int]:
        nonlocal pos
        if pos >= len(tokens):
            raise SceneFormatError(p, f"truncated pair file (expected {what} at token {pos + 1})")
        pos += 1
        return tokens[pos - 1]

    def take_int(what: str) -> tuple[int, int]:
        tok, line = take(what)
        try:
            v = int(tok)
        except ValueError:
            raise SceneFormatError(
                p, f"line {line}: {what} {tok!r} is not an integer (token {pos})"
            ) from None
        if v < 0:
            raise SceneFormatError(p, f"line {line}: {what} {v} is negative (token {pos})")
        return v, line

    n, _ = take_int("view count")
    pairs: dict[int, list[tuple[int, float]]] = {}
    for _ in range(n):
        ref, _ = take_int("reference id")
        if ref in pairs:
            raise SceneFormatError(p, f"reference view {ref} listed twice")
        m, _ = take_int(f"source count of view {ref}")
        lst = []
        for _ in range(m):
            src, line = take_int(f"source id of view {ref}")
            if src == ref:
                raise SceneFormatError(p, f"line {line}: view {ref} is listed as its own source")
            if any(s == src for s, _ in lst):
                raise SceneFormatError(
                    p, f"line {line}: source {src} is listed twice for view {ref}"
                )
            tok, line = take(f"score of view {ref}")
            try:
                score = float(tok)
            except ValueError:
                raise SceneFormatError(
                    p, f"line {line}: score {tok!r} of view {ref} is not a number"
                ) from None
            if not math.isfinite(score):
                raise SceneFormatError(
                    p, f"line {line}: non-finite score of source {src} of view {ref}"
                )
            lst.append((src, score))
        pairs[ref] = lst
    if pos != len(tokens):
        raise SceneFormatError(
            p,
            f"line {tokens[pos][1]}: {len(tokens) - pos} unexpected tokens after {n} views "
            f"(wrong view count or source count?)",
        )
    return pairs


def write_pair(path: PathLike, pairs: dict[int, Sequence[tuple[int, float]]]) -> None:
    """Write ``pair.txt`` from reference id -> [(source id, score), ...]."""
    out = [str(len(pairs))]
    for ref, lst in pairs.items():
        out.append(str(int(ref)))
        out.append(" ".join([str(len(lst))] + [f"{int(s)} {_fmt(sc)}" for s, sc in lst]))
    Path(path).write_text("\n".join(out) + "\n", encoding="utf-8")


def is_mvsnet(path: Path) -> bool:
    """A folder with ``cams/*_cam.txt``."""
    return path.is_dir() and (path / "cams").is_dir() and any((path / "cams").glob("*_cam.txt"))


def _view_names(root: Path) -> list[str]:
    cams = root / "cams"
    if not cams.is_dir():
        raise SceneFormatError(cams, "missing cams/ folder")
    names = sorted(f.name[: -len("_cam.txt")] for f in cams.glob("*_cam.txt"))
    if not names:
        raise SceneFormatError(cams, "no *_cam.txt camera files")
    return names


def _image_dir(root: Path, image_dir: str | None) -> Path:
    if image_dir is not None:
        return root / image_dir
    for cand in ("images", "blended_images"):
        if (root / cand).is_dir():
            return root / cand
    raise SceneFormatError(root / "images", "missing images/ folder")


def _pair_matrix(root: Path, names: Sequence[str], dtype: torch.dtype) -> torch.Tensor | None:
    f = root / "pair.txt"
    if not f.exists():
        return None
    pairs = read_pair(f)
    ids = {}
    for i, n in enumerate(names):
        try:
            ids[int(n)] = i
        except ValueError:
            pass
    S = torch.zeros(len(names), len(names), dtype=dtype)
    for ref, lst in pairs.items():
        if ref not in ids:
            raise SceneFormatError(f, f"reference view {ref} has no camera file in cams/")
        for src, score in lst:
            if src not in ids:
                raise SceneFormatError(
                    f, f"source view {src} of view {ref} has no camera file in cams/"
                )
            S[ids[ref], ids[src]] = score
    return S


def read_mvsnet_cameras(
    path: PathLike,
    *,
    depth_line: str = "auto",
    num_planes: int = DEFAULT_NUM_PLANES,
    intrinsics_scale: float = 1.0,
    intrinsics_rule: str = "naive",
    dtype: torch.dtype = torch.float32,
) -> SceneCameras:
    """All cameras of an MVSNet scene (no images). Arguments as for :func:`read_mvsnet`."""
    root = Path(path)
    names = _view_names(root)
    cams = [
        read_mvsnet_cam(
            root / "cams" / f"{n}_cam.txt", depth_line=depth_line, num_planes=num_planes
        )
        for n in names
    ]
    K = rescale_file_intrinsics(
        as_tensor(np.stack([c.K for c in cams]), torch.float64), intrinsics_scale, intrinsics_rule
    )
    T = as_tensor(np.stack([c.cam_T_world for c in cams]), torch.float64)
    rng = None
    if all(c.depth_min is not None for c in cams):
        rng = torch.tensor(
            [[1.0 / c.depth_max, 1.0 / c.depth_min] for c in cams], dtype=torch.float64
        )
    return SceneCameras(
        tuple(names),
        K.to(dtype),
        T.to(dtype),
        None if rng is None else rng.to(dtype),
        _pair_matrix(root, names, dtype),
    )


def read_mvsnet(
    path: PathLike,
    *,
    views: Sequence[int | str] | None = None,
    load_depth: bool = True,
    depth_line: str = "auto",
    num_planes: int = DEFAULT_NUM_PLANES,
    intrinsics_scale: float = 1.0,
    intrinsics_rule: str = "naive",
    image_dir: str | None = None,
    depth_resample: str = "error",
    dtype: torch.dtype = torch.float32,
) -> Scene:
    """Read an MVSNet scene folder.

    Args:
        path: folder with ``images/`` (or ``blended_images/``), ``cams/``, optional
            ``pair.txt`` and ``depths/XXXXXXXX.pfm``.
        views: view names or indices to load (default all, in name order).
        load_depth: read ``depths/`` when present (missing maps are zeros = unknown).
        depth_line, num_planes: how to read the camera depth line (:func:`read_mvsnet_cam`).
        intrinsics_scale: image size / size the cam files' K is for (4 for MVSNet's DTU
            training cams, which hold K at 1/4 of 640x512).
        intrinsics_rule: ``"naive"`` or ``"area"`` (``rescale_file_intrinsics``).
        image_dir: image folder name (default ``images``, else ``blended_images``).
        depth_resample: ``"error"`` when a depth map's size differs from its image, or
            ``"nearest"`` to resample it (approximate ground truth).
        dtype: floating dtype of every tensor.

    Returns:
        Scene with ``disparity_range = (1 / depth_max, 1 / depth_min)`` per view (if the cam files
        have a depth line) and ``pair_scores`` from ``pair.txt``.

    Example:
        >>> import tempfile, torch
        >>> from mvsgeom.synthetic import synthetic_scene
        >>> d = tempfile.mkdtemp()
        >>> write_mvsnet(d, synthetic_scene(0, views=2, height=32, width=40))
        >>> read_mvsnet(d).num_views
        2
    """
    root = require_dir(path, "MVSNet scene folder")
    cams = read_mvsnet_cameras(
        root,
        depth_line=depth_line,
        num_planes=num_planes,
        intrinsics_scale=intrinsics_scale,
        intrinsics_rule=intrinsics_rule,
        dtype=dtype,
    )
    idx = resolve_views(cams.names, views, root)

    def depth(names: list[str], size: tuple[int, int]) -> torch.Tensor | None:
        if not (load_depth and (root / "depths").is_dir()):
            return None
        return read_depth_maps(
            root / "depths", names, ".pfm", read_pfm, size, dtype=dtype, resample=depth_resample
        )

    return read_scene_views(cams, idx, _image_dir(root, image_dir), depth, dtype=dtype, source=root)


def write_mvsnet(
    path: PathLike,
    scene: Scene,
    *,
    num_planes: int = DEFAULT_NUM_PLANES,
    form: str = "interval",
    pair_count: int = 10,
) -> None:
    """Write a Scene as an MVSNet folder (PNG images, cam files, ``pair.txt``, PFM depths).

    Views are renamed ``00000000, 00000001, ...`` when their names are not 8-digit ids.
    ``pair.txt`` takes ``scene.pair_scores`` when present, else lists every other view in
    order with score 1 (at most ``pair_count`` per view). Depth range: from
    ``scene.disparity_range`` (``depth_min = 1 / d_max``, ``depth_max = 1 / d_min``) when given.
    """
    root = Path(path)
    for sub in ("images", "cams"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    V = scene.num_views
    names = list(scene.names)
    if not all(n.isdigit() and len(n) == 8 for n in names) or len(set(names)) != V:
        names = [f"{i:08d}" for i in range(V)]
    for i, n in enumerate(names):
        write_png(root / "images" / f"{n}.png", scene.images[i])
        dmin = dmax = None
        if scene.disparity_range is not None:
            lo, hi = (float(x) for x in scene.disparity_range[i].double())
            if not (hi > lo > 0):
                raise ValueError(
                    f"write_mvsnet: view {i} disparity_range ({lo}, {hi}) has no finite depth range"
                )
            dmin, dmax = 1.0 / hi, 1.0 / lo
        write_mvsnet_cam(
            root / "cams" / f"{n}_cam.txt",
            scene.K[i],
            scene.cam_T_world[i],
            depth_min=dmin,
            depth_max=dmax,
            num_planes=num_planes,
            form=form,
        )
    if scene.depth is not None:
        (root / "depths").mkdir(exist_ok=True)
        for i, n in enumerate(names):
            write_pfm(
                root / "depths" / f"{n}.pfm", scene.depth[i, 0].detach().cpu().float().numpy()
            )
    pairs = {}
    for i, n in enumerate(names):
        if scene.pair_scores is not None:
            row = scene.pair_scores[i].double()
            order = sorted(
                (j for j in range(V) if j != i and float(row[j]) > 0), key=lambda j: -float(row[j])
            )
            pairs[int(n)] = [(int(names[j]), float(row[j])) for j in order[:pair_count]]
        else:
            pairs[int(n)] = [(int(names[j]), 1.0) for j in range(V) if j != i][:pair_count]
    write_pair(root / "pair.txt", pairs)
