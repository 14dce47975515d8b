"""PFM (portable float map) files: ``PF`` (3 channels) or ``Pf`` (1 channel), ``W H``, a scale
whose sign gives the byte order (negative = little endian), then float32 rows bottom to top."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .atomic import atomic_write

from ._common import PathLike, SceneFormatError, require_file

__all__ = ["read_pfm", "write_pfm"]


def _read_token(data: bytes, pos: int, path: Path, what: str) -> tuple[str, int]:
    """Next whitespace-separated header token and the position after its single delimiter."""
    n = len(data)
    while pos < n and data[pos : pos + 1].isspace():
        pos += 1
    start = pos
    while pos < n and not data[pos : pos + 1].isspace():
        pos += 1
    if start == pos:
        raise SceneFormatError(path, f"truncated PFM header (no {what})")
    if pos >= n:
        raise SceneFormatError(path, f"truncated PFM header (nothing after {what})")
    return data[start:pos].decode("ascii", errors="replace"), pos + 1


def read_pfm(path: PathLike) -> np.ndarray:
    """Read a PFM file.

    Args:
        path: the ``.pfm`` file.

    Returns:
        float32 array ``(H, W)`` for ``Pf`` or ``(H, W, 3)`` for ``PF``, top row first.

    Raises:
        SceneFormatError: missing file, bad magic, bad size or scale, truncated data.

    Example:
        >>> import numpy as np, tempfile, os
        >>> f = os.path.join(tempfile.mkdtemp(), "d.pfm")
        >>> write_pfm(f, np.arange(6, dtype=np.float32).reshape(2, 3))
        >>> read_pfm(f)[0].tolist()
        [0.0, 1.0, 2.0]
    """
    p = require_file(path, "PFM file")
    data = p.read_bytes()
    magic, pos = _read_token(data, 0, p, "magic")
    if magic not in ("PF", "Pf"):
        raise SceneFormatError(p, f"not a PFM file (magic {magic[:8]!r}, expected 'PF' or 'Pf')")
    channels = 3 if magic == "PF" else 1
    w_tok, pos = _read_token(data, pos, p, "width")
    h_tok, pos = _read_token(data, pos, p, "height")
    s_tok, pos = _read_token(data, pos, p, "scale")
    try:
        width, height = int(w_tok), int(h_tok)
    except ValueError:
        raise SceneFormatError(p, f"bad PFM size {w_tok!r} x {h_tok!r}") from None
    if width <= 0 or height <= 0:
        raise SceneFormatError(p, f"bad PFM size {width} x {height}")
    try:
        scale = float(s_tok)
    except ValueError:
        raise SceneFormatError(p, f"bad PFM scale {s_tok!r}") from None
    if scale == 0 or not math.isfinite(scale):
        raise SceneFormatError(p, f"bad PFM scale {scale} (must be finite and non-zero)")
    endian = "<" if scale < 0 else ">"
    expected = width * height * channels * 4
    payload = data[pos:]
    if len(payload) < expected:
        raise SceneFormatError(
            p,
            f"truncated PFM data: {len(payload)} bytes, expected {expected} "
            f"for {width} x {height} x {channels}",
        )
    arr = np.frombuffer(payload[:expected], dtype=endian + "f4").astype(np.float32)
    shape = (height, width, 3) if channels == 3 else (height, width)
    return np.ascontiguousarray(np.flipud(arr.reshape(shape)))


def write_pfm(path: PathLike, array: np.ndarray) -> None:
    """Write ``(H, W)`` or ``(H, W, 3)`` (or ``(H, W, 1)``) as a little-endian float32 PFM.

    Example:
        >>> import numpy as np, tempfile, os
        >>> f = os.path.join(tempfile.mkdtemp(), "d.pfm")
        >>> write_pfm(f, np.ones((4, 5), np.float32))
        >>> read_pfm(f).shape
        (4, 5)
    """
    a = np.asarray(array, dtype=np.float32)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[..., 0]
    if not (a.ndim == 2 or (a.ndim == 3 and a.shape[2] == 3)):
        raise ValueError(f"write_pfm: array must be (H, W), (H, W, 1) or (H, W, 3), got {a.shape}")
    magic = b"PF" if a.ndim == 3 else b"Pf"
    h, w = a.shape[:2]
    header = magic + b"\n" + f"{w} {h}\n".encode() + b"-1\n"
    body = np.ascontiguousarray(np.flipud(a)).astype("<f4").tobytes()
    with atomic_write(path) as f:  # never leaves half a map behind
        f.write(header + body)
