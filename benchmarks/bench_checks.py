"""What mvsgeom's value checks cost: the A-TVSNet forward with the checks on and off, side by side.

Run:  .venv/bin/python benchmarks/bench_checks.py [--rounds 15] [--threads 1] [--config tiny]

The value checks (``check_intrinsics``, ``check_rigid``: non-pinhole ``K``, non-rigid poses) read
tensor values, so each costs a host synchronisation; ``mvsgeom.checks.disabled()`` (or
``MVSGEOM_CHECKS=0``) skips them, shapes and dtypes are checked either way. For every setting the
two variants are timed interleaved, call by call, in one process: ``on`` is the default, ``off``
the same call inside ``mvsgeom.checks.disabled()``. The table gives the medians, ``off / on`` of
the medians and of the minima (the steadier one on a shared machine), and how many value checks
one call runs with the checks on (counted by wrapping ``mvsgeom.core.checks._refuse``, which every
executed check reaches once). Random weights and images under ``torch.inference_mode()``,
float32, batch 1; the outputs of the two variants are compared bit for bit. A plane sweep alone
(the geometry without the network) and the checks of one two-view op alone give the cost where
it weighs most.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import statistics

import torch

import mvsgeom
from mvsgeom.core import checks
from atvsnet.nn.config import ATVSNetConfig
from atvsnet.nn.model import ATVSNet

sys.path.insert(0, os.path.dirname(__file__))
from _util import interleaved_times  # noqa: E402


def rig(V: int, H: int, W: int):
    """``K (1, V, 3, 3)`` and ``cam_T_world (1, V, 4, 4)``: views side by side, 0.1 apart."""
    f = 0.6 * W
    K = torch.tensor([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1]]).expand(1, V, 3, 3)
    T = torch.eye(4).repeat(1, V, 1, 1)
    T[0, :, 0, 3] = -0.1 * torch.arange(V, dtype=torch.float32)
    return K.contiguous(), T


def count_value_checks(fn) -> int:
    """How many value checks (host syncs) one call of ``fn`` runs with the checks on."""
    n = 0
    original = checks._refuse

    def counting(*args, **kwargs):
        nonlocal n
        n += 1
        return original(*args, **kwargs)

    checks._refuse = counting
    try:
        fn()
    finally:
        checks._refuse = original
    return n


def off(fn):
    def call():
        with checks.disabled():
            return fn()

    return call


def compare(name: str, fn, rounds: int) -> dict:
    t = interleaved_times({"on": fn, "off": off(fn)}, rounds=rounds, warmup=2)
    a, b = fn(), off(fn)()
    same = all(
        torch.equal(x, y)
        for x, y in zip(
            a if isinstance(a, tuple) else (a.disparity, a.confidence),
            b if isinstance(b, tuple) else (b.disparity, b.confidence),
        )
    )
    med = {k: statistics.median(v) for k, v in t.items()}
    low = {k: min(v) for k, v in t.items()}
    return dict(
        name=name,
        on=med["on"],
        off=med["off"],
        ratio=med["off"] / med["on"],
        ratio_min=low["off"] / low["on"],
        checks=count_value_checks(fn),
        same=same,
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=15)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--config", default="tiny", choices=("tiny", "small", "paper"))
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    model = ATVSNet(getattr(ATVSNetConfig, args.config)()).eval()
    H, W, D = 64, 96, 32
    rows = []
    with torch.inference_mode():
        for V in (2, 3):
            K, T = rig(V, H, W)
            images = torch.rand(1, V, 3, H, W)
            planes = mvsgeom.disparity_planes(0.05, 0.02, D)
            rows.append(
                compare(
                    f"{args.config} forward, V={V}, {W}x{H}, D={D}",
                    lambda images=images, K=K, T=T: model(images, K, T, planes),
                    args.rounds,
                )
            )
        K, T = rig(2, H // 4, W // 4)
        src = torch.rand(1, 32, H // 4, W // 4)
        src_T_ref = mvsgeom.relative_pose(T[:, 0], T[:, 1])
        rows.append(
            compare(
                f"plane_sweep alone, C=32, {W // 4}x{H // 4}, D={D}",
                lambda: mvsgeom.plane_sweep(src, planes, K[:, 0], K[:, 1], src_T_ref),
                args.rounds * 10,
            )
        )

        def two_view_checks():  # what one two-view op validates: 2 K, 1 pose
            mvsgeom.check_intrinsics(K_ref=K[:, 0], K_src=K[:, 1])
            mvsgeom.check_rigid(src_T_ref=src_T_ref)
            return ()

        rows.append(
            compare(
                "check_intrinsics(K_ref, K_src) + check_rigid(src_T_ref)",
                two_view_checks,
                args.rounds * 10,
            )
        )
    print(
        f"# {platform.machine()}, {os.cpu_count()} cpus, torch {torch.__version__}, "
        f"threads {args.threads}, rounds {args.rounds}"
    )
    print(
        "| setting | checks on (ms) | checks off (ms) | off / on (medians) | off / on (minima) "
        "| value checks per call | outputs equal |"
    )
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['name']} | {1e3 * r['on']:.3f} | {1e3 * r['off']:.3f} | {r['ratio']:.3f} | "
            f"{r['ratio_min']:.3f} | {r['checks']} | {'yes' if r['same'] else 'NO'} |"
        )


if __name__ == "__main__":
    main()
