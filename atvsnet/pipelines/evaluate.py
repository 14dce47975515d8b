"""Evaluation (``atvsnet evaluate``; the protocol in ``docs/cli.md``): ``mvsgeom.depth_metrics``
of the network or a baseline (``median``, ``untrained``) per reference view and averaged."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import torch
from tqdm.auto import tqdm

import mvsgeom
from atvsnet.pipelines import rundir
from atvsnet.pipelines.data import network_size, open_source
from atvsnet.nn.model import ATVSNet
from atvsnet.pipelines.predict import predict_scene

TABLE = mvsgeom.METRIC_NAMES  # L1, L1_inv, L1_rel, sc_inv, inlier_1, inlier_3, inlier_5, inlier_10
BASELINES = ("model", "median", "untrained")
SYNTHETIC_SPLIT_SIZE = (64, 96)  # the synthetic test split's render size, unless --size
# The real-data protocol (docs/training.md, "Protocol"): the HoloLens walk's frames as ``frames=`` slices
# (positions in name order). Training reads ``train``; every choice (checkpoint, blend, size, planes,
# loss weights) is made on ``dev`` (plus the DeMoN pairs); ``test`` (plus Middlebury Motorcycle) is
# reported once and never chosen on. Contiguous parts, so that they see different places.
HOLOLENS_SPLITS = {"train": "0:260", "dev": "260:316", "test": "316:373"}

__all__ = [
    "TABLE",
    "BASELINES",
    "HOLOLENS_SPLITS",
    "EvalResult",
    "eval_source",
    "evaluate",
    "median_depth",
    "format_table",
    "write_json",
]


@dataclasses.dataclass
class EvalResult:
    """Per-image and mean metrics, and the protocol they were computed under."""

    mean: dict[str, float]
    per_image: list[dict[str, Any]]
    protocol: dict[str, Any]

    def to_json(self) -> dict[str, Any]:
        """The JSON document: the Table 1 keys at the top level, then the rest."""
        return {
            **{k: self.mean[k] for k in TABLE},
            "mean": self.mean,
            "count": len(self.per_image),
            "evaluated": sum(1 for r in self.per_image if r["valid_pixels"] > 0),
            "protocol": self.protocol,
            "per_image": self.per_image,
        }


def median_depth(gt_depth: torch.Tensor) -> torch.Tensor:
    """The oracle-constant baseline: every pixel at the median valid GT depth (0 if none)."""
    ok = mvsgeom.usable(gt_depth) & (gt_depth < 1e10)
    if not bool(ok.any()):
        return torch.zeros_like(gt_depth)
    return torch.full_like(gt_depth, float(gt_depth[ok].median()))


def eval_source(
    spec: str,
    *,
    views: int,
    size: tuple[int, int] | None = None,
    start: int = 0,
    synthetic: dict[str, Any] | None = None,
    read: dict[str, Any] | None = None,
):
    """``(source, size, synthetic options)``: ``atvsnet.pipelines.data.open_source(spec)`` in a
    fixed order; ``synthetic`` is the test split, the same scenes for every model: default style,
    natural textures off, at ``SYNTHETIC_SPLIT_SIZE`` (unless ``size``), updated by ``synthetic``.

    Example:
        >>> source, size, options = eval_source("synthetic", views=2)
        >>> size, options, source.scene(0).images.shape
        ((64, 96), {'natural_textures': 0.0}, torch.Size([2, 3, 64, 96]))
    """
    spec = "synthetic:test" if spec == "synthetic" else spec
    synthetic = {"natural_textures": 0.0, **(synthetic or {})}
    if size is None and spec.startswith("synthetic"):
        size = SYNTHETIC_SPLIT_SIZE
    return (
        open_source(
            spec,
            views=views,
            size=size,
            start=start,
            shuffle=False,
            synthetic_options=synthetic,
            read_options=read,
        ),
        size,
        synthetic,
    )


def evaluate(
    model: ATVSNet | None,
    source,
    *,
    count: int | None = None,
    baseline: str = "model",
    num_planes: int | None = None,
    size: tuple[int, int] | None = None,
    protocol: str = "camera",
    device: torch.device | str = "cpu",
    progress: bool = True,
    describe: dict[str, Any] | None = None,
    precision: str = "auto",
    keep: list | None = None,
) -> EvalResult:
    """:class:`EvalResult` of ``model`` (eval mode, on ``device``; unused for ``"median"``) or a
    baseline on the first ``count`` samples of ``source`` (default all; an endless source needs
    it). ``num_planes``, ``size``, ``protocol``, ``device``, ``precision`` as
    ``atvsnet.pipelines.predict.predict_scene``;
    ``describe``: more protocol entries to record (checkpoint, data spec, ...); ``keep``: a list
    that receives ``{"image", "gt", "pred"}`` (reference image, GT and predicted depth) per sample."""
    mvsgeom.check_choice("--baseline", baseline, BASELINES)
    if count is None:
        try:
            count = len(source)
        except TypeError:
            raise ValueError("evaluate: an endless (synthetic) source needs a --count") from None
    if size is not None and baseline != "median":
        network_size(size, size)  # a bad --size fails here, before any progress bar
    rows: list[dict[str, Any]] = []
    net_sizes, names = set(), list(TABLE)
    for i in tqdm(range(count), desc=f"evaluate ({baseline})", unit="view", disable=not progress):
        scene = source.scene(i)
        if scene.depth is None:
            raise ValueError(f"evaluate: sample {i} ({scene.source}) has no ground-truth depth")
        gt = scene.depth[:1].float()  # (1, 1, H, W)
        if baseline == "median":
            pred, rng = (
                median_depth(gt),
                mvsgeom.with_plane_range(scene, protocol).disparity_range[0].tolist(),
            )
        else:
            p = predict_scene(
                model,
                scene,
                num_planes=num_planes,
                size=size,
                protocol=protocol,
                device=device,
                precision=precision,
            )
            pred, rng = p.depth, list(p.disparity_range)
            net_sizes.add(p.network_size)
        if keep is not None:
            keep.append({"image": scene.images[0].float(), "gt": gt[0, 0], "pred": pred[0, 0]})
        m = mvsgeom.depth_metrics(pred, gt, mvsgeom.usable(gt))
        names = list(m)
        rows.append(
            {
                "index": i,
                "source": str(scene.source),
                "reference": scene.names[0],
                "input_size": list(scene.size),
                "disparity_range": [float(rng[0]), float(rng[1])],
                **{k: float(v[0]) for k, v in m.items()},
            }
        )
    valid = [r for r in rows if r["valid_pixels"] > 0]
    mean = {k: (sum(r[k] for r in valid) / len(valid) if valid else math.nan) for k in names}
    proto = {
        "baseline": baseline,
        "input_sizes": [list(s) for s in sorted({tuple(r["input_size"]) for r in rows})],
        "network_sizes": [list(s) for s in sorted(net_sizes)],
        "compared_at": "input size (network disparity resized back bilinearly)",
        "num_planes": None if baseline == "median" else int(num_planes or model.config.num_planes),
        "plane_protocol": protocol,
        "precision": precision,
        "mask": "finite 0 < gt < 1e10 and 0 < pred < 1e10; images without valid pixels left out of the means",
        "images": len(rows),
        "images_with_valid_pixels": len(valid),
        **(describe or {}),
    }
    return EvalResult(mean, rows, proto)


def format_table(result: EvalResult, *, per_image: bool = True, title: str | None = None) -> str:
    """The metrics as a text table (one row per image, then the mean) with the protocol above."""
    p = result.protocol

    def sizes(hw: list) -> str:  # [[64, 96], [32, 48]] -> "64x96, 32x48"
        return (
            ", ".join(f"{h}x{w}" for h, w in hw[:3]) + (", ..." if len(hw) > 3 else "")
            if hw
            else "-"
        )

    header = f"{'image':<28}" + "".join(f"{k:>10}" for k in TABLE)
    lines = [title] if title else []
    lines += [
        f"protocol: {p.get('baseline')} | data {p.get('data', '?')} | views {p.get('views', '?')} | input "
        f"{sizes(p['input_sizes'])} -> network {sizes(p['network_sizes'])} | compared at the input size | "
        f"D = {p['num_planes']} | planes '{p['plane_protocol']}' | mask: valid GT and prediction | "
        f"{p['images_with_valid_pixels']}/{p['images']} images",
        header,
        "-" * len(header),
    ]
    if per_image:
        for r in result.per_image:
            name = f"{Path(str(r['source'])).name}:{r['reference']}"[:27]
            lines.append(
                f"{name:<28}"
                + (
                    "  (no valid pixel)"
                    if r["valid_pixels"] == 0
                    else "".join(f"{r[k]:>10.4f}" for k in TABLE)
                )
            )
        lines.append("-" * len(header))
    return "\n".join([*lines, f"{'mean':<28}" + "".join(f"{result.mean[k]:>10.4f}" for k in TABLE)])


def write_json(result: EvalResult, path: str | Path) -> None:
    """Write :meth:`EvalResult.to_json` to ``path`` atomically (folders created)."""
    rundir.write_json(result.to_json(), path)
