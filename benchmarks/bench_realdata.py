"""Real-data evaluation: every method under ONE protocol, paper Table 1 metrics (docs/training.md).

Run:  OMP_NUM_THREADS=1 PYTHONPATH=. .venv/bin/python benchmarks/bench_realdata.py \
          [--count 20] [--size default|input|HxW] [--max-side N] [--synthetic-size 64x96] [--threads 1]
          [--checkpoint NAME] [--methods shipped,untrained,median,classical,classical+check]

Rows (methods), each on exactly the same samples, planes and resolution:

* ``shipped``: ``atvsnet.load_pretrained()`` (or ``--checkpoint``);
* ``previous``: with ``--previous NAME``, a second checkpoint (the former default), run exactly as
  the shipped one (same size, D and planes);
* ``adapted`` (only when named in ``--methods``): the shipped model adapted to each whole scene
  first (``atvsnet.pipelines.adapt.adapt_scene``: self-supervised, plus the pseudo-label term with
  ``--pseudo-weight``; the loss never sees the GT) within ``--adapt-seconds`` / ``--adapt-steps``
  a scene, then run as ``shipped``. A scene: one DeMoN pair, the Motorcycle pair, all frames of a
  HoloLens part. The peak resident memory of the process is printed with each adaptation;
* ``untrained``: the same config with fresh weights (``torch.manual_seed(--seed)``);
* ``median``: a constant depth equal to the median of the reference's valid GT (an oracle for
  the scale);
* ``classical``: ``mvsgeom.classical_mvs`` with its default options;
* ``classical+check``: the same with ``consistency=True`` (the pixels it drops have no estimate
  and are not scored: its *density*, the share of valid-GT pixels it keeps, is printed).

Data sets (columns of the run; one table each):

* the synthetic **test** split (``synthetic_seed("test", i)``, i < ``--count``), rendered at
  ``--synthetic-size`` in the default style without natural textures (``SYNTHETIC_SPLIT``, the
  split ``tiny-synthetic`` was trained and measured on, whatever the checkpoint trained on), V = 2;
* the shared DeMoN pairs (``--demon-pairs``), every view with GT once the reference, V = 2;
* the Middlebury 2014 *Motorcycle* pair scikit-image ships, if a reader is importable (left view
  the reference; the right one has no GT), else the row is skipped with the reason;
* ``hololens-dev`` / ``hololens-test``: the shared HoloLens walk (``--hololens``), the frames of
  ``atvsnet.pipelines.evaluate.HOLOLENS_SPLITS``, every ``--every``-th frame the reference, its source the
  best-scoring frame of the same part (``mvsgeom.view_selection_scores_from_depth``), V = 2, the
  sensor depth the GT. Its ``camera`` range is the reader's: the frame's sensor-depth 1 % / 99 %
  quantiles times 0.75 / 1.25.

Which sets are dev and which test (docs/training.md, "Protocol"): DeMoN pairs and hololens-dev are
the dev split (every choice is made on them); Motorcycle and hololens-test the test split.

Protocol (the same for every row):

* **planes**: ``D`` (``--num-planes``, default as the CLI: the checkpoint's training D) planes
  uniform in disparity over the range of the plane protocol ``--planes``. The default ``auto`` is the CLI's default
  (``camera``: the range the scene's files give) where that range does not come from the GT
  (Motorcycle: a 0..64 px stereo search range), and otherwise ``demon_gt`` (GT inverse-depth 10th
  percentile / 1.3 .. 90th x 1.3, the DeMoN test protocol): never GT-tight. (The synthetic
  scenes' own ``camera`` range *is* the exact GT min..max, and the DeMoN pairs have none.)
* **resolution**: the networks run at ``--size`` for the real scenes: by default the CLI's
  default, each image scaled down to the shipped model's ``config.max_side`` (``--max-side``
  sets it, e.g. for a training checkpoint, which has none) and rounded to multiples of 32;
  ``input``: the image's own size rounded to multiples of 32; or a fixed ``HxW``. Synthetic
  scenes run at their render size; ``classical_mvs`` processes at the same height (``scale = min(1, h / H)``)
  and every estimate is brought back to the input size (bilinear) and compared there against
  the GT at the input size;
* **metrics**: ``mvsgeom.depth_metrics`` per reference image on pixels with valid GT and a valid
  estimate, then averaged over images (inliers in percent).
"""

