"""Per-view depth predictions on disk, and their fusion into one coloured point cloud.

The layout that ``atvsnet predict`` and ``atvsnet reconstruct`` write: ``DIR/depth/NAME.pfm`` and
``DIR/confidence/NAME.pfm`` per reference view ``NAME``, at the scene's image size, and optionally
``DIR/depth/NAME.json``, the map's *record*: how it was made (method, checkpoint, settings, the
inputs' fingerprints; any JSON object the writer chooses). A map with a record is only reused, and
only fused, where the record is the one asked for: :func:`has_prediction` and
:func:`read_predictions` take ``record=``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import json

import torch

from mvsgeom import FUSION_PRESETS, FusedCloud, Scene, fuse_depth_maps, splat_points
from mvsgeom.io import PathLike, read_scene, atomic_write, read_pfm, write_pfm, write_ply, write_png

__all__ = [
    "write_prediction",
    "has_prediction",
    "prediction_record",
    "read_predictions",
    "fuse_predictions",
    "fusion_thresholds",
    "fuse_folder",
    "PREDICTION_FILES",
]

#: the files of one view's prediction, under the folder (NAME is the view's name)
PREDICTION_FILES = ("depth/{}.pfm", "confidence/{}.pfm", "depth/{}.json")


def _record_path(folder: PathLike, name: str) -> Path:
    return Path(folder) / "depth" / f"{name}.json"


def write_prediction(
    folder: PathLike,
    name: str,
    depth: torch.Tensor,
    confidence: torch.Tensor,
    *,
    record: dict[str, Any] | None = None,
) -> None:
    """Write ``(H, W)`` maps as ``folder/depth/NAME.pfm`` and ``folder/confidence/NAME.pfm`` (float32,
    atomically), and ``record`` as ``folder/depth/NAME.json``. An older record goes first and the new
    one is written last, so maps cut off half-way are never taken for the new ones.

    Example:
        >>> import tempfile
        >>> d = tempfile.mkdtemp()
        >>> write_prediction(d, "v0", torch.full((4, 6), 2.0), torch.ones(4, 6), record={"method": "x"})
        >>> has_prediction(d, "v0"), has_prediction(d, "v0", record={"method": "y"}), prediction_record(d, "v0")
        (True, False, {'method': 'x'})
        >>> read_predictions(d, ["v0"], record={"method": "x"})[0].shape
        torch.Size([1, 1, 4, 6])
    """
    _record_path(folder, name).unlink(missing_ok=True)
    for sub, x in (("depth", depth), ("confidence", confidence)):
        (Path(folder) / sub).mkdir(parents=True, exist_ok=True)
        write_pfm(Path(folder) / sub / f"{name}.pfm", x.detach().float().cpu().numpy())
    if record is not None:
        with atomic_write(_record_path(folder, name)) as f:
            f.write((json.dumps(record, sort_keys=True, indent=1) + "\n").encode())


def prediction_record(folder: PathLike, name: str) -> dict[str, Any] | None:
    """The record of view ``name``'s maps (None: none, or not a JSON object)."""
    path = _record_path(folder, name)
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return record if isinstance(record, dict) else None


def _same(record: dict[str, Any], wanted: dict[str, Any]) -> bool:
    return json.loads(json.dumps(record)) == json.loads(
        json.dumps(wanted)
    )  # JSON values (tuples = lists)


def has_prediction(folder: PathLike, name: str, *, record: dict[str, Any] | None = None) -> bool:
    """Whether both maps of view ``name`` are in ``folder`` (and, given ``record``, were made as it says)."""
    if not all((Path(folder) / sub / f"{name}.pfm").is_file() for sub in ("depth", "confidence")):
        return False
    if record is None:
        return True
    found = prediction_record(folder, name)
    return found is not None and _same(found, record)


def _differences(found: dict[str, Any] | None, wanted: dict[str, Any]) -> str:
    if found is None:
        return "no record of how it was made"
    keys = sorted(
        k for k in set(found) | set(wanted) if not _same({k: found.get(k)}, {k: wanted.get(k)})
    )
    return ", ".join(f"{k} {found.get(k)!r} (wanted {wanted.get(k)!r})" for k in keys[:3]) + (
        " ..." if len(keys) > 3 else ""
    )


