"""Middlebury data: the multi-view stereo sets' camera files (``*_par.txt``, e.g. templeRing,
dinoRing), and the 2014 *Motorcycle* stereo pair as scikit-image ships it, as a two-view Scene.

**Multi-view ``*_par.txt``** (Seitz et al. 2006): the first line is the image count, then one line
per image ``NAME k11 k12 k13 k21 k22 k23 k31 k32 k33 r11 r12 r13 r21 r22 r23 r31 r32 r33 t1 t2 t3``;
a world point X projects to ``K (R X + t)``, so ``[R | t]`` is world to camera, in the image's
pixels with the origin at the top-left pixel (read as that pixel's centre, this project's
convention). The images lie beside the file. No depth range is given: pass one
(``--depth-range``) or use a source of sparse points.

**Motorcycle pair.**

``skimage.data.stereo_motorcycle()`` holds the left / right images (500, 741) RGB, 4x down-sampled
from the benchmark's default exposure, and the left view's ground-truth disparity in pixels
(non-finite where unknown). Its docstring gives the calibration for that size: focal
``f = 994.978`` px, principal point ``(311.193, 254.877)``, principal-point offset of the right
camera ``doffs = 31.086`` px (its ``cx`` is larger by that), baseline ``B = 193.001`` mm. So

    depth = f * B / (disparity + doffs)

and the rectified right camera is the left one translated by ``B`` along its ``+x`` axis:
``cam_T_world`` of the right view has translation ``(-B, 0, 0)`` (world = left camera). Depth is in
metres. Only the left view (view 0) has ground truth; the right view's depth is 0 (unknown).

The files are ``motorcycle_left.png``, ``motorcycle_right.png`` and ``motorcycle_disp.npz`` (one
array, read without unpickling) in scikit-image's data folder; they ship inside the wheel, so no
download is needed. Any folder holding these three files works too.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from ..core.scene import Scene
from ._common import (
    PathLike,
    SceneFormatError,
    check_intrinsics,
    check_pose,
    parse_numbers,
    read_image,
)
from ._common import read_text_lines, require_file, resolve_views, stack_images
from .cameras import SceneCameras

__all__ = [
    "MOTORCYCLE_CALIBRATION",
    "MOTORCYCLE_FILES",
    "is_middlebury_motorcycle",
    "read_middlebury_motorcycle",
    "find_middlebury_par",
    "is_middlebury_par",
    "read_middlebury_par_cameras",
    "read_middlebury_par",
    "box_disparity_range",
]

#: Calibration of the 4x down-sampled pair (scikit-image's docstring): pixels, and mm for the baseline.
MOTORCYCLE_CALIBRATION = {
    "focal": 994.978,
    "cx": 311.193,
    "cy": 254.877,
    "doffs": 31.086,
    "baseline_mm": 193.001,
}
MOTORCYCLE_FILES = ("motorcycle_left.png", "motorcycle_right.png", "motorcycle_disp.npz")


def is_middlebury_motorcycle(path: Path) -> bool:
    """A folder with the three files of :data:`MOTORCYCLE_FILES`."""
    return path.is_dir() and all((path / f).is_file() for f in MOTORCYCLE_FILES)


def _skimage_folder() -> Path:
    try:
        import skimage.data
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise SceneFormatError(
            "skimage",
            "the Middlebury motorcycle pair needs scikit-image "
            "(pip install mvsgeom-atvsnet[data]) or path= a folder with "
            f"{', '.join(MOTORCYCLE_FILES)}",
        ) from exc
    folder = Path(skimage.data.__file__).parent
    if not is_middlebury_motorcycle(
        folder
    ):  # pragma: no cover - older scikit-image fetches it with pooch
        raise SceneFormatError(
            folder,
            f"scikit-image's data folder lacks {', '.join(MOTORCYCLE_FILES)} (this version "
            "downloads it with pooch, which needs the network); pass path= a local copy",
        )
    return folder


def read_middlebury_motorcycle(
    path: PathLike | None = None,
    *,
    pixel_disparity_range: tuple[float, float] = (0.0, 64.0),
    views: Sequence[int | str] | None = None,
    load_depth: bool = True,
    dtype: torch.dtype = torch.float32,
) -> Scene:
    """Read the Motorcycle pair as a two-view :class:`Scene` with exact rectified cameras.

    Args:
        path: folder with :data:`MOTORCYCLE_FILES`; default scikit-image's own copy.
        pixel_disparity_range: stereo search range in pixels of the down-sampled pair, turned
            into both views' ``disparity_range`` (inverse depth ``(d_px + doffs) / (f B)``). The
            default ``0 .. 64`` is a search range like the benchmark's ``ndisp`` (not from the
            ground truth; the ground truth spans 7.2 .. 59.9 px).
        views: names (``"left"``, ``"right"``) or indices, in the order wanted (default both,
            the left view the reference).
        load_depth: attach the ground-truth depth.
        dtype: floating dtype of the tensors.

    Returns:
        :class:`Scene` with ``images (2, 3, 500, 741)``, ``K``, ``cam_T_world`` (world = left
        camera, metres), ``depth (2, 1, 500, 741)`` (view 1 all 0), names ``("left", "right")``.

    Raises:
        SceneFormatError: a file is missing or malformed (the message names it).

    Example:
        >>> s = read_middlebury_motorcycle()
        >>> s.num_views, s.size, float(s.cam_T_world[1, 0, 3])  # right camera at +0.193 m
        (2, (500, 741), -0.193001)
    """
    root = Path(path) if path is not None else _skimage_folder()
    if not root.is_dir():
        raise SceneFormatError(root, "path: expected a folder with " + ", ".join(MOTORCYCLE_FILES))
    left, right, disp_file = (
        require_file(root / f, name)
        for f, name in zip(MOTORCYCLE_FILES, ("left image", "right image", "disparity file"))
    )
    images = torch.stack(
        [read_image(left, dtype=dtype), read_image(right, dtype=dtype)]
    )  # (2, 3, H, W)
    _, _, H, W = images.shape
    try:
        with np.load(disp_file, allow_pickle=False) as z:
            if len(z.files) != 1:
                raise SceneFormatError(disp_file, f"expected one array, got {z.files}")
            disp = np.asarray(z[z.files[0]], dtype=np.float64)
    except (ValueError, OSError) as exc:
        raise SceneFormatError(disp_file, f"unreadable disparity file ({exc})") from None
    if disp.shape != (H, W):
        raise SceneFormatError(
            disp_file, f"disparity of shape {disp.shape} for images of size {(H, W)}"
        )
    lo, hi = (float(v) for v in pixel_disparity_range)
    if not 0.0 <= lo < hi:
        raise ValueError(
            f"pixel_disparity_range: expected 0 <= lo < hi, got {pixel_disparity_range}"
        )
    c = MOTORCYCLE_CALIBRATION
    f, doffs, B = c["focal"], c["doffs"], c["baseline_mm"] / 1000.0
    ok = np.isfinite(disp) & (disp + doffs > 0)
    depth0 = np.where(ok, f * B / np.where(ok, disp + doffs, 1.0), 0.0)
    K = torch.tensor(
        [[[f, 0.0, c["cx"]], [0.0, f, c["cy"]], [0.0, 0.0, 1.0]]] * 2, dtype=torch.float64
    )
    K[1, 0, 2] += doffs
    T = torch.eye(4, dtype=torch.float64).repeat(2, 1, 1)
    T[1, 0, 3] = -B
    depth = torch.zeros(2, 1, H, W, dtype=dtype)
    depth[0, 0] = torch.from_numpy(depth0).to(dtype)
    d_range = torch.tensor([(lo + doffs) / (f * B), (hi + doffs) / (f * B)], dtype=dtype).repeat(
        2, 1
    )
    scene = Scene(
        images,
        K.to(dtype),
        T.to(dtype),
        depth=depth if load_depth else None,
        disparity_range=d_range,
        names=("left", "right"),
        source=str(root),
    )
    if views is None:
        return scene
    index = []
    for v in views:
        if isinstance(v, str) and v in scene.names:
            index.append(scene.names.index(v))
        elif isinstance(v, int) and 0 <= v < 2:
            index.append(v)
        else:
            raise ValueError(
                f"views: {v!r} is not a view of the motorcycle pair (names {scene.names} or 0, 1)"
            )
    return scene.select(index)


def find_middlebury_par(path: PathLike) -> Path | None:
    """The ``*_par.txt`` that ``path`` is or holds (exactly one), else None."""
    path = Path(path)
    if path.is_file():
        return path if path.name.endswith("_par.txt") else None
    found = sorted(path.glob("*_par.txt")) if path.is_dir() else []
    return found[0] if len(found) == 1 else None


def is_middlebury_par(path: Path) -> bool:
    """A ``*_par.txt`` file, or a folder with exactly one."""
    return find_middlebury_par(path) is not None


def _read_par(path: PathLike) -> tuple[Path, list[str], np.ndarray, np.ndarray]:
    par = find_middlebury_par(path)
    if par is None:
        raise SceneFormatError(
            Path(path), "expected a Middlebury *_par.txt (or a folder with exactly one)"
        )
    lines = [ln for ln in read_text_lines(par, "camera file") if ln.strip()]
    if not lines:
        raise SceneFormatError(par, "empty camera file")
    try:
        count = int(lines[0].split()[0])
    except ValueError:
        raise SceneFormatError(par, f"line 1: expected the image count, got {lines[0]!r}") from None
    if count != len(lines) - 1:
        raise SceneFormatError(
            par, f"line 1 says {count} images but {len(lines) - 1} camera lines follow"
        )
    names, Ks, Ts = [], [], []
    for no, ln in enumerate(lines[1:], start=2):
        tok = ln.split()
        v = parse_numbers(tok[1:], par, f"line {no} (NAME, 9 of K, 9 of R, 3 of t)", count=21)
        K = check_intrinsics(np.array(v[:9]).reshape(3, 3), par, f"line {no} K")
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = np.array(v[9:18]).reshape(3, 3), v[18:21]
        names.append(tok[0])
        Ks.append(K)
        Ts.append(check_pose(T, par, f"line {no} [R | t]"))
    if len(set(names)) != len(names):
        raise SceneFormatError(par, "duplicate image names")
    return par, names, np.stack(Ks), np.stack(Ts)


def read_middlebury_par_cameras(
    path: PathLike, *, dtype: torch.dtype = torch.float32
) -> SceneCameras:
    """The cameras of a Middlebury ``*_par.txt`` (the file or its folder), in file order; names
    are the image file names.

    Example:
        >>> import tempfile
        >>> d = Path(tempfile.mkdtemp())
        >>> _ = (d / "toy_par.txt").write_text("1\\na.png 100 0 20 0 100 15 0 0 1 1 0 0 0 1 0 0 0 1 0 0 2\\n")
        >>> c = read_middlebury_par_cameras(d)
        >>> c.names, c.K[0, 0, 2].item(), c.cam_T_world[0, 2, 3].item()
        (('a.png',), 20.0, 2.0)
    """
    _, names, K, T = _read_par(path)
    return SceneCameras(
        tuple(names), torch.tensor(K, dtype=dtype), torch.tensor(T, dtype=dtype), None, None
    )


def _turns(par: Path, names: Sequence[str]) -> list[int]:
    """Quarter turns (``torch.rot90``'s ``k``) that bring each displayed photo back as calibrated."""
    ang = next(iter(sorted(par.parent.glob("*_ang.txt"))), None)
    if ang is None:
        raise SceneFormatError(
            par, "turn_back needs the *_ang.txt (latitude, longitude, name) beside it"
        )
    lat = {}
    for no, ln in enumerate(read_text_lines(ang, "angle file"), start=1):
        tok = ln.split()
        if tok:
            lat[tok[-1]] = parse_numbers(tok[:2], ang, f"line {no} (latitude, longitude)", count=2)[
                0
            ]
    missing = [n for n in names if n not in lat]
    if missing:
        raise SceneFormatError(ang, f"no latitude for {missing[:3]}")
    return [-1 if lat[n] < 0 else 1 for n in names]


def box_disparity_range(cam_T_world: np.ndarray, bounds: Sequence[float]) -> np.ndarray:
    """``(V, 2)`` disparity ``(1 / z_max, 1 / z_min)`` of an axis-aligned world box
    ``bounds = (x0, y0, z0, x1, y1, z1)`` in each camera ``(V, 4, 4)``: depth is affine in the
    point, so its extremes over the box are at corners and every point of the box lies in the range.
    ValueError unless the box has 6 finite numbers with ``x0 < x1`` etc. and lies wholly in front of
    every camera.

    Example:
        >>> T = np.eye(4)[None].repeat(2, 0); T[1, 2, 3] = 1.0   # the second camera 1 further back
        >>> box_disparity_range(T, (-1, -1, 2, 1, 1, 4)).tolist()
        [[0.25, 0.5], [0.2, 0.3333333333333333]]
    """
    b = np.asarray(bounds, dtype=np.float64).reshape(-1)
    if b.size != 6 or not np.isfinite(b).all() or not (b[:3] < b[3:]).all():
        raise ValueError(
            f"bounds: expected (x0, y0, z0, x1, y1, z1) with x0 < x1, y0 < y1, z0 < z1, got {bounds!r}"
        )
    corners = np.array(
        [[b[3 * i], b[1 + 3 * j], b[2 + 3 * k]] for i in (0, 1) for j in (0, 1) for k in (0, 1)]
    )
    z = np.einsum("vc,nc->vn", cam_T_world[:, 2, :3], corners) + cam_T_world[:, 2, 3:]
    if (z <= 0).any():
        bad = sorted(set(np.nonzero((z <= 0).any(1))[0].tolist()))
        raise ValueError(f"bounds: the box is not wholly in front of camera(s) {bad}")
    return np.stack([1 / z.max(1), 1 / z.min(1)], 1)


def read_middlebury_par(
    path: PathLike,
    *,
    views: Sequence[int | str] | None = None,
    load_depth: bool = False,
    bounds: Sequence[float] | None = None,
    turn_back: bool = False,
    dtype: torch.dtype = torch.float32,
) -> Scene:
    """A Middlebury multi-view set (``*_par.txt`` and the images beside it) as a :class:`Scene`
    without depth (none is published); ``views``: names or indices in file order. ``bounds``: the
    object's world box ``(x0, y0, z0, x1, y1, z1)`` (each set's README publishes a tight one) gives
    every view its camera depth range (:func:`box_disparity_range`), so the ``camera`` plane protocol
    works; e.g. ``--data "middlebury_par:DIR?bounds=-0.024,-0.039,-0.092,0.079,0.122,-0.017"``.
    ``turn_back``: photos stored turned by 90 degrees for display (a copy whose images are the
    transpose of the calibrated size, the temple upright) are turned back as calibrated, by the
    latitude in the ``*_ang.txt`` beside the file: clockwise for latitude < 0, counter-clockwise
    otherwise (the original README: the positive-latitude views were taken upside-down)."""
    par, names, K, T = _read_par(path)
    idx = resolve_views(names, views, par)
    turns = _turns(par, [names[i] for i in idx]) if turn_back else [0] * len(idx)
    images = stack_images(
        [
            torch.rot90(read_image(par.parent / names[i], dtype=dtype), k, (-2, -1))
            for i, k in zip(idx, turns)
        ],
        par.parent,
    )
    rng = None if bounds is None else torch.tensor(box_disparity_range(T[idx], bounds), dtype=dtype)
    return Scene(
        images,
        torch.tensor(K[idx], dtype=dtype),
        torch.tensor(T[idx], dtype=dtype),
        disparity_range=rng,
        names=tuple(names[i] for i in idx),
        source=str(par),
    )