from __future__ import annotations

import argparse
import json
import dataclasses
import os
import sys
import resource
import time
from pathlib import Path

import torch

import mvsgeom
from atvsnet import weights
from atvsnet.pipelines.adapt import adapt_scene
from atvsnet.pipelines.checkpoint import (
    load_checkpoint,
    load_model,
    load_pretrained,
    training_planes,
)
from atvsnet.pipelines.evaluate import HOLOLENS_SPLITS, TABLE, median_depth
from atvsnet.pipelines.data import network_size, open_source, parse_size
from atvsnet.nn.model import ATVSNet
from atvsnet.pipelines.predict import predict_scene
from mvsgeom import planes_from_range, select_nearest, with_plane_range
from mvsgeom.io import read_hololens_cameras, read_middlebury_motorcycle, read_scene

ROOT = Path(__file__).resolve().parents[1]
# the shared real data (../shared/data beside the repository, or $MVSGEOM_SHARED/data)
DATA = Path(os.environ.get("MVSGEOM_SHARED", ROOT.parent / "shared")) / "data"
METHODS = ("shipped", "adapted", "previous", "untrained", "median", "classical", "classical+check")
SYNTHETIC_SPLIT = {
    "natural_textures": 0.0
}  # the synthetic test split's renderer options (default style)


def choose_protocol(scene, requested: str) -> str:
    """The plane protocol of one sample under ``--planes requested`` (see the module docstring)."""
    if requested != "auto":
        return requested
    if scene.disparity_range is not None and not str(scene.source).startswith("synthetic"):
        return "camera"
    return "demon_gt"


def run_method(method: str, models: dict, scene, *, D: int, net_hw, protocol: str):
    """``(pred_depth (1, 1, H, W), disparity_range)`` of ``method`` on one sample."""
    gt = scene.depth[:1].float()
    ranged = with_plane_range(scene, protocol)
    rng = ranged.disparity_range[0]
    if method == "median":
        return median_depth(gt), rng
    if method in ("shipped", "adapted", "previous", "untrained"):
        model = models[method][str(scene.source)] if method == "adapted" else models[method]
        p = predict_scene(model, scene, num_planes=D, size=net_hw, protocol=protocol)
        return p.depth, rng
    H = scene.size[0]
    planes = planes_from_range(rng.double(), D)[0].to(scene.images.dtype)
    scale = min(1.0, net_hw[0] / H)  # classical_mvs does not upsample
    disp, _ = mvsgeom.classical_mvs(
        ranged.images,
        ranged.K,
        ranged.cam_T_world,
        planes,
        scale=scale,
        consistency=method == "classical+check",
    )
    ok = disp > 0
    return torch.where(
        ok, 1 / torch.where(ok, disp, torch.ones_like(disp)), torch.zeros_like(disp)
    ).float(), rng


def samples_of_scene(scene):
    """Every view with GT once the reference, its best (or nearest) other view the source."""
    for ref in range(scene.num_views):
        if scene.depth is None or not bool((scene.depth[ref] > 0).any()):
            continue
        yield scene.select([ref] + select_nearest(scene.num_views, ref, 1, scene.pair_scores))


def hololens_samples(path: Path, part: str, every: int):
    """The 2-view samples of one HoloLens part (module docstring)."""
    cams = read_hololens_cameras(path, frames=HOLOLENS_SPLITS[part])
    for ref in range(0, cams.num_views, every):
        src = select_nearest(cams.num_views, ref, 1, cams.pair_scores)
        yield read_scene(path, format="hololens", frames=HOLOLENS_SPLITS[part], views=[ref, *src])


