"""Before / after test-time adaptation of a checkpoint on the real scenes (docs/training.md).

    OMP_NUM_THREADS=2 PYTHONPATH=. python benchmarks/bench_adapt.py --steps 40 --lr 3e-4 --bf16 \
        --demon-pairs ../shared/data/demon-pairs

Per scene: the shipped model's metrics (``mvsgeom.depth_metrics`` at the input size, every view
with ground truth once the reference, as ``atvsnet evaluate``), then ``atvsnet.adapt.adapt_scene``
with the given budget (the loss never sees the ground truth), then the adapted model's metrics,
the time taken and the self-supervised loss at the first / last step. Scenes: the demon pairs
(``--planes demon_gt``, network at 96x128) and the Middlebury Motorcycle pair (its camera range:
pixel disparities 0..64, network at 128x192).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import torch

import mvsgeom
from atvsnet.adapt import adapt_scene
from mvsgeom.io import read_middlebury_motorcycle, read_scene
from atvsnet.predict import predict_scene
from mvsgeom import select_nearest
from atvsnet.checkpoint import load_pretrained

ROOT = Path(__file__).resolve().parents[1]
KEYS = ("L1_rel", "inlier_3", "inlier_10")


def metrics(model, scene, *, size, protocol, num_planes):
    rows = []
    for ref in range(scene.num_views):
        if scene.depth is None or not bool((scene.depth[ref] > 0).any()):
            continue
        sample = scene.select([ref] + select_nearest(scene.num_views, ref, 1, scene.pair_scores))
        p = predict_scene(model, sample, num_planes=num_planes, size=size, protocol=protocol)
        gt = sample.depth[:1].float()
        m = mvsgeom.depth_metrics(p.depth, gt, torch.isfinite(gt) & (gt > 0))
        rows.append({k: float(m[k][0]) for k in KEYS})
    return {k: sum(r[k] for r in rows) / len(rows) for k in KEYS}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--max-seconds", type=float, default=300.0)
    ap.add_argument("--lr", type=float, default=3e-4)
    ap.add_argument("--trainable", default="all")
    ap.add_argument("--bf16", action="store_true", help="adapt under bfloat16 autocast")
    ap.add_argument("--scenes", default="mvs_test_00000,sun3d_train_00000,motorcycle")
    ap.add_argument("--demon-pairs", type=Path,
                    default=Path(os.environ.get("MVSGEOM_SHARED", ROOT.parent / "shared")) / "data" / "demon-pairs")
    ap.add_argument("--out", default=None, help="write the records as JSON here")
    args = ap.parse_args()
    model = load_pretrained()
    D = model.config.num_planes
    DEMON = args.demon_pairs
    records = []
    for name in args.scenes.split(","):
        if name == "motorcycle":
            scene, size, protocol = read_middlebury_motorcycle(), (128, 192), "camera"
        else:
            if not (DEMON / name).is_dir():
                print(f"{name}: skipped (no {DEMON / name})")
                continue
            scene, size, protocol = read_scene(DEMON / name), (96, 128), "demon_gt"
        before = metrics(model, scene, size=size, protocol=protocol, num_planes=D)
        t0 = time.perf_counter()
        r = adapt_scene(model, scene, steps=args.steps, max_seconds=args.max_seconds, views=2, size=size,
                        protocol=protocol, trainable=args.trainable, lr=args.lr, bf16=args.bf16,
                        progress=False)
        seconds = time.perf_counter() - t0
        after = metrics(r.model, scene, size=size, protocol=protocol, num_planes=D)
        rec = {"scene": name, "size": list(size), "steps": r.steps, "bf16": args.bf16, "seconds": round(seconds, 1),
               "loss_first": r.history[0]["loss"] if r.history else None,
               "loss_last": r.history[-1]["loss"] if r.history else None,
               "before": before, "after": after,
               "L1_rel_change_pct": 100 * (after["L1_rel"] - before["L1_rel"]) / before["L1_rel"]}
        records.append(rec)
        print(f"{name:18s} {size[0]}x{size[1]} steps {r.steps:3d} {seconds:6.1f} s  loss {rec['loss_first']:.4f} -> "
              f"{rec['loss_last']:.4f}  L1_rel {before['L1_rel']:.4f} -> {after['L1_rel']:.4f} "
              f"({rec['L1_rel_change_pct']:+.1f} %)  inlier_3 {before['inlier_3']:.2f} -> {after['inlier_3']:.2f}",
              flush=True)
    if args.out:
        Path(args.out).write_text(json.dumps({"options": vars(args), "records": records}, indent=2, default=str) + "\n")


if __name__ == "__main__":
    main()
