"""PLY point clouds: write (binary little endian or ASCII) and read back.

The writer emits the standard header that MeshLab, Open3D, CloudCompare and PCL read::

    ply
    format binary_little_endian 1.0        (or: format ascii 1.0)
    comment written by mvsgeom
    element vertex N
    property float x
    property float y
    property float z
    property uchar red                     (only with colours)
    property uchar green
    property uchar blue
    end_header

followed by ``N`` records (packed, no padding). Files are written atomically: to a temporary
file in the target's folder, then ``os.replace``, so a reader never sees half a file.

The reader handles what this writer writes plus the usual variants: ``ascii``,
``binary_little_endian`` and ``binary_big_endian``; any scalar property types (``char`` ..
``double`` and the ``int8`` .. ``float64`` aliases); extra vertex properties (ignored);
elements other than ``vertex`` (skipped when they come after it, or when they have only
scalar properties).
"""

from __future__ import annotations

import os

import numpy as np
import torch

from ..core.checks import ShapeError
from .atomic import atomic_write

__all__ = ["write_ply", "read_ply", "PLYError"]

_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip


class PLYError(ValueError):
    """Raised for a file that is not a PLY point cloud this reader understands."""


def _to_numpy(x, name: str) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    x = np.asarray(x)
    if x.ndim != 2 or x.shape[1] != 3:
        raise ShapeError(f"{name}: expected shape (N, 3), got {tuple(x.shape)}")
    return x


def _colors_u8(colors: np.ndarray) -> np.ndarray:
    if colors.dtype == np.uint8:
        return colors
    if np.issubdtype(colors.dtype, np.floating):  # [0, 1] -> 0..255, rounded, clipped
        c = np.nan_to_num(colors.astype(np.float64), nan=0.0)
        return np.clip(np.rint(c * 255.0), 0, 255).astype(np.uint8)
    return np.clip(colors, 0, 255).astype(np.uint8)


