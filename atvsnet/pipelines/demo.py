"""``atvsnet demo --out DIR``: the shipped model on fresh synthetic scenes, as a picture and numbers."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from atvsnet.pipelines.checkpoint import checkpoint_name, load_model, training_planes
from atvsnet.pipelines.distributed import select_device
from atvsnet.pipelines.evaluate import TABLE, eval_source, evaluate
from atvsnet.pipelines.options import DemoOptions
from atvsnet.pipelines.rundir import write_json
from mvsgeom.io import depth_panel

__all__ = ["run_demo"]


def run_demo(out: str | Path, *, views: int = 2, **settings: Any) -> dict[str, Any]:
    """Predict scenes ``start ..`` of the synthetic *test* split (never seen in training) at the
    model's training size and write ``out/panel.png`` (per scene the reference, GT and predicted
    inverse depth, relative depth error) and ``out/metrics.json`` (atomically: the model and the
    GT-median constant per scene and averaged, with the protocol); returns the metrics.
    ``settings`` are :class:`DemoOptions` fields (``checkpoint``, ``scenes``, ``start``,
    ``device``, ``precision``, ``progress``)."""
    t0 = time.perf_counter()
    o = DemoOptions(out=str(out), **settings)
    checkpoint, scenes, start, progress, precision = (
        checkpoint_name(o.checkpoint),
        o.scenes,
        o.start,
        o.progress,
        o.precision,
    )
    device = str(select_device(o.device))
    model, config, ckpt = load_model(checkpoint)
    train = ckpt.get("train") or {}  # the scenes are rendered at the model's training size
    source, size, synth = eval_source(
        "synthetic",
        views=views,
        size=(train.get("height", 64), train.get("width", 96)),
        start=start,
    )
    num_planes = int(training_planes(ckpt, config))
    rows: list[dict[str, Any]] = []
    res = evaluate(
        model.to(device),
        source,
        count=scenes,
        num_planes=num_planes,
        device=device,
        progress=progress,
        precision=precision,
        keep=rows,
    )
    med = evaluate(None, source, count=scenes, baseline="median", progress=False)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    depth_panel(rows, out / "panel.png")
    result = {
        "model": {k: res.mean[k] for k in TABLE},
        "median_baseline": {k: med.mean[k] for k in TABLE},
        "protocol": {
            "checkpoint": str(checkpoint),
            "data": f"synthetic test split, scene indices {start}..{start + scenes - 1}",
            "synthetic_options": synth,
            "views": views,
            "size": list(size),
            "num_planes": num_planes,
            "plane_range": "exact GT inverse-depth min..max of the reference (the scene's disparity_range)",
            "mask": "valid GT and prediction",
            "compared_at": "the rendered size",
            "precision": precision,
            "median_baseline": "constant depth = median of the valid GT (knows the scale)",
        },
        "per_scene": [
            {
                "source": r["source"],
                "model": {k: r[k] for k in TABLE},
                "median_baseline": {k: c[k] for k in TABLE},
            }
            for r, c in zip(res.per_image, med.per_image)
        ],
        "seconds": time.perf_counter() - t0,
    }
    write_json(result, out / "metrics.json")
    return result
