"""Scenes per second of ``synthetic_scene``: default vs ``style="photo"``, side by side, one thread.

Run: ``PYTHONPATH=. OMP_NUM_THREADS=1 python benchmarks/bench_photo_scenes.py`` (results in
docs/training.md, "Photo-like scenes"). Also writes the preview ``docs/images/photo_scenes.png``
with ``--preview``.
"""

from __future__ import annotations

import sys
import time

import torch

from mvsgeom.synthetic import PhotoBank, TextureBank, synthetic_scene


def main() -> None:
    torch.set_num_threads(1)
    bank, tb = PhotoBank(), TextureBank()
    if "--preview" in sys.argv:
        from mvsgeom.io import preview_panel

        preview_panel(
            [synthetic_scene(s, style="photo", views=3, textures=bank) for s in (10, 11, 12, 13)],
            path="docs/images/photo_scenes.png",
        )
    for s in range(3):  # load the photos and their pyramids once
        synthetic_scene(1000 + s, style="photo", views=2, height=64, width=80, textures=bank)
    print("size      V  default scenes/s  photo scenes/s  photo/default")
    for H, W in [(128, 160), (256, 320)]:
        for V in (2, 3):
            n = 8
            t = time.perf_counter()
            for s in range(n):
                synthetic_scene(s, views=V, height=H, width=W, textures=tb)
            d = n / (time.perf_counter() - t)
            t = time.perf_counter()
            for s in range(n):
                synthetic_scene(s, style="photo", views=V, height=H, width=W, textures=bank)
            p = n / (time.perf_counter() - t)
            print(f"{H}x{W}  {V}  {d:8.2f}          {p:8.2f}        {p / d:.2f}", flush=True)


if __name__ == "__main__":
    main()
