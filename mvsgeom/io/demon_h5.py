"""DeMoN test / train h5 files (optional extra: h5py, lz4; webp decoding through Pillow).

Layout: ``/<sequence>/frames/t0/v0, v1, ...``, each view a group with

* ``image``: webp bytes (int8 / uint8 dataset);
* ``depth``: lz4 block of float16 ``(H, W)``, attribute ``extents = (H, W)`` and
  ``depth_metric`` = ``camera_z`` (z depth) or ``ray_length`` (converted to z here);
* ``camera``: 17 float64 ``fx fy skew cx cy r11 r21 r31 r12 r22 r32 r13 r23 r33 tx ty tz`` (K in
  pixels, R column-major, world to camera).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from ..core.camera import pixel_rays
from ..core.scene import Scene
from ._common import (
    PathLike,
    SceneFormatError,
    as_tensor,
    check_intrinsics,
    check_pose,
    clean_depth,
)
from ._common import decode_image_bytes, require_extra, require_file, stack_images

__all__ = ["read_demon_h5", "list_demon_h5_sequences", "write_demon_h5_view", "is_demon_h5"]


def is_demon_h5(path: Path) -> bool:
    return path.is_file() and path.suffix.lower() in (".h5", ".hdf5")


def _open(path: PathLike):
    p = require_file(path, "h5 file")
    h5py = require_extra("h5py", "reading DeMoN h5 files")
    try:
        return h5py.File(p, "r")
    except OSError as exc:
        raise SceneFormatError(p, f"unreadable or truncated h5 file ({exc})") from None


def list_demon_h5_sequences(path: PathLike) -> list[str]:
    """Names of the sequences (top-level groups with ``frames/t0``) of a DeMoN h5 file."""
    with _open(path) as f:
        return sorted(k for k in f.keys() if f"{k}/frames/t0" in f)


def _view(group, where: str, path: Path, dtype: torch.dtype):
    lz4_block = require_extra("lz4.block", "reading DeMoN h5 depth")
    for key in ("image", "depth", "camera"):
        if key not in group:
            raise SceneFormatError(path, f"{where}: missing dataset '{key}'")
    image = decode_image_bytes(group["image"][()].tobytes(), f"{path}:{where}/image", dtype=dtype)
    cam = np.asarray(group["camera"][()], dtype=np.float64).ravel()
    if cam.size != 17:
        raise SceneFormatError(path, f"{where}/camera: expected 17 numbers, got {cam.size}")
    K = np.array([[cam[0], cam[2], cam[3]], [0.0, cam[1], cam[4]], [0.0, 0.0, 1.0]])
    check_intrinsics(K, path, f"{where}/camera intrinsic")
    T = np.eye(4)
    T[:3, :3] = cam[5:14].reshape(3, 3, order="F")
    T[:3, 3] = cam[14:17]
    check_pose(T, path, f"{where}/camera extrinsic")
    ds = group["depth"]
    if "extents" not in ds.attrs:
        raise SceneFormatError(path, f"{where}/depth: missing 'extents' attribute")
    h, w = (int(v) for v in np.asarray(ds.attrs["extents"]).ravel()[:2])
    try:
        raw = lz4_block.decompress(ds[()].tobytes(), uncompressed_size=2 * h * w)
    except Exception as exc:  # lz4 raises its own LZ4BlockError
        raise SceneFormatError(path, f"{where}/depth: corrupt lz4 data ({exc})") from None
    if len(raw) != 2 * h * w:
        raise SceneFormatError(path, f"{where}/depth: {len(raw)} bytes for extents {h} x {w}")
    depth = torch.from_numpy(np.frombuffer(raw, dtype=np.float16).astype(np.float64).reshape(h, w))
    metric = ds.attrs.get("depth_metric", b"camera_z")
    metric = metric.decode() if isinstance(metric, bytes) else str(metric)
    Kt = as_tensor(K, torch.float64)
    if metric == "ray_length":
        # z = r / |K^-1 (x, y, 1)|
        depth = depth / pixel_rays(Kt[None], h, w)[0].norm(dim=-1).reshape(h, w)
    elif metric != "camera_z":
        raise SceneFormatError(path, f"{where}/depth: unknown depth_metric {metric!r}")
    if tuple(image.shape[-2:]) != (h, w):
        raise SceneFormatError(
            path, f"{where}: image is {tuple(image.shape[-2:])}, depth extents {(h, w)}"
        )
    return image, Kt.to(dtype), as_tensor(T, dtype), clean_depth(depth.to(dtype))[None]


def read_demon_h5(
    path: PathLike,
    *,
    sequence: str | int = 0,
    views: Sequence[int] | None = None,
    load_depth: bool = True,
    dtype: torch.dtype = torch.float32,
) -> Scene:
    """One sequence of a DeMoN h5 file.

    Args:
        path: the ``.h5`` file.
        sequence: sequence name, or index into :func:`list_demon_h5_sequences`.
        views: view indices (``v0`` = 0, ...), default all views of frame ``t0``.
        load_depth: keep the depth maps.
        dtype: floating dtype.

    Raises:
        SceneFormatError: missing file / sequence / dataset, corrupt data.
        MissingExtraError: h5py or lz4 is not installed.
    """
    p = Path(path)
    with _open(p) as f:
        if isinstance(sequence, int):
            seqs = sorted(k for k in f.keys() if f"{k}/frames/t0" in f)
            if not 0 <= sequence < len(seqs):
                raise SceneFormatError(
                    p, f"sequence index {sequence} out of range ({len(seqs)} sequences)"
                )
            sequence = seqs[sequence]
        base = f"{sequence}/frames/t0"
        if base not in f:
            raise SceneFormatError(p, f"no group '/{base}'")
        frame = f[base]
        names = sorted(
            (k for k in frame.keys() if k.startswith("v") and k[1:].isdigit()),
            key=lambda k: int(k[1:]),
        )
        if not names:
            raise SceneFormatError(p, f"'/{base}' has no views v0, v1, ...")
        idx = list(range(len(names))) if views is None else [int(v) for v in views]
        for i in idx:
            if not 0 <= i < len(names):
                raise SceneFormatError(
                    p, f"view index {i} out of range for {len(names)} views of {sequence}"
                )
        parts = [_view(frame[names[i]], f"/{base}/{names[i]}", p, dtype) for i in idx]
    images = stack_images([q[0] for q in parts], p)
    return Scene(
        images,
        torch.stack([q[1] for q in parts]),
        torch.stack([q[2] for q in parts]),
        depth=torch.stack([q[3] for q in parts]) if load_depth else None,
        names=tuple(names[i] for i in idx),
        source=f"{p}:{sequence}",
    )


def write_demon_h5_view(
    group,
    image: torch.Tensor,
    depth: torch.Tensor,
    K: torch.Tensor,
    cam_T_world: torch.Tensor,
    *,
    depth_metric: str = "camera_z",
) -> None:
    """Write one view (``(3, H, W)`` image, ``(H, W)`` depth) into an open h5 group (tests, conversion).

    The image is stored as lossless webp; the depth as lz4-compressed float16.
    """
    import io

    from PIL import Image

    lz4_block = require_extra("lz4.block", "writing DeMoN h5 depth")
    a = (
        image.detach()
        .cpu()
        .double()
        .clamp(0, 1)
        .mul(255)
        .round()
        .to(torch.uint8)
        .permute(1, 2, 0)
        .numpy()
    )
    buf = io.BytesIO()
    Image.fromarray(a).save(buf, format="WEBP", lossless=True)
    group.create_dataset("image", data=np.frombuffer(buf.getvalue(), dtype=np.int8))
    d16 = depth.detach().cpu().numpy().astype(np.float16)
    ds = group.create_dataset(
        "depth",
        data=np.frombuffer(lz4_block.compress(d16.tobytes(), store_size=False), dtype=np.int8),
    )
    ds.attrs["extents"] = np.array(d16.shape, dtype=np.int32)
    ds.attrs["depth_metric"] = np.bytes_(depth_metric)
    Kn = K.detach().cpu().double().numpy()
    Tn = cam_T_world.detach().cpu().double().numpy()
    R = Tn[:3, :3]
    group.create_dataset(
        "camera",
        data=np.array(
            [Kn[0, 0], Kn[1, 1], Kn[0, 1], Kn[0, 2], Kn[1, 2], *R.ravel(order="F"), *Tn[:3, 3]],
            dtype=np.float64,
        ),
    )
