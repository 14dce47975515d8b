"""plane_sweep against Kornia's batched warp_perspective, an output copy, and memory with chunking.

Run:  .venv/bin/python benchmarks/bench_sweep.py [--rounds 9] [--threads 1]

Setting (issue 2): B=1, C=32, D=64, reference and source 96x128, float32, CPU.
Kornia's path is the usual way to build a sweep volume with it: expand the source D times,
one homography per plane (the inverse of ``K_src (R + d_i t e_z^T) K_ref^-1``, since Kornia maps
source to destination), ``warp_perspective`` with
``align_corners=True``, then rearrange ``(B*D, C, H, W) -> (B, C, D, H, W)`` contiguous.
"""

from __future__ import annotations

import argparse
import os
import sys

import torch
from einops import rearrange

sys.path.insert(0, os.path.dirname(__file__))
import _util  # noqa: E402

import mvsgeom  # noqa: E402

B, C, D, H, W = 1, 32, 64, 96, 128


def setup(dtype=torch.float32):
    g = torch.Generator().manual_seed(0)
    src = torch.rand(B, C, H, W, generator=g, dtype=dtype)
    K = torch.tensor([[[100.0, 0, 63.5], [0, 100.0, 47.5], [0, 0, 1]]], dtype=dtype)
    import kornia

    R = kornia.geometry.conversions.axis_angle_to_rotation_matrix(
        torch.tensor([[0.02, -0.05, 0.01]], dtype=dtype)
    )
    T = torch.eye(4, dtype=dtype)[None].clone()
    T[:, :3, :3] = R
    T[0, :3, 3] = torch.tensor([0.2, 0.02, 0.03], dtype=dtype)
    planes = torch.linspace(0.05, 1.0, D, dtype=dtype)[None]
    return src, planes, K, T


def kornia_sweep(src, planes, K, T):
    import kornia

    R, t = T[:, :3, :3], T[:, :3, 3:]
    e_z = torch.tensor([0.0, 0.0, 1.0], dtype=src.dtype)
    Hs = (
        K[:, None]
        @ (R[:, None] + planes[..., None, None] * (t @ e_z[None, None])[:, None])
        @ torch.linalg.inv(K)[:, None]
    )
    Hs = torch.linalg.inv(Hs.reshape(-1, 3, 3))  # (B*D, 3, 3); warp_perspective wants src -> dst
    expanded = src[:, None].expand(B, D, C, H, W).reshape(B * D, C, H, W)
    warped = kornia.geometry.transform.warp_perspective(expanded, Hs, (H, W), align_corners=True)
    return rearrange(warped, "(b d) c h w -> b c d h w", b=B).contiguous()


def memory(chunk: str) -> dict:
    torch.set_num_threads(1)
    src, planes, K, T = setup()
    c = None if chunk == "none" else int(chunk)
    mvsgeom.plane_sweep(
        src[..., :8, :8], planes, K, K, T, chunk=c
    )  # warm up the allocator and kernels
    extra = _util.peak_extra_bytes(lambda: mvsgeom.plane_sweep(src, planes, K, K, T, chunk=c))
    return {"chunk": chunk, "peak_extra": extra, "output": B * C * D * H * W * 4}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=9)
    ap.add_argument("--threads", type=int, default=1, help="torch threads (fixed, so runs compare)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    src, planes, K, T = setup()
    ours, _ = mvsgeom.plane_sweep(src, planes, K, K, T)
    theirs = kornia_sweep(src, planes, K, T)
    out_copy = ours.clone()
    xy, _, front = mvsgeom.project_disparity(planes, K, K, T, size=(H, W))
    interior = (
        front & (xy[..., 0] > 1) & (xy[..., 0] < W - 2) & (xy[..., 1] > 1) & (xy[..., 1] < H - 2)
    )
    inner = (
        (ours - theirs).abs().amax(1)[interior]
    )  # at the image border Kornia blends with the zero padding
    print(f"setting: B={B} C={C} D={D} {H}x{W} float32, threads={torch.get_num_threads()}")
    print(f"agreement with Kornia (interior): max |diff| = {inner.max():.2e}")
    t = _util.interleaved(
        {
            "plane_sweep": lambda: mvsgeom.plane_sweep(src, planes, K, K, T),
            "plane_sweep chunk=8": lambda: mvsgeom.plane_sweep(src, planes, K, K, T, chunk=8),
            "kornia warp_perspective": lambda: kornia_sweep(src, planes, K, T),
            "copy of the output": lambda: out_copy.clone(),
        },
        rounds=args.rounds,
    )
    base = t["plane_sweep"]
    print("\ntime (median of interleaved rounds), ratio to plane_sweep:")
    for k, v in t.items():
        print(f"  {k:26s} {v * 1e3:8.2f} ms   x{v / base:5.2f}")
    print(
        f"\n  kornia / plane_sweep       = {t['kornia warp_perspective'] / base:5.2f}  (>= 1.5 required)"
    )
    print(
        f"  plane_sweep / output copy  = {base / t['copy of the output']:5.2f}  (<= 2.5 required)"
    )
    print(
        "\npeak extra resident memory during the call (fresh process each), ratio to the output size:"
    )
    for chunk in ("none", "8"):
        r = _util.run_isolated("bench_sweep", "memory", chunk)
        print(
            f"  chunk={chunk:5s} {r['peak_extra'] / 2**20:7.1f} MiB  "
            f"x{r['peak_extra'] / r['output']:.2f} of {r['output'] / 2**20:.1f} MiB"
        )
    print("  (chunk=8: <= 1.2 required)")


if __name__ == "__main__":
    main()
