"""Geometry demo: a source image plane-swept onto a few reference planes, next to the reference.

    python examples/plane_sweep_demo.py --out out/sweep-demo

Uses the real DeMoN pair in ../shared/data/demon-pairs when present, otherwise a synthetic
textured plane. Writes ``sweep.png`` (top: reference, source; below: the source warped onto
each plane and its photometric error against the reference, where the matching plane turns
dark) and prints the median error per plane.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from PIL import Image, ImageDraw

import mvsgeom

SHARED = (
    Path(__file__).resolve().parents[1].parent
    / "shared"
    / "data"
    / "demon-pairs"
    / "mvs_test_00000"
)


def load_pair() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, str]:
    """``(images (2, 3, H, W), K (1, 3, 3), src_T_ref (1, 4, 4), planes (1, D), depth_ref, name)``."""
    if SHARED.is_dir():
        imgs = [
            torch.from_numpy(np.array(Image.open(SHARED / f"000{i}.jpg").convert("RGB"))).permute(
                2, 0, 1
            )
            / 255.0
            for i in (0, 1)
        ]
        K = torch.from_numpy(np.loadtxt(SHARED / "cam.txt")).float()[None]
        poses = np.loadtxt(SHARED / "poses.txt").reshape(-1, 3, 4)
        T = torch.eye(4).repeat(2, 1, 1)
        T[:, :3] = torch.from_numpy(poses).float()
        depth = torch.from_numpy(np.load(SHARED / "0000.npy")).float()
        disp = 1 / depth[torch.isfinite(depth) & (depth > 0)]
        lo, hi = torch.quantile(disp, 0.1) / 1.3, torch.quantile(disp, 0.9) * 1.3
        planes = torch.linspace(float(lo), float(hi), 5)[None]
        return (
            torch.stack(imgs),
            K,
            mvsgeom.relative_pose(T[:1], T[1:]),
            planes,
            depth,
            "demon-pairs/mvs_test_00000",
        )
    # synthetic: a smooth random texture on a fronto-parallel plane at disparity 0.5
    g = torch.Generator().manual_seed(0)
    H, W = 240, 320
    tex = torch.nn.functional.interpolate(
        torch.rand(1, 3, H // 8, W // 8, generator=g),
        size=(H, W),
        mode="bicubic",
        align_corners=False,
    ).clamp(0, 1)
    K = torch.tensor([[[300.0, 0, (W - 1) / 2], [0, 300.0, (H - 1) / 2], [0, 0, 1]]])
    src_T_ref = torch.eye(4)[None].clone()
    src_T_ref[0, 0, 3] = -0.1
    ref, _ = mvsgeom.warp_by_disparity(tex, torch.full((1, 1, H, W), 0.5), K, K, src_T_ref)
    return (
        torch.cat([ref, tex]),
        K,
        src_T_ref,
        torch.linspace(0.3, 0.7, 5)[None],
        torch.full((H, W), 2.0),
        "synthetic plane (disparity 0.5)",
    )


def to_pil(x: torch.Tensor) -> Image.Image:
    return Image.fromarray((x.clamp(0, 1).permute(1, 2, 0).numpy() * 255).astype(np.uint8))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("out/sweep-demo"))
    args = ap.parse_args()
    images, K, src_T_ref, planes, depth, name = load_pair()
    ref, src = images[:1], images[1:]
    warped, mask = mvsgeom.plane_sweep(
        src, planes, K, K, src_T_ref
    )  # (1, 3, D, H, W), (1, D, H, W)
    err = (warped - ref[:, :, None]).abs().mean(1)  # (1, D, H, W)
    H, W = ref.shape[-2:]
    s = 0.5  # thumbnails at half size
    tw, th = int(W * s), int(H * s)
    D = planes.shape[1]
    canvas = Image.new("RGB", (tw * D, th * 3 + 20), "white")
    draw = ImageDraw.Draw(canvas)
    canvas.paste(to_pil(ref[0]).resize((tw, th)), (0, 0))
    canvas.paste(to_pil(src[0]).resize((tw, th)), (tw, 0))
    draw.text(
        (2 * tw + 8, 8),
        f"{name}\nleft: reference, source\nrows: source swept onto plane d_i\n"
        "and |warped - reference| (dark = match;\nred = outside the source image)",
        fill="black",
    )
    print(f"{name}: median photometric error per plane (valid pixels)")
    for i in range(D):
        canvas.paste(to_pil(warped[0, :, i]).resize((tw, th)), (i * tw, th + 20))
        e = (err[0, i] * 3).clamp(0, 1)
        heat = torch.stack(
            [torch.where(mask[0, i], e, torch.ones_like(e)), e * mask[0, i], e * mask[0, i]]
        )
        canvas.paste(to_pil(heat).resize((tw, th)), (i * tw, 2 * th + 20))
        draw.text(
            (i * tw + 4, th + 4),
            f"d = {planes[0, i]:.3f} (z = {1 / planes[0, i]:.2f})",
            fill="black",
        )
        print(
            f"  plane {i}: d = {planes[0, i]:.4f}  median error "
            f"{err[0, i][mask[0, i]].median():.4f}  valid {mask[0, i].float().mean():.0%}"
        )
    args.out.mkdir(parents=True, exist_ok=True)
    canvas.save(args.out / "sweep.png")
    print(f"wrote {args.out / 'sweep.png'}")


if __name__ == "__main__":
    main()
