"""Fusion, point-cloud scoring and PLY I/O at the paper's resolution, against plain baselines.

Run:  .venv/bin/python benchmarks/bench_fusion.py [--rounds 5] [--size 640x960] [--views 5]

Setting: an exact synthetic scene (a tilted textured plane and an occluding card, ray-traced
depth for every view, ``mvsgeom.patches.default_scene``), 5 views of 960x640, float32, CPU.
Timed interleaved, round by round, median per candidate:

* ``fuse_depth_maps`` (default thresholds, colours on);
* a plain back-projection of all V maps to world points (Kornia ``depth_to_3d_v2`` +
  ``transform_points``): the least work any fusion must do;
* one full-resolution ``plane_sweep`` of a 3-channel source over 32 planes: a small piece of
  the MVS pipeline whose output is being fused.

Then the quality of the filter on exact depth with 10 % injected outliers, and the cost of
``pointcloud_metrics`` on the millions of points this produces (KD-tree) against the torch
brute force on a subsample, and of ``write_ply`` / ``read_ply``.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

import torch
from kornia.geometry.depth import depth_to_3d_v2
from kornia.geometry.linalg import inverse_transformation, transform_points

sys.path.insert(0, os.path.dirname(__file__))
import _util  # noqa: E402

import mvsgeom  # noqa: E402
from mvsgeom.synthetic import patches  # noqa: E402
from mvsgeom.core.fusion import fuse_depth_maps  # noqa: E402
from mvsgeom.io import read_ply, write_ply  # noqa: E402
from mvsgeom.core.pointcloud import pointcloud_metrics  # noqa: E402


def backproject_all(depth, K, T):
    pts = []
    world_T_cam = inverse_transformation(T)
    for v in range(depth.shape[0]):
        cam = depth_to_3d_v2(depth[v], K[v : v + 1])[0]  # (H, W, 3)
        pts.append(transform_points(world_T_cam[v : v + 1], cam[depth[v, 0] > 0][None])[0])
    return torch.cat(pts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--size", default="640x960")
    ap.add_argument("--views", type=int, default=5)
    args = ap.parse_args()
    H, W = (int(x) for x in args.size.split("x"))
    V = args.views
    t0 = time.perf_counter()
    s = patches.default_scene(V, H, W, dtype=torch.float32)
    d, K, T, img = s["depth"], s["K"], s["cam_T_world"], s["images"]
    print(
        f"setting: {V} views {W}x{H} float32, threads={torch.get_num_threads()}, scene rendered "
        f"in {time.perf_counter() - t0:.1f} s"
    )

    src = img[1:2]
    src_T_ref = mvsgeom.relative_pose(T[:1], T[1:2])
    planes = torch.linspace(1 / 7, 1 / 2.5, 32)[None]
    t = _util.interleaved(
        {
            "fuse_depth_maps": lambda: fuse_depth_maps(d, K, T, images=img),
            "back-projection of all maps": lambda: backproject_all(d, K, T),
            "plane_sweep C=3 D=32 full res": lambda: mvsgeom.plane_sweep(
                src, planes, K[:1], K[1:2], src_T_ref
            ),
        },
        rounds=args.rounds,
    )
    base = t["fuse_depth_maps"]
    print("\ntime (median of interleaved rounds), ratio to fuse_depth_maps:")
    for k, v in t.items():
        print(f"  {k:32s} {v:7.3f} s   x{v / base:5.2f}")
    print(f"\n  fuse / back-projection        = {base / t['back-projection of all maps']:5.1f}")
    print(f"  fuse / plane_sweep (D=32)     = {base / t['plane_sweep C=3 D=32 full res']:5.2f}")

    # quality of the filter on exact depth with injected outliers
    g = torch.Generator().manual_seed(0)
    bad = (torch.rand(d.shape, generator=g) < 0.1) & (d > 0)
    sign = torch.where(torch.rand(d.shape, generator=g) < 0.5, -1.0, 1.0)
    noisy = torch.where(bad, d * (1 + sign * (0.05 + 0.35 * torch.rand(d.shape, generator=g))), d)
    clean = fuse_depth_maps(d, K, T)
    cloud = fuse_depth_maps(noisy, K, T, images=img)
    x, y = cloud.pixel.unbind(-1)
    survived = int(bad[cloud.view, 0, y, x].sum())
    dist = patches.plane_distance(cloud.points.double(), s["patches"])
    print(
        f"\nfilter on exact depth + 10 % outliers (5 %..40 % off), default thresholds (>= 2 of {V - 1} sources):"
    )
    print(
        f"  valid pixels {int((d > 0).sum())}, clean fused {len(clean)}, noisy fused "
        f"{len(cloud)} ({len(cloud) / len(clean):.3f} of clean)"
    )
    print(f"  injected outliers {int(bad.sum())}, surviving {survived}")
    print(
        f"  point-to-surface distance: max {dist.max():.4f}, 99th pct {dist.quantile(0.99):.4f} "
        f"(pixel footprint ~{4.5 / (0.9 * W):.4f})"
    )

    # ETH3D-style scoring of millions of points
    gt = backproject_all(d, K, T)
    t0 = time.perf_counter()
    m = pointcloud_metrics(cloud.points, gt, (0.002, 0.005, 0.01), backend="kdtree")
    t_kd = time.perf_counter() - t0
    sub = slice(None, None, 200)
    t0 = time.perf_counter()
    pointcloud_metrics(cloud.points[sub], gt[sub], (0.002, 0.005, 0.01), backend="kdtree")
    t_kd_sub = time.perf_counter() - t0
    t0 = time.perf_counter()
    pointcloud_metrics(cloud.points[sub], gt[sub], (0.002, 0.005, 0.01), backend="torch")
    t_bf_sub = time.perf_counter() - t0
    n, n_gt = len(cloud), gt.shape[0]
    print(f"\npointcloud_metrics, {n} points vs {n_gt} GT points (kdtree, 1 worker): {t_kd:.2f} s")
    for tau, v in m.items():
        print(
            f"  tau={tau:<6} accuracy {v['accuracy']:.4f}  completeness {v['completeness']:.4f}  F1 {v['f1']:.4f}"
        )
    print(
        f"  1/200 subsample ({len(cloud.points[sub])} vs {len(gt[sub])}): kdtree {t_kd_sub:.3f} "
        f"s, torch brute force {t_bf_sub:.3f} s (x{t_bf_sub / t_kd_sub:.0f})"
    )

    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "cloud.ply")
        tt = _util.interleaved(
            {
                "write_ply binary": lambda: write_ply(path, cloud.points, cloud.colors),
                "read_ply binary": lambda: read_ply(path),
            },
            rounds=3,
        )
        size = os.path.getsize(path)
        t0 = time.perf_counter()
        write_ply(path + ".txt", cloud.points, cloud.colors, binary=False)
        t_ascii = time.perf_counter() - t0
    print(f"\nPLY, {n} coloured points ({size / 2**20:.1f} MiB binary):")
    for k, v in tt.items():
        print(f"  {k:18s} {v:.3f} s")
    print(f"  write_ply ascii    {t_ascii:.3f} s")


if __name__ == "__main__":
    main()
