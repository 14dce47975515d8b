"""The depth stage of ``atvsnet reconstruct --method classical``: the code before the speed-up
against the current defaults, timed interleaved in one run.

Run:  .venv/bin/python benchmarks/bench_depth_stage.py [--rounds 3] [--threads 1] [--scales 0.5 1.0]

The case is the issue's "castle size": one reference view and 4 sources at 640x480 (the
photos after ``--max-size 640``), 96 planes (reconstruct's default ``--num-planes``), float64
inputs (reconstruct reads its scene in float64), ``scale`` 0.5 (reconstruct's default) and
1.0. The scene is ``mvsgeom.synthetic.patches.default_scene`` (photo-textured planes and an
occluding card, exact depth for every view), so each variant's map is also scored against the
exact disparity: the share of pixels within one plane spacing and the mean error in plane
spacings.

Variants:

- ``before``: ``mvsgeom/core/classical.py`` and ``_costs.py`` as they were at ``--baseline``
  (a git commit), loaded from git into a temporary copy of ``mvsgeom/core`` (the rest of the
  core as it is now), called with the same arguments;
- ``dtype=None``: today's code in the inputs' dtype (float64), the old arithmetic;
- ``default``: today's defaults (float32 working dtype, chunk by ``CHUNK_VOXELS``).

Only ratios to ``before`` measured in the same run are printed (machines are shared and noisy;
see ``_util.interleaved``), plus the thread count and the CPU model.

``--reconstruct DIR``: the whole pipeline instead, ``atvsnet.pipelines.reconstruct`` with its
defaults on a rendered sample (``write_sample``, 12 photos at 480x640 unless ``--sample-size``),
once with ``before``'s ``classical_mvs`` and once with today's, alternating for ``--rounds``
rounds (each variant in its own output folder; structure from motion runs in the first round and
is kept after it, the depth maps are removed and recomputed every round): the per-stage seconds
of each run, the depth-stage ratio per round, how far today's maps are from ``before``'s, and
both fused clouds scored against the sample's exact points (accuracy and completeness at 1 % of
the extent, after the similarity of the camera centres, as ``tests/test_reconstruct.py``).
"""

from __future__ import annotations

import argparse
import atexit
import importlib
import os
import shutil
import subprocess
import sys
import tempfile

import torch

sys.path.insert(0, os.path.dirname(__file__))
import _util  # noqa: E402

from mvsgeom.core.classical import classical_mvs  # noqa: E402
from mvsgeom.synthetic import patches  # noqa: E402

ROOT = os.path.join(os.path.dirname(__file__), "..")
BASELINE = "a9fc4e8"  # the last commit before the depth-stage speed-up


def baseline_classical(commit: str):
    """``classical_mvs`` of ``commit``: its classical.py and _costs.py in a copy of today's core."""
    tmp = tempfile.mkdtemp(prefix="bench_depth_stage_")
    atexit.register(shutil.rmtree, tmp, True)
    pkg = os.path.join(tmp, "_baseline_core")
    shutil.copytree(os.path.join(ROOT, "mvsgeom", "core"), pkg)
    for name in ("classical.py", "_costs.py"):
        text = subprocess.run(
            ["git", "show", f"{commit}:mvsgeom/core/{name}"],
            cwd=ROOT,
            check=True,
            capture_output=True,
            text=True,
        ).stdout
        with open(os.path.join(pkg, name), "w") as f:
            f.write(text)
    sys.path.insert(0, tmp)
    return importlib.import_module("_baseline_core.classical").classical_mvs


def cpu_model() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
    except OSError:
        return "?"
    fields = dict(line.split(":", 1) for line in out.splitlines() if ":" in line)
    name = fields.get("Model name", "?").strip()
    flags = fields.get("Flags", "")
    extra = [f for f in ("avx512f", "avx512_bf16", "amx_bf16") if f in flags.split()]
    return f"{name}, {fields.get('CPU(s)', '?').strip()} CPUs, {' '.join(extra)}"


def score_cloud(sample, out) -> dict[str, float]:
    """Accuracy and completeness at 1 % of the extent of ``out/fused.ply`` against the sample's exact
    points, after the similarity of the registered camera centres (as tests/test_reconstruct.py)."""
    import json
    from pathlib import Path

    from kornia.geometry.linalg import inverse_transformation

    import mvsgeom
    from mvsgeom.io import read_mvsnet_cameras, read_ply

    gt = torch.as_tensor(read_ply(Path(sample) / "gt_points.ply")[0], dtype=torch.float64)
    extent = float((gt.max(0).values - gt.min(0).values).norm())
    rec = read_mvsnet_cameras(Path(out) / "scene", dtype=torch.float64)
    names = json.loads((Path(out) / "scene" / "names.json").read_text())
    truth = read_mvsnet_cameras(Path(sample) / "scene", dtype=torch.float64)
    idx = [int(Path(names[n]).stem.split("_")[1]) for n in rec.names]
    centre = lambda T: inverse_transformation(T)[:, :3, 3]  # noqa: E731
    sim = mvsgeom.similarity_align(centre(rec.cam_T_world), centre(truth.cam_T_world[idx]))
    pts = sim.apply(torch.as_tensor(read_ply(Path(out) / "fused.ply")[0], dtype=torch.float64))
    tau = 0.01 * extent
    m = mvsgeom.pointcloud_metrics(pts, gt, (tau,))[tau]
    return {"points": len(pts), "accuracy": m["accuracy"], "completeness": m["completeness"]}