def read_predictions(
    folder: PathLike,
    names: Sequence[str],
    *,
    size: tuple[int, int] | None = None,
    record: dict[str, Any] | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The depths and confidences ``(V, 1, H, W)`` (float32) of views ``names``; a missing confidence
    file reads as ones. ``size``: the ``(H, W)`` every map must have; ``record``: the record every
    map must have (else ValueError naming the file: maps made differently are never mixed)."""
    folder = Path(folder)
    depths, confs = [], []
    for n in names:
        if record is not None and not has_prediction(folder, n, record=record):
            raise ValueError(
                f"{folder / 'depth' / (n + '.pfm')}: made differently from the other maps "
                f"({_differences(prediction_record(folder, n), record)}); recompute it"
            )
        d = torch.from_numpy(read_pfm(folder / "depth" / f"{n}.pfm").copy())
        if size is not None and tuple(d.shape) != tuple(size):
            raise ValueError(
                f"{folder / 'depth' / (n + '.pfm')}: {tuple(d.shape)} but the scene's images are {size}"
            )
        c = folder / "confidence" / f"{n}.pfm"
        depths.append(d[None])
        confs.append(
            torch.from_numpy(read_pfm(c).copy())[None] if c.exists() else torch.ones_like(d)[None]
        )
    return torch.stack(depths), torch.stack(confs)


def fuse_predictions(
    scene: Scene,
    folder: PathLike,
    ply: PathLike,
    *,
    preview: PathLike | None = None,
    binary: bool = True,
    record: dict[str, Any] | None = None,
    **thresholds: Any,
) -> FusedCloud:
    """Fuse the predictions in ``folder`` of every view of ``scene`` (by ``scene.names``) into ``ply``;
    given ``record``, every map must carry it (:func:`read_predictions`).

    ``mvsgeom.fuse_depth_maps`` in float64 with ``thresholds``, coloured by the scene's images;
    ``preview``: also a PNG of view 0's image beside the cloud splatted into its camera
    (``mvsgeom.splat_points``).

    Example:
        >>> import tempfile
        >>> from mvsgeom.synthetic import synthetic_scene
        >>> s = synthetic_scene(0, views=3, height=24, width=32, natural_textures=0, dtype=torch.float64)
        >>> d = Path(tempfile.mkdtemp())
        >>> for i, name in enumerate(s.names):
        ...     write_prediction(d, name, s.depth[i, 0], torch.ones(24, 32))
        >>> cloud = fuse_predictions(s, d, d / "fused.ply", preview=d / "preview.png")
        >>> len(cloud) > 0, (d / "preview.png").is_file()
        (True, True)
    """
    depths, confs = read_predictions(folder, scene.names, size=scene.size, record=record)
    images = scene.images.double()
    cloud = fuse_depth_maps(
        depths.double(),
        scene.K.double(),
        scene.cam_T_world.double(),
        confidence=confs.double(),
        images=images,
        **thresholds,
    )
    Path(ply).parent.mkdir(parents=True, exist_ok=True)
    write_ply(ply, cloud.points, cloud.colors, binary=binary)
    if preview is not None:
        img, _ = splat_points(
            cloud.points,
            cloud.colors,
            scene.K[0].double(),
            scene.cam_T_world[0].double(),
            scene.size,
        )
        write_png(preview, torch.cat([images[0], img], -1))
    return cloud


def fusion_thresholds(
    preset: str = "default", base: dict[str, Any] | None = None, **overrides: Any
) -> dict[str, Any]:
    """The fusion thresholds: ``mvsgeom.FUSION_PRESETS[preset]``, then ``base`` (a command's own
    defaults), then every override that is not ``None`` (the one preset merge).

    Example:
        >>> fusion_thresholds("default", {"conf_threshold": 0.0}, min_consistent=None)["conf_threshold"]
        0.0
    """
    if preset not in FUSION_PRESETS:
        raise ValueError(f"--preset must be one of {sorted(FUSION_PRESETS)}, got {preset!r}")
    given = {k: v for k, v in overrides.items() if v is not None}
    return {**FUSION_PRESETS[preset], **(base or {}), **given}


def fuse_folder(
    pred: PathLike,
    scene: PathLike,
    out: PathLike,
    *,
    format: str = "auto",
    preset: str = "default",
    ascii: bool = False,
    **overrides: Any,
) -> tuple[FusedCloud, dict[str, Any], list[str]]:
    """``atvsnet fuse``: the maps ``atvsnet predict`` wrote to ``pred`` for the views of ``scene``,
    fused into the PLY ``out`` with the thresholds of ``preset`` and ``overrides``
    (:func:`fusion_thresholds`); returns the cloud, the thresholds and the views fused."""
    names = sorted(p.stem for p in (Path(pred) / "depth").glob("*.pfm"))
    if not names:
        raise FileNotFoundError(f"--pred {pred}: no depth/*.pfm (run atvsnet predict first)")
    views = read_scene(scene, format=format, views=names, load_depth=False)
    th = fusion_thresholds(preset, **overrides)
    return fuse_predictions(views, pred, out, binary=not ascii, **th), th, names
