"""Throughput of mvsgeom.synthetic and mvsgeom.io: synthetic scenes per second, and reading an MVSNet scene.

Usage::

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_data.py            # full run
    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_data.py --quick    # a few scenes

Prints a markdown table. "CPU" is the process CPU time per scene (robust to other load on a
shared machine), "wall" the elapsed time; both are medians over the measured scenes.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import tempfile
import time

import torch

from mvsgeom.io import read_mvsnet, write_mvsnet
from mvsgeom.synthetic import TextureBank, synthetic_scene


def _time(fn, n: int) -> tuple[float, float]:
    walls, cpus = [], []
    for i in range(n):
        w, c = time.perf_counter(), time.process_time()
        fn(i)
        walls.append(time.perf_counter() - w)
        cpus.append(time.process_time() - c)
    return statistics.median(walls), statistics.median(cpus)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="few scenes (smoke test)")
    ap.add_argument("--threads", type=int, default=1, help="torch intra-op threads (default 1)")
    ap.add_argument("--views", type=int, default=3)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    bank = TextureBank()
    natural = 0.5 if bank.available else 0.0
    rows = []
    sizes = [(128, 160, 30), (256, 320, 12)]
    for h, w, n in sizes:
        n = 3 if args.quick else n
        for nat in sorted({natural, 0.0}, reverse=True):
            for i in range(2):  # warm up (and fill the texture bank's cache)
                synthetic_scene(
                    1000 + i,
                    views=args.views,
                    height=h,
                    width=w,
                    natural_textures=nat,
                    textures=bank,
                )
            wall, cpu = _time(
                lambda i: synthetic_scene(
                    i, views=args.views, height=h, width=w, natural_textures=nat, textures=bank
                ),
                n,
            )
            rows.append(
                (
                    f"synthetic_scene, {args.views} views, {h}x{w}, natural_textures={nat}",
                    n,
                    wall,
                    cpu,
                )
            )
    with tempfile.TemporaryDirectory() as d:
        scene = synthetic_scene(
            0, views=args.views, height=480, width=640, textures=bank, natural_textures=natural
        )
        write_mvsnet(d, scene)
        n = 3 if args.quick else 10
        wall, cpu = _time(lambda i: read_mvsnet(d), n)
        rows.append((f"read_mvsnet, {args.views} views, 480x640 PNG + PFM", n, wall, cpu))
    print(
        f"torch {torch.__version__}, {args.threads} thread(s), {platform.processor() or platform.machine()}\n"
    )
    print("| what | n | wall ms | CPU ms | scenes/s (CPU) |")
    print("|---|---|---|---|---|")
    for what, n, wall, cpu in rows:
        print(f"| {what} | {n} | {1000 * wall:.0f} | {1000 * cpu:.0f} | {1 / cpu:.1f} |")


if __name__ == "__main__":
    main()
