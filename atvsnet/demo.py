"""``atvsnet demo --out DIR``: the shipped model on fresh synthetic scenes, as a picture and numbers.

Renders a few scenes of the synthetic *test* split (never seen in training) at the shipped
model's training size, predicts their depth with the shipped weights (``tiny-synthetic``), and
writes:

* ``DIR/panel.png``: one row per scene: reference image, ground-truth inverse depth, predicted
  inverse depth (same colour scale, Kornia ``turbo``), relative depth error ``|pred - gt| / gt``
  (``hot``, 0 .. 30 %: white = 30 % or more, grey = no estimate), with colour bars and a legend;
* ``DIR/metrics.json``: ``mvsgeom.depth_metrics`` per scene and averaged, for the model and for
  the oracle-constant baseline (every pixel at the GT median depth), with the protocol.

Runs in seconds on a CPU.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import torch

import mvsgeom
from atvsnet.evaluate import TABLE, median_depth
from atvsnet.predict import predict_scene
from mvsgeom.io import depth_panel

__all__ = ["run_demo"]


def run_demo(out: str | Path, *, checkpoint: str = "tiny-synthetic", scenes: int = 4, start: int = 0,
             views: int = 2, device: str = "cpu", progress: bool = True, precision: str = "auto") -> dict[str, Any]:
    """Write ``panel.png`` and ``metrics.json`` under ``out`` (see the module docstring)."""
    from tqdm.auto import tqdm

    from atvsnet.checkpoint import load_model
    from atvsnet.data import open_source

    t0 = time.perf_counter()
    model, config, ckpt = load_model(checkpoint)
    model.to(device)
    info = dict(ckpt.get("train") or {})
    size = (int(info.get("height", 64)), int(info.get("width", 96)))
    num_planes = int(info.get("num_planes") or config.num_planes)
    synth = {"natural_textures": 0.0, **dict(info.get("synthetic") or {})}
    source = open_source("synthetic:test", views=views, size=size, start=start, synthetic_options=synth)
    rows, per_scene = [], []
    for i in tqdm(range(scenes), desc="demo", unit="scene", disable=not progress):
        scene = source.scene(i)
        gt = scene.depth[:1].float()
        pred = predict_scene(model, scene, num_planes=num_planes, device=device, precision=precision)
        mask = gt > 0
        m_model = mvsgeom.depth_metrics(pred.depth, gt, mask)
        m_const = mvsgeom.depth_metrics(median_depth(gt), gt, mask)
        per_scene.append({"source": scene.source, "model": {k: float(m_model[k][0]) for k in TABLE},
                          "median_baseline": {k: float(m_const[k][0]) for k in TABLE}})
        rows.append({"image": scene.images[0].float(), "gt": gt[0, 0], "pred": pred.depth[0, 0]})
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    depth_panel(rows, out / "panel.png")

    def mean(key: str) -> dict[str, float]:
        return {k: sum(s[key][k] for s in per_scene) / len(per_scene) for k in TABLE}

    result = {
        "model": mean("model"),
        "median_baseline": mean("median_baseline"),
        "protocol": {
            "checkpoint": str(checkpoint), "data": f"synthetic test split, scene indices {start}..{start + scenes - 1}",
            "synthetic_options": synth, "views": views, "size": list(size), "num_planes": num_planes,
            "plane_range": "exact GT inverse-depth min..max of the reference (the scene's disparity_range)",
            "mask": "valid GT and prediction", "compared_at": "the rendered size", "precision": precision,
            "median_baseline": "constant depth = median of the valid GT (knows the scale)",
        },
        "per_scene": per_scene,
        "seconds": time.perf_counter() - t0,
    }
    (out / "metrics.json").write_text(json.dumps(result, indent=2) + "\n")
    return result