def write_ply(path: str | os.PathLike, points, colors=None, *, binary: bool = True) -> None:
    """Write a point cloud to a PLY file (float32 xyz, optional uchar rgb).

    Args:
        path: output file; its folder must exist. Replaced atomically if present.
        points: ``(N, 3)`` tensor or array; written as float32.
        colors: optional ``(N, 3)``: uint8 as is, floats read as ``[0, 1]`` (clipped,
            rounded to 0..255), other integers clipped to 0..255.
        binary: binary little endian (default) or ASCII.

    Example:
        >>> import tempfile, os
        >>> path = os.path.join(tempfile.mkdtemp(), "cloud.ply")
        >>> write_ply(path, torch.rand(10, 3), torch.rand(10, 3))
        >>> pts, rgb = read_ply(path)
        >>> pts.shape, rgb.dtype
        (torch.Size([10, 3]), torch.uint8)
    """
    pts = _to_numpy(points, "points").astype("<f4")
    n = pts.shape[0]
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    rgb = None
    if colors is not None:
        rgb = _colors_u8(_to_numpy(colors, "colors"))
        if rgb.shape[0] != n:
            raise ShapeError(
                f"colors: expected shape ({n}, 3) to match points, got {tuple(rgb.shape)}"
            )
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    header = [
        "ply",
        f"format {'binary_little_endian' if binary else 'ascii'} 1.0",
        "comment written by mvsgeom",
    ]
    header.append(f"element vertex {n}")
    header += [f"property {'float' if t == '<f4' else 'uchar'} {name}" for name, t in fields]
    header.append("end_header")
    head = ("\n".join(header) + "\n").encode("ascii")

    record = np.empty(n, dtype=fields)
    record["x"], record["y"], record["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
    if rgb is not None:
        record["red"], record["green"], record["blue"] = rgb[:, 0], rgb[:, 1], rgb[:, 2]

    with atomic_write(path) as f:
        f.write(head)
        if binary:
            f.write(record.tobytes())
        else:
            table = (
                pts.astype(np.float64)
                if rgb is None
                else np.concatenate([pts.astype(np.float64), rgb], 1)
            )
            fmt = ["%.9g"] * 3 + (["%d"] * 3 if rgb is not None else [])  # 9 digits: float32 exact
            np.savetxt(f, table, fmt=fmt, delimiter=" ")


def _parse_header(f) -> tuple[str, list[tuple[str, int, list]]]:
    if f.readline().strip() != b"ply":
        raise PLYError("not a PLY file (first line is not 'ply')")
    fmt, elements = None, []
    while True:
        line = f.readline()
        if not line:
            raise PLYError("header ends before 'end_header'")
        words = line.decode("ascii", errors="replace").split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "end_header":
            break
        if words[0] == "format":
            if len(words) < 2 or words[1] not in (
                "ascii",
                "binary_little_endian",
                "binary_big_endian",
            ):
                raise PLYError(f"unknown format line: {line!r}")
            fmt = words[1]
        elif words[0] == "element":
            if len(words) != 3:
                raise PLYError(f"element line must be 'element NAME COUNT', got {line!r}")
            if not words[2].isdigit():  # rejects signs, decimals, words
                raise PLYError(
                    f"element {words[1]!r}: count must be a non-negative integer, got {words[2]!r}"
                )
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property":
            if not elements:
                raise PLYError("property before any element")
            if len(words) < (5 if len(words) > 1 and words[1] == "list" else 3):
                raise PLYError(
                    f"short property line (expected 'property TYPE NAME' or "
                    f"'property list COUNT_TYPE ITEM_TYPE NAME'): {line!r}"
                )
            if words[1] == "list":
                elements[-1][2].append((words[4], None))
            else:
                if words[1] not in _TYPES:
                    raise PLYError(f"unknown property type {words[1]!r}")
                elements[-1][2].append((words[2], _TYPES[words[1]]))
        else:
            raise PLYError(f"unexpected header line: {line!r}")
    if fmt is None:
        raise PLYError("no format line in the header")
    return fmt, elements


def read_ply(path: str | os.PathLike) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Read the vertices of a PLY point cloud.

    Args:
        path: a PLY file (ASCII or binary, see the module docstring).

    Returns:
        ``points`` ``(N, 3)`` float32 and ``colors`` ``(N, 3)`` uint8, or ``None`` when the
        file has no ``red green blue`` vertex properties.

    Colours: integer ``red green blue`` properties must hold 0..255 and float ones ``[0, 1]``
    (read as ``value * 255``, rounded); anything else is refused rather than wrapped.

    Raises:
        PLYError: for a malformed file (a bad or short header line, a negative or
            non-numeric element count, a missing or non-numeric value, out-of-range colours)
            or one without ``x y z`` vertices; the message always starts with the file name.

    Example:
        >>> import tempfile, os
        >>> path = os.path.join(tempfile.mkdtemp(), "points.ply")
        >>> write_ply(path, torch.zeros(4, 3), binary=False)
        >>> points, colors = read_ply(path)
        >>> points.shape, colors is None
        (torch.Size([4, 3]), True)
    """
    with open(path, "rb") as f:
        try:
            fmt, elements = _parse_header(f)
        except PLYError as exc:
            raise PLYError(f"{os.fspath(path)}: {exc}") from None
        body = f.read()
    try:
        return _read_vertices(fmt, elements, body)
    except (PLYError, ValueError, TypeError) as exc:  # e.g. numpy refusing duplicate property names
        raise PLYError(f"{os.fspath(path)}: {exc}") from None


def _read_vertices(
    fmt: str, elements: list, body: bytes
) -> tuple[torch.Tensor, torch.Tensor | None]:
    vertex = None
    offset = 0
    lines = body.decode("ascii", errors="replace").splitlines() if fmt == "ascii" else None
    for name, count, props in elements:
        if name == "vertex":
            vertex = (count, props)
            break
        if any(t is None for _, t in props):
            raise PLYError(f"element {name!r} with list properties precedes the vertices")
        if fmt == "ascii":
            offset += count
        else:
            offset += count * np.dtype([(p, t) for p, t in props]).itemsize
    if vertex is None:
        raise PLYError("no 'vertex' element")
    count, props = vertex
    names = [p for p, _ in props]
    if any(t is None for _, t in props):
        raise PLYError("list properties in the vertex element are not supported")
    if not {"x", "y", "z"} <= set(names):
        raise PLYError(f"vertex element lacks x, y, z (has {names})")
    if fmt == "ascii":
        rows = lines[offset : offset + count]
        if len(rows) < count:
            raise PLYError(f"expected {count} vertex lines, found {len(rows)}")
        fields = [r.split()[: len(names)] for r in rows]
        short = next((i for i, f in enumerate(fields) if len(f) < len(names)), None)
        if short is not None:
            raise PLYError(
                f"vertex line {short}: expected {len(names)} values, got {len(fields[short])}"
            )
        try:
            table = np.array(fields, dtype=np.float64).reshape(count, len(names))
        except ValueError as exc:
            raise PLYError(f"non-numeric vertex value ({exc})") from None
        cols = {p: table[:, i] for i, p in enumerate(names)}
    else:
        endian = "<" if fmt == "binary_little_endian" else ">"
        dt = np.dtype([(p, endian + t) for p, t in props])
        if len(body) < offset + count * dt.itemsize:
            raise PLYError(f"file too short for {count} vertices")
        rec = np.frombuffer(body, dtype=dt, count=count, offset=offset)
        cols = {p: rec[p] for p in names}
    points = torch.from_numpy(np.stack([cols["x"], cols["y"], cols["z"]], 1).astype(np.float32))
    colors = None
    if {"red", "green", "blue"} <= set(names):
        types = dict(props)
        colors = torch.from_numpy(
            np.stack([_color_u8(cols[c], types[c], c) for c in ("red", "green", "blue")], 1)
        )
    return points, colors


def _color_u8(values: np.ndarray, kind: str, name: str) -> np.ndarray:
    """One colour channel as uint8: integers must lie in 0..255, floats in [0, 1] (scaled by 255)."""
    v = np.asarray(values, dtype=np.float64)
    if kind.startswith("f"):  # float colours: the [0, 1] convention of write_ply
        if v.size and not (np.isfinite(v).all() and v.min() >= 0 and v.max() <= 1):
            raise PLYError(
                f"colour {name!r} (float) has values outside [0, 1] (range {v.min()!r} .. {v.max()!r})"
            )
        return np.rint(v * 255.0).astype(np.uint8)
    if v.size and not (v.min() >= 0 and v.max() <= 255 and (v == np.rint(v)).all()):
        raise PLYError(
            f"colour {name!r} has values outside the integers 0..255 (range {v.min()!r} .. {v.max()!r})"
        )
    return v.astype(np.uint8)
