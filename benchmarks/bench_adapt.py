"""Before / after test-time adaptation of a checkpoint on the real scenes (docs/training.md).

    OMP_NUM_THREADS=2 PYTHONPATH=. python benchmarks/bench_adapt.py --steps 40 --lr 3e-4 --precision bf16 \
        --demon-pairs ../shared/data/demon-pairs

Per scene: the shipped model's metrics (``mvsgeom.depth_metrics`` at the input size, every view
with ground truth once the reference, as ``atvsnet evaluate``), then ``atvsnet.pipelines.adapt.adapt_scene``
with the given budget (the loss never sees the ground truth), then the adapted model's metrics,
the time taken and the self-supervised loss at the first / last step. Scenes: the demon pairs
(``--planes demon_gt``, network at 96x128) and the Middlebury Motorcycle pair (its camera range:
pixel disparities 0..64, network at 128x192).

``--synthetic N`` runs the same protocol on the first N synthetic test scenes instead
(``atvsnet.pipelines.data.open_source("synthetic:test")``, the shipped model's training options:
``natural_textures=0``, 64x96 = the network size, ``--synthetic-views`` views, planes ``camera``)
and prints the worst relative L1_rel change. ``--curve SCENE`` records, after every step of
that one scene's adaptation, the current model's metrics (the loss still never sees them) and
writes the per-step records to ``--out``; ``--plot PNG`` draws them (matplotlib, the ``plot``
extra); ``--replot JSON --plot PNG`` redraws a recorded curve.

    OMP_NUM_THREADS=1 PYTHONPATH=. python benchmarks/bench_adapt.py --synthetic 20 --steps 6 --precision bf16

``--size HxW`` sets the network size of the real scenes, ``--checkpoint`` the model to adapt.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import torch

import mvsgeom
from atvsnet.pipelines.adapt import adapt_scene
from mvsgeom.io import read_middlebury_motorcycle, read_scene
from atvsnet.pipelines.predict import predict_scene
from mvsgeom import select_nearest
from atvsnet.pipelines.checkpoint import load_model, load_pretrained
from atvsnet.pipelines.data import open_source, parse_size
from atvsnet.pipelines.precision import PRECISIONS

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


def plot_curve(rec, path: Path) -> None:
    """Self-supervised loss (and its photometric part) and L1_rel against the step, step 0 = before."""
    try:
        import matplotlib
    except ImportError:
        raise SystemExit("--plot needs matplotlib: pip install 'mvsgeom-atvsnet[plot]'") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    steps = [c["step"] for c in rec["curve"]]
    fig, ax = plt.subplots(figsize=(6.4, 3.8), dpi=120)
    ax.plot(
        steps,
        [c["loss"] for c in rec["curve"]],
        "o-",
        color="tab:blue",
        label="self-supervised loss",
    )
    ax.plot(
        steps,
        [c["photometric"] for c in rec["curve"]],
        "s--",
        color="tab:cyan",
        label="photometric term",
    )
    ax.set_xlabel("adaptation step (loss: at that step's input, before its update)")
    ax.set_ylabel("loss (no ground truth)")
    ax2 = ax.twinx()
    ax2.plot(
        [0] + steps,
        [rec["before"]["L1_rel"]] + [c["L1_rel"] for c in rec["curve"]],
        "^-",
        color="tab:red",
        label="L1_rel (after the step's update)",
    )
    ax2.set_ylabel("L1_rel vs ground truth", color="tab:red")
    ax.xaxis.set_major_locator(matplotlib.ticker.MaxNLocator(integer=True))
    lines = ax.get_lines() + ax2.get_lines()
    fig.legend(
        lines,
        [ln.get_label() for ln in lines],
        loc="lower center",
        ncol=3,
        fontsize=8,
        frameon=False,
    )
    ax.set_title(
        f"test-time adaptation on {rec['scene']} ({rec['size'][0]}x{rec['size'][1]}, lr {rec['lr']:g})",
        fontsize=9,
    )
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    print(f"wrote {path}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--max-seconds", type=float, default=300.0)
    ap.add_argument("--lr", type=float, default=3e-4)
    ap.add_argument("--trainable", default="all")
    ap.add_argument(
        "--precision",
        default="fp32",
        choices=list(PRECISIONS),
        help="the network's autocast while adapting (atvsnet.pipelines.precision; default fp32)",
    )
    ap.add_argument("--scenes", default="mvs_test_00000,sun3d_train_00000,motorcycle")
    ap.add_argument(
        "--demon-pairs",
        type=Path,
        default=Path(os.environ.get("MVSGEOM_SHARED", ROOT.parent / "shared"))
        / "data"
        / "demon-pairs",
    )
    ap.add_argument(
        "--synthetic",
        type=int,
        default=0,
        metavar="N",
        help="run on the first N synthetic test scenes instead of --scenes",
    )
    ap.add_argument("--synthetic-views", type=int, default=2, help="views of each synthetic scene")
    ap.add_argument("--views", type=int, default=2, help="views per adaptation sample V")
    ap.add_argument(
        "--curve",
        default=None,
        metavar="SCENE",
        help="one scene of --scenes (or 'synthetic:I'): record the metrics after every step",
    )
    ap.add_argument(
        "--plot", type=Path, default=None, help="with --curve: draw loss and L1_rel per step here"
    )
    ap.add_argument("--out", default=None, help="write the records as JSON here")
    ap.add_argument(
        "--loss-options",
        type=json.loads,
        default=None,
        metavar="JSON",
        help="mvsgeom.self_supervised_loss options, e.g. '{\"geometric_weight\": 2}'",
    )
    ap.add_argument(
        "--adapt-options",
        type=json.loads,
        default=None,
        metavar="JSON",
        help='atvsnet.pipelines.adapt.adapt_scene options, e.g. \'{"outlier_percentile": 90, "prior_weight": 0.3}\'',
    )
    ap.add_argument(
        "--synthetic-ids",
        default=None,
        metavar="I,J,...",
        help="with --synthetic N: only these scene indices (< N)",
    )
    ap.add_argument(
        "--size",
        default=None,
        metavar="HxW",
        help="network size of the real scenes (default: 96x128 for the demon pairs, 128x192 Motorcycle)",
    )
    ap.add_argument(
        "--checkpoint", default=None, help="the model to adapt (default load_pretrained())"
    )
    ap.add_argument(
        "--replot",
        type=Path,
        default=None,
        metavar="JSON",
        help="only draw --plot from a --curve run's --out JSON (no adaptation)",
    )
    args = ap.parse_args()
    if args.replot:
        plot_curve(json.loads(args.replot.read_text())["records"][0], args.plot)
        return
    model = load_pretrained() if args.checkpoint is None else load_model(args.checkpoint)[0].eval()
    real_size = None if args.size is None else parse_size(args.size)
    D = model.config.num_planes
    DEMON = args.demon_pairs
    records = []
    if args.synthetic:
        h, w = model_size = (64, 96)
        data = open_source(
            "synthetic:test",
            views=args.synthetic_views,
            size=model_size,
            synthetic_options={"natural_textures": 0},
        )
        jobs = [
            (f"synthetic:{i}", lambda i=i: data.scene(i), model_size, "camera")
            for i in range(args.synthetic)
        ]
        if args.synthetic_ids:
            wanted = {f"synthetic:{int(i)}" for i in args.synthetic_ids.split(",")}
            jobs = [j for j in jobs if j[0] in wanted]
    else:
        jobs = []
        for name in args.scenes.split(","):
            if name == "motorcycle":
                jobs.append((name, read_middlebury_motorcycle, real_size or (128, 192), "camera"))
            elif (DEMON / name).is_dir():
                jobs.append(
                    (
                        name,
                        lambda name=name: read_scene(DEMON / name),
                        real_size or (96, 128),
                        "demon_gt",
                    )
                )
            else:
                print(f"{name}: skipped (no {DEMON / name})")
    if args.curve:
        jobs = [j for j in jobs if j[0] == args.curve]
        if not jobs:
            raise SystemExit(f"--curve {args.curve}: not among the scenes of this run")
    for name, load, size, protocol in jobs:
        scene = load()
        before = metrics(model, scene, size=size, protocol=protocol, num_planes=D)
        curve = []

        def record(rec, adapted, scene=scene, size=size, protocol=protocol):
            with torch.no_grad():
                curve.append(
                    {**rec, **metrics(adapted, scene, size=size, protocol=protocol, num_planes=D)}
                )
            print(
                f"  step {rec['step']:3d} loss {rec['loss']:.4f} photometric {rec['photometric']:.4f} "
                f"L1_rel {curve[-1]['L1_rel']:.4f}",
                flush=True,
            )

        r = adapt_scene(
            model,
            scene,
            steps=args.steps,
            max_seconds=args.max_seconds,
            views=args.views,
            size=size,
            protocol=protocol,
            trainable=args.trainable,
            lr=args.lr,
            precision=args.precision,
            loss_options=args.loss_options,
            **(args.adapt_options or {}),
            progress=False,
            on_step=record if args.curve else None,
        )
        seconds = r.seconds
        after = metrics(r.model, scene, size=size, protocol=protocol, num_planes=D)
        rec = {
            "scene": name,
            "size": list(size),
            "lr": args.lr,
            "steps": r.steps,
            "precision": args.precision,
            "seconds": round(seconds, 1),
            "loss_first": r.history[0]["loss"] if r.history else None,
            "loss_last": r.history[-1]["loss"] if r.history else None,
            "before": before,
            "after": after,
            "curve": curve,
            "L1_rel_change_pct": 100 * (after["L1_rel"] - before["L1_rel"]) / before["L1_rel"],
        }
        records.append(rec)
        print(
            f"{name:18s} {size[0]}x{size[1]} steps {r.steps:3d} {seconds:6.1f} s  loss {rec['loss_first']:.4f} -> "
            f"{rec['loss_last']:.4f}  L1_rel {before['L1_rel']:.4f} -> {after['L1_rel']:.4f} "
            f"({rec['L1_rel_change_pct']:+.1f} %)  inlier_3 {before['inlier_3']:.2f} -> {after['inlier_3']:.2f}",
            flush=True,
        )
    if records and args.synthetic:
        worst = max(records, key=lambda r: r["L1_rel_change_pct"])
        better = sum(r["L1_rel_change_pct"] < 0 for r in records)
        mean_b = sum(r["before"]["L1_rel"] for r in records) / len(records)
        mean_a = sum(r["after"]["L1_rel"] for r in records) / len(records)
        print(
            f"{len(records)} synthetic test scenes: mean L1_rel {mean_b:.4f} -> {mean_a:.4f}; {better} improved; "
            f"worst change {worst['L1_rel_change_pct']:+.1f} % ({worst['scene']})",
            flush=True,
        )
    if args.curve and args.plot and records:
        plot_curve(records[0], args.plot)
    if args.out:
        Path(args.out).write_text(
            json.dumps({"options": vars(args), "records": records}, indent=2, default=str) + "\n"
        )


if __name__ == "__main__":
    main()
