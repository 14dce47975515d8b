"""classical_mvs against the naive floor (7x7 ZNCC winner-take-all at half resolution).

Run:  .venv/bin/python benchmarks/bench_classical.py [--rounds 3] [--skip-speed]

1. Real scenes: the two DeMoN pairs of ``shared/data/demon-pairs`` (640x480, 2 views, GT depth
   of view 0). Protocol: D = 128 planes uniform in disparity from the 10th percentile of the
   reference's GT inverse depth / 1.3 to its 90th percentile x 1.3 (the release's DeMoN test
   protocol: it uses GT at test time); ``mvsgeom.depth_metrics`` at full resolution on every
   pixel with GT (the dense maps score the same pixels); the consistency-checked variant
   scores only the pixels it keeps (its density is printed).
2. Speed: an exact synthetic 5-view 960x640 scene, D = 128, float32: classical (default
   options) and the naive floor timed interleaved in one run, plus their accuracy in plane
   spacings against the exact disparity.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(__file__))
import _util  # noqa: E402

import mvsgeom  # noqa: E402
from mvsgeom.synthetic import patches  # noqa: E402
from mvsgeom.core.classical import NAIVE_ZNCC, classical_mvs  # noqa: E402

ROOT = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data", "demon-pairs")
SCENES = ("mvs_test_00000", "sun3d_train_00000")


def load_pair(name: str, root: str = ROOT, dtype=torch.float32) -> dict[str, torch.Tensor]:
    """``{"images" (2, 3, H, W) in [0, 1], "depth" (2, 1, H, W), "K" (2, 3, 3), "cam_T_world" (2, 4, 4)}``."""
    from PIL import Image

    folder = os.path.join(root, name)
    images = [
        np.asarray(Image.open(os.path.join(folder, f"{v}.jpg")).convert("RGB"), dtype=np.float32)
        / 255
        for v in ("0000", "0001")
    ]
    depth = [np.load(os.path.join(folder, f"{v}.npy")) for v in ("0000", "0001")]
    K = np.loadtxt(os.path.join(folder, "cam.txt")).reshape(3, 3)
    poses = np.loadtxt(os.path.join(folder, "poses.txt")).reshape(-1, 3, 4)
    T = np.tile(np.eye(4), (2, 1, 1))
    T[:, :3, :] = poses[:2]
    d = np.stack(depth)[:, None]
    d = np.where(np.isfinite(d) & (d > 0), d, 0)
    return {
        "images": torch.from_numpy(np.stack(images)).permute(0, 3, 1, 2).to(dtype),
        "depth": torch.from_numpy(d).to(dtype),
        "K": torch.from_numpy(np.stack([K, K])).to(dtype),
        "cam_T_world": torch.from_numpy(T).to(dtype),
    }


def gt_planes(depth: torch.Tensor, num: int = 128) -> torch.Tensor:
    """The release's DeMoN protocol: disparities from the 10th percentile of the reference's GT
    inverse depth / 1.3 to its 90th percentile x 1.3, ``num`` planes uniform in disparity."""
    inv = 1 / depth[depth > 0].double()
    lo = torch.quantile(inv, 0.1) / 1.3
    hi = torch.quantile(inv, 0.9) * 1.3
    return torch.linspace(float(lo), float(hi), num, dtype=depth.dtype)


VARIANTS = {
    "naive floor (7x7 ZNCC WTA, 1/2 res)": dict(NAIVE_ZNCC),
    "classical (default)": {},
    "classical + consistency check": dict(consistency=True),
}
COLUMNS = ("L1", "L1_inv", "L1_rel", "sc_inv", "inlier_1", "inlier_3", "inlier_5", "inlier_10")


def real_scenes() -> None:
    if not os.path.isdir(ROOT):
        print(f"(skipped: {ROOT} not found)")
        return
    for name in SCENES:
        p = load_pair(name)
        planes = gt_planes(p["depth"][0], 128)
        gt = p["depth"][:1]
        print(
            f"\n{name}: 2 views 640x480, planes {float(planes[0]):.4f}..{float(planes[-1]):.4f} (1/m), D=128"
        )
        print(
            f"  {'method':38s} {'time':>6s} {'density':>7s} "
            + " ".join(f"{c:>9s}" for c in COLUMNS)
        )
        rows = {}
        for label, kw in VARIANTS.items():
            t0 = time.perf_counter()
            disp, _ = classical_mvs(p["images"], p["K"], p["cam_T_world"], planes, **kw)
            dt = time.perf_counter() - t0
            depth = torch.where(disp > 0, 1 / disp.clamp_min(1e-12), torch.zeros_like(disp))
            m = {k: float(v[0]) for k, v in mvsgeom.depth_metrics(depth, gt).items()}
            rows[label] = m
            dens = float((disp > 0).float().mean())
            print(
                f"  {label:38s} {dt:5.1f}s {dens:7.3f} " + " ".join(f"{m[c]:9.4f}" for c in COLUMNS)
            )
        n, c = rows["naive floor (7x7 ZNCC WTA, 1/2 res)"], rows["classical (default)"]
        print(
            "  classical / naive:  "
            + "  ".join(f"{k} x{c[k] / n[k]:.2f}" for k in ("L1", "L1_inv", "L1_rel", "sc_inv"))
        )


def speed(rounds: int) -> None:
    V, H, W, D = 5, 640, 960, 128
    s = patches.default_scene(V, H, W, dtype=torch.float32)
    planes = torch.linspace(1 / 7, 1 / 2.5, D)
    args = (s["images"], s["K"], s["cam_T_world"], planes)
    print(f"\nspeed: {V} views {W}x{H} float32, D={D}, threads={torch.get_num_threads()}")
    t = _util.interleaved(
        {
            "classical (default, 1/2 res)": lambda: classical_mvs(*args),
            "naive floor": lambda: classical_mvs(*args, **NAIVE_ZNCC),
        },
        rounds=rounds,
        warmup=0,
    )
    gt = 1 / s["depth"][:1]
    step = planes[1] - planes[0]
    for label, kw in (("classical (default, 1/2 res)", {}), ("naive floor", NAIVE_ZNCC)):
        disp, _ = classical_mvs(*args, **kw)
        err = (disp - gt).abs() / step
        within = float((err < 1).float().mean())
        print(
            f"  {label:30s} {t[label]:6.2f} s   within 1 plane {within:.4f}, "
            f"mean error {float(err.mean()):.3f} planes"
        )
    print(f"  classical / naive time = {t['classical (default, 1/2 res)'] / t['naive floor']:.2f}")

    # the sweep inside classical_mvs against mvsgeom.plane_sweep (same values; the bounds test
    # may differ for samples within ~1e-3 px of the image border)
    from mvsgeom.core import _costs

    h, w = H // 2, W // 2
    grey = torch.randn(1, 1, h, w)
    Kh = mvsgeom.scale_intrinsics(s["K"][:2], 0.5)
    T = mvsgeom.relative_pose(s["cam_T_world"][:1], s["cam_T_world"][1:2])
    sweep = _costs.GreySweep(grey[0], Kh[:1], Kh[1:2], T, (h, w))
    a, ma = sweep(planes[:32])
    b, mb = mvsgeom.plane_sweep(grey, planes[None, :32], Kh[:1], Kh[1:2], T)
    both = ma & mb[0]
    differ = int((ma != mb[0]).sum())
    same = bool(torch.equal(a[:, both], b[0][:, both]))
    ts = _util.interleaved(
        {
            "plane_sweep": lambda: mvsgeom.plane_sweep(grey, planes[None, :32], Kh[:1], Kh[1:2], T),
            "GreySweep": lambda: sweep(planes[:32]),
        },
        rounds=5,
    )
    print(
        f"\n  one source, 1 channel, {w}x{h}, 32 planes: plane_sweep {ts['plane_sweep'] * 1e3:.0f} ms, "
        f"the classical sweep {ts['GreySweep'] * 1e3:.0f} ms (x{ts['plane_sweep'] / ts['GreySweep']:.1f} faster); "
        f"values identical where both valid: {same}; validity differs at {differ} of {ma.numel()} samples (border ties)"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--skip-speed", action="store_true")
    args = ap.parse_args()
    print(f"threads={torch.get_num_threads()}")
    real_scenes()
    if not args.skip_speed:
        speed(args.rounds)


if __name__ == "__main__":
    main()