def reconstruct_side_by_side(root: str, before, rounds: int, size: tuple[int, int]) -> None:
    from pathlib import Path

    import mvsgeom
    from atvsnet.pipelines.predictions import read_predictions
    from atvsnet.pipelines.reconstruct import reconstruct
    from atvsnet.pipelines.sample import write_sample
    from mvsgeom.io import read_mvsnet_cameras

    root = Path(root)
    if not (root / "sample" / "photos").is_dir():
        write_sample(root / "sample", views=12, height=size[0], width=size[1])
    today = mvsgeom.classical_mvs
    variants = {"before": before, "default": today}
    seconds: dict[str, list[dict]] = {k: [] for k in variants}
    for r in range(rounds):
        for label, fn in variants.items():
            out = root / label
            for sub in ("depth", "confidence"):
                shutil.rmtree(out / sub, ignore_errors=True)
            mvsgeom.classical_mvs = fn  # reconstruct calls mvsgeom.classical_mvs
            try:
                summary = reconstruct(
                    root / "sample" / "photos", out, progress=False, threads=torch.get_num_threads()
                )
            finally:
                mvsgeom.classical_mvs = today
            seconds[label].append(summary["seconds"])
            print(f"  round {r} {label:8s} seconds {summary['seconds']}, {summary['fused']} ")
        ratio = seconds["before"][-1]["depth"] / seconds["default"][-1]["depth"]
        print(f"  round {r}: depth stage before / default = {ratio:.2f}x")
    names = list(read_mvsnet_cameras(root / "default" / "scene").names)
    a, _ = read_predictions(root / "before", names)
    b, _ = read_predictions(root / "default", names)
    both = (a > 0) & (b > 0)
    rel = ((a - b).abs() / a.clamp_min(1e-12))[both]
    print(
        f"  maps: {int(both.sum())} pixels with an estimate in both ({int((a > 0).sum())} before, "
        f"{int((b > 0).sum())} default); |depth - before| / depth: median {float(rel.median()):.1e}, "
        f"share < 1e-4 {float((rel < 1e-4).double().mean()):.4f}, < 1e-3 "
        f"{float((rel < 1e-3).double().mean()):.4f}"
    )
    for label in variants:
        m = score_cloud(root / "sample", root / label)
        print(
            f"  {label:8s} fused cloud: {m['points']} points, accuracy {m['accuracy']:.4f}, "
            f"completeness {m['completeness']:.4f} at 1 % of the extent"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1, help="torch.set_num_threads")
    ap.add_argument("--scales", type=float, nargs="+", default=[0.5, 1.0])
    ap.add_argument("--planes", type=int, default=96)
    ap.add_argument("--baseline", default=BASELINE, help="git commit of the code before")
    ap.add_argument("--reconstruct", metavar="DIR", help="time the whole pipeline in DIR instead")
    ap.add_argument("--sample-size", default="480x640", help="HxW of --reconstruct's sample")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    before = baseline_classical(args.baseline)
    if args.reconstruct:
        size = tuple(int(v) for v in args.sample_size.split("x"))
        print(
            f"machine: {cpu_model()}; torch {torch.__version__}, threads={torch.get_num_threads()}"
        )
        print(
            f"reconstruct with its defaults, 12 photos {size[0]}x{size[1]}; baseline {args.baseline}"
        )
        reconstruct_side_by_side(args.reconstruct, before, args.rounds, size)
        return

    V, H, W, D = 5, 480, 640, args.planes
    s = patches.default_scene(V, H, W, dtype=torch.float64)
    planes = torch.linspace(1 / 7, 1 / 2.5, D, dtype=torch.float64)
    inputs = (s["images"], s["K"], s["cam_T_world"], planes)
    exact = 1 / s["depth"][:1]
    step = float(planes[1] - planes[0])
    print(f"machine: {cpu_model()}; torch {torch.__version__}, threads={torch.get_num_threads()}")
    print(f"case: 1 reference + {V - 1} sources, {W}x{H} float64, D={D}; baseline {args.baseline}")
    for scale in args.scales:
        fns = {
            "before": lambda: before(*inputs, scale=scale),
            "dtype=None": lambda: classical_mvs(*inputs, scale=scale, dtype=None),
            "default": lambda: classical_mvs(*inputs, scale=scale),
        }
        t = _util.interleaved(fns, rounds=args.rounds, warmup=0)
        h, w = round(H * scale), round(W * scale)
        print(f"\nscale {scale} (sweep at {w}x{h}), median of {args.rounds} interleaved rounds:")
        print(f"  {'variant':12s} {'speed-up':>8s} {'within 1 plane':>15s} {'mean error':>11s}")
        ref = None
        for label, fn in fns.items():
            disp, _ = fn()
            err = (disp - exact).abs() / step
            if ref is None:
                ref = disp
            print(
                f"  {label:12s} {t['before'] / t[label]:7.2f}x {float((err < 1).double().mean()):15.4f} "
                f"{float(err.mean()):8.4f} pl  (max |map - before| {float((disp - ref).abs().max()) / step:.1e} pl)"
            )


if __name__ == "__main__":
    main()