def adapt_groups(
    groups: dict, models: dict, adapt: dict, *, D: int, net_hw, planes: str
) -> tuple[dict, dict]:
    """The ``adapted`` row's models: ``adapt_scene`` of the shipped model on each whole scene of
    ``groups`` (source -> Scene; the loss never sees the ground truth), at the network size of its
    samples. Returns (source -> model, source -> record with seconds, steps and the process's peak
    resident memory so far)."""
    out, records = {}, {}
    for source, scene in groups.items():
        protocol = choose_protocol(scene, planes)
        hw = net_hw or network_size(scene.size, max_side=models["shipped"].config.max_side)
        t0 = time.perf_counter()
        res = adapt_scene(
            models["shipped"],
            scene,
            size=hw,
            num_planes=D,
            protocol=protocol,
            progress=False,
            **adapt,
        )
        out[source] = res.model.eval()
        records[source] = {
            "seconds": time.perf_counter() - t0,
            "steps": len(res.history),
            "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20,
            "loss_first": res.history[0]["loss"],
            "loss_last": res.history[-1]["loss"],
        }
        print(f"  adapted on {Path(source).name}: {records[source]}", flush=True)
    return out, records


def evaluate_set(
    name: str,
    samples,
    models,
    *,
    D: int,
    net_hw,
    planes: str,
    methods=METHODS,
    groups: dict | None = None,
    adapt: dict | None = None,
) -> dict:
    """Mean metrics per method over ``samples`` (a list of 2-view scenes), plus density and time;
    with ``adapted`` among ``methods``, first :func:`adapt_groups` on ``groups``."""
    rows = {m: [] for m in methods}
    seconds = {m: 0.0 for m in methods}
    protocols = set()
    adapted = {}
    if "adapted" in methods:
        models = dict(models)
        models["adapted"], adapted = adapt_groups(
            groups, models, adapt, D=D, net_hw=net_hw, planes=planes
        )
    for scene in samples:
        gt = scene.depth[:1].float()
        valid = torch.isfinite(gt) & (gt > 0) & (gt < 1e10)
        protocol = choose_protocol(scene, planes)
        protocols.add(protocol)
        hw = net_hw or network_size(scene.size, max_side=models["shipped"].config.max_side)
        for m in methods:
            t0 = time.perf_counter()
            pred, _ = run_method(m, models, scene, D=D, net_hw=hw, protocol=protocol)
            seconds[m] += time.perf_counter() - t0
            met = mvsgeom.depth_metrics(pred, gt, valid)
            r = {k: float(v[0]) for k, v in met.items()}
            r["density"] = 100 * r["valid_pixels"] / max(int(valid.sum()), 1)
            r["image"] = (
                f"{Path(str(scene.source)).name} view {scene.names[0] if scene.names else 0}"
            )
            rows[m].append(r)
    out = {}
    for m, rs in rows.items():
        ok = [r for r in rs if r["valid_pixels"] > 0]
        mean = {
            k: sum(r[k] for r in ok) / len(ok) if ok else float("nan") for k in (*TABLE, "density")
        }
        out[m] = {**mean, "images": len(rs), "scored": len(ok), "seconds": seconds[m]}
    return {
        "name": name,
        "methods": out,
        "protocols": sorted(protocols),
        "images": len(samples),
        "per_image": rows,
        "adaptation": adapted,
    }


PER_IMAGE = ("shipped", "adapted", "previous", "untrained", "median", "classical")


def per_image_table(results: list[dict], labels: dict, methods=PER_IMAGE) -> str:
    methods = [m for m in methods if m in results[0]["per_image"]]
    """One row per real reference image: L1_rel / inlier_3 of each method, and whether the shipped
    model beats both the GT-median constant and the untrained network on both metrics."""
    lines = [
        "| image | "
        + " | ".join(f"{labels[m].split(' (')[0]} L1_rel / inlier_3" for m in methods)
        + " | shipped beats constant and untrained on both |",
        "|---" * (len(methods) + 2) + "|",
    ]
    for r in results:
        for i in range(r["images"]):
            row = {m: r["per_image"][m][i] for m in methods}
            beats = all(
                row["shipped"]["L1_rel"] < row[b]["L1_rel"]
                and row["shipped"]["inlier_3"] > row[b]["inlier_3"]
                for b in ("median", "untrained")
            )
            lines.append(
                f"| {r['name'].split(' (')[0]}: {row['shipped']['image']} | "
                + " | ".join(f"{row[m]['L1_rel']:.4f} / {row[m]['inlier_3']:.2f}" for m in methods)
                + f" | {'yes' if beats else 'NO'} |"
            )
    return "\n".join(lines)


