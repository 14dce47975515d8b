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
"""

from __future__ import annotations

import argparse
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1, help="torch.set_num_threads")
    ap.add_argument("--scales", type=float, nargs="+", default=[0.5, 1.0])
    ap.add_argument("--planes", type=int, default=96)
    ap.add_argument("--baseline", default=BASELINE, help="git commit of the code before")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    before = baseline_classical(args.baseline)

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