def pooled(results: list[dict], methods) -> dict:
    """Mean L1_rel and inlier_3 per method over every image of ``results`` (each image once)."""
    out = {}
    for m in methods:
        rs = [x for r in results for x in r["per_image"][m] if x["valid_pixels"] > 0]
        out[m] = (
            {k: sum(x[k] for x in rs) / len(rs) for k in ("L1_rel", "inlier_3")} if rs else None
        )
    return out


def describe_size(size, max_side) -> str:
    if size is not None:
        return f"{size[0]}x{size[1]}"
    return (
        "the input size (multiples of 32)"
        if max_side is None
        else f"longer side {max_side} (multiples of 32)"
    )


def report(result: dict, labels: dict) -> dict:
    """Print one data set's table (as soon as it is done) and return it."""
    print(
        f"\n{result['name']}: plane protocol(s) {', '.join(result['protocols'])}; seconds per method: "
        + ", ".join(f"{m} {v['seconds']:.1f}" for m, v in result["methods"].items())
    )
    print(markdown(result, labels), flush=True)
    return result


def markdown(result: dict, labels: dict) -> str:
    head = "| " + result["name"] + " | " + " | ".join(TABLE) + " | density % |"
    lines = [head, "|---" * (len(TABLE) + 2) + "|"]
    for m, r in result["methods"].items():
        cells = [
            f"{r[k]:.4f}" if k in ("L1", "L1_inv", "L1_rel", "sc_inv") else f"{r[k]:.2f}"
            for k in TABLE
        ]
        lines.append(f"| {labels[m]} | " + " | ".join(cells) + f" | {r['density']:.1f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--checkpoint",
        default=None,
        help="checkpoint for the 'shipped' row (default load_pretrained())",
    )
    ap.add_argument("--count", type=int, default=20, help="synthetic test scenes (default 20)")
    ap.add_argument(
        "--size",
        default="default",
        help="network size HxW for the real scenes; 'default' (the CLI's "
        "default): each image scaled down to the shipped model's config.max_side (or --max-side), "
        "then rounded to multiples of 32; 'input': each image's own size rounded to multiples of 32",
    )
    ap.add_argument(
        "--max-side",
        type=int,
        default=None,
        help="set the shipped model's config.max_side (a "
        "training checkpoint has none) for --size default",
    )
    ap.add_argument(
        "--synthetic-size",
        default="64x96",
        help="render (and network) size of the synthetic scenes",
    )
    ap.add_argument("--num-planes", type=int, default=None, help="D (default: the shipped model's)")
    ap.add_argument(
        "--planes",
        default="auto",
        help="plane protocol: auto (default; see the docstring), camera, demon_gt, eth3d_sparse",
    )
    ap.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    ap.add_argument("--seed", type=int, default=0, help="init seed of the untrained network")
    ap.add_argument(
        "--demon-pairs",
        type=Path,
        default=DATA / "demon-pairs",
    )
    ap.add_argument(
        "--hololens",
        type=Path,
        default=DATA / "hololens-000",
    )
    ap.add_argument(
        "--every",
        type=int,
        default=4,
        help="hololens sets: every N-th frame the reference (default 4)",
    )
    ap.add_argument(
        "--sets",
        default="synthetic,demon,motorcycle",
        help="comma list of synthetic, demon, motorcycle, hololens-dev, hololens-test",
    )
    ap.add_argument("--json", type=Path, default=None, help="also write every table's numbers here")
    ap.add_argument(
        "--previous",
        default=None,
        help="a second checkpoint, row 'previous' (e.g. the former default "
        "tiny-synthetic), run exactly as the shipped one (same size, D, planes)",
    )
    ap.add_argument(
        "--methods",
        default=None,
        help=f"comma list of rows to run (default all of {','.join(METHODS)}; "
        "'previous' only with --previous; 'adapted' only when named: test-time adaptation of the shipped model "
        "on each whole scene, then evaluated as 'shipped'); the ablation runs 'shipped'",
    )
    ap.add_argument(
        "--adapt-seconds",
        type=float,
        default=300.0,
        help="row 'adapted': the time budget per scene "
        "(atvsnet.pipelines.adapt.adapt_scene's max_seconds; default 300)",
    )
    ap.add_argument(
        "--adapt-steps", type=int, default=10_000, help="row 'adapted': the step budget per scene"
    )
    ap.add_argument(
        "--pseudo-weight",
        type=float,
        default=0.0,
        help="row 'adapted': weight of the pseudo-label term",
    )
    ap.add_argument(
        "--adapt-views", type=int, default=2, help="row 'adapted': views per adaptation sample"
    )
    ap.add_argument(
        "--adapt-lr", type=float, default=3e-4, help="row 'adapted': Adam's learning rate"
    )
    args = ap.parse_args(argv)
    adapt = {
        "steps": args.adapt_steps,
        "max_seconds": args.adapt_seconds,
        "pseudo_weight": args.pseudo_weight,
        "views": args.adapt_views,
        "lr": args.adapt_lr,
    }
    methods = tuple(
        args.methods.split(",")
        if args.methods
        else [m for m in METHODS if (m != "previous" or args.previous) and m != "adapted"]
    )
    if "previous" in methods and not args.previous:
        ap.error("--methods previous needs --previous CHECKPOINT")
    if not set(methods) <= set(METHODS):
        ap.error(
            f"--methods: unknown {sorted(set(methods) - set(METHODS))}; known: {', '.join(METHODS)}"
        )
    if args.count < 0:
        ap.error(f"--count must be >= 0, got {args.count}")
    if args.planes == "gt_minmax":
        ap.error("--planes gt_minmax is GT-tight; this benchmark does not offer it")
    torch.set_num_threads(args.threads)
    size = None if args.size in ("input", "default") else parse_size(args.size)
    synth_size = parse_size(args.synthetic_size)

    if args.checkpoint:
        shipped, _, ckpt = load_model(args.checkpoint)
        ckpt_name = args.checkpoint
    else:
        shipped = load_pretrained()
        ckpt = load_checkpoint(weights.path(weights.DEFAULT))
        ckpt_name = f"load_pretrained(), {weights.DEFAULT}"
    if args.size == "input" or args.max_side is not None:
        shipped.config = dataclasses.replace(shipped.config, max_side=args.max_side)
    shipped.eval()
    torch.manual_seed(args.seed)
    untrained = ATVSNet(shipped.config).eval()
    models = {"shipped": shipped, "untrained": untrained}
    if args.previous:
        models["previous"] = load_model(args.previous)[0].eval()
    D = args.num_planes or training_planes(ckpt, shipped.config)  # as the CLI
    labels = {
        "shipped": f"shipped model ({ckpt_name})",
        "untrained": f"same network, untrained (seed {args.seed})",
        "previous": f"previous default ({args.previous})",
        "adapted": f"shipped, adapted ({args.adapt_seconds:g} s / {args.adapt_steps} steps a scene, "
        f"pseudo-weight {args.pseudo_weight:g}, V = {args.adapt_views})",
        "median": "constant depth = GT median",
        "classical": "classical_mvs",
        "classical+check": "classical_mvs + geometric check",
    }
    print(
        f"torch threads {torch.get_num_threads()} | D = {D} | planes {args.planes} | real scenes: network at "
        f"{describe_size(size, shipped.config.max_side)} | synthetic: "
        f"{args.count} test scenes at {synth_size[0]}x{synth_size[1]}, V = 2",
        flush=True,
    )

    results = []
    sets = args.sets.split(",")
    t0 = time.perf_counter()
    if "synthetic" in sets and args.count:
        src = open_source(
            "synthetic:test",
            views=2,
            size=synth_size,
            start=0,
            shuffle=False,
            synthetic_options=SYNTHETIC_SPLIT,
        )
        samples = [src.scene(i) for i in range(args.count)]
        results.append(
            report(
                evaluate_set(
                    f"synthetic test ({args.count})",
                    samples,
                    models,
                    D=D,
                    net_hw=synth_size,
                    planes=args.planes,
                    methods=methods,
                ),
                labels,
            )
        )
    if "demon" in sets:
        folders = (
            sorted(p for p in args.demon_pairs.glob("*") if p.is_dir())
            if args.demon_pairs.is_dir()
            else []
        )
        if not folders:
            print(f"DeMoN pairs: skipped (no scene folders in {args.demon_pairs})")
        else:
            scenes = {str(f): read_scene(f) for f in folders}
            samples = [s for sc in scenes.values() for s in samples_of_scene(sc)]
            results.append(
                report(
                    evaluate_set(
                        f"DeMoN pairs ({len(samples)} refs)",
                        samples,
                        models,
                        D=D,
                        net_hw=size,
                        planes=args.planes,
                        methods=methods,
                        groups=scenes,
                        adapt=adapt,
                    ),
                    labels,
                )
            )
    if "motorcycle" in sets:
        try:
            scene = read_middlebury_motorcycle()
        except (OSError, ValueError) as exc:
            print(f"Middlebury Motorcycle: skipped (reader failed: {exc})")
        else:
            samples = list(samples_of_scene(scene))
            results.append(
                report(
                    evaluate_set(
                        "Middlebury Motorcycle (left ref)",
                        samples,
                        models,
                        D=D,
                        net_hw=size,
                        planes=args.planes,
                        methods=methods,
                        groups={str(scene.source): scene},
                        adapt=adapt,
                    ),
                    labels,
                )
            )
    for part in ("dev", "test"):
        if f"hololens-{part}" not in sets:
            continue
        if not args.hololens.is_dir():
            print(f"HoloLens {part}: skipped (no folder {args.hololens})")
            continue
        samples = list(hololens_samples(args.hololens, part, args.every))
        walk = (
            {
                str(samples[0].source): read_scene(
                    args.hololens, format="hololens", frames=HOLOLENS_SPLITS[part]
                )
            }
            if "adapted" in methods
            else None
        )
        results.append(
            report(
                evaluate_set(
                    f"HoloLens {part} ({len(samples)} refs)",
                    samples,
                    models,
                    D=D,
                    net_hw=size,
                    planes=args.planes,
                    methods=methods,
                    groups=walk,
                    adapt=adapt,
                ),
                labels,
            )
        )
    real = [r for r in results if not r["name"].startswith("synthetic")]
    if real:
        if {"shipped", "untrained", "median", "classical"} <= set(methods):
            print("\nPer real image (same runs):")
            print(per_image_table(real, labels))
        mean = pooled(real, methods)
        n = sum(r["images"] for r in real)
        print(
            f"\nMean over the {n} real images: "
            + ", ".join(
                f"{m} L1_rel {v['L1_rel']:.4f} inlier_3 {v['inlier_3']:.2f}"
                for m, v in mean.items()
                if v
            )
            + (
                f" | shipped / classical L1_rel = {mean['shipped']['L1_rel'] / mean['classical']['L1_rel']:.2f}x"
                if {"shipped", "classical"} <= set(methods)
                else ""
            )
            + (
                f" | adapted / classical L1_rel = {mean['adapted']['L1_rel'] / mean['classical']['L1_rel']:.2f}x"
                if {"adapted", "classical"} <= set(methods)
                else ""
            )
        )
    print(f"\ntotal {time.perf_counter() - t0:.0f} s")
    if args.json is not None:
        args.json.write_text(
            json.dumps(
                {
                    "checkpoint": ckpt_name,
                    "D": D,
                    "size": args.size,
                    "max_side": shipped.config.max_side,
                    "adapt": adapt if "adapted" in methods else None,
                    "results": results,
                },
                indent=1,
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
