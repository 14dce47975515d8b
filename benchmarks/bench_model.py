"""ATVSNet inference time and peak memory versus V, D and resolution, on the CPU.

Run:  .venv/bin/python benchmarks/bench_model.py [--rounds 3] [--threads 1] [--full]
          [--out FILE.md]

Every sweep times its settings interleaved, round by round (``_util.interleaved``), and reports
medians and ratios to the sweep's first setting measured in the same run; "per source view" is
the time divided by N = V - 1. Peak memory is the resident memory added during one forward
(``_util.peak_extra_bytes``, after a warm-up call, in a child process with glibc's mmap
threshold fixed at 256 KiB so that freed tensors leave resident memory). Everything runs under
``torch.inference_mode()``, float32, batch 1, random weights and images (the cost does not
depend on the values). ``--full`` adds the paper
config at the paper's test size, 960x640, D = 128, V = 5 (one cold run: minutes on 2 cores).
The tiny sweeps end with a training step (forward + backward of the loss) for scale.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time

import torch

sys.path.insert(0, os.path.dirname(__file__))
import _util  # noqa: E402

import mvsgeom  # noqa: E402
from atvsnet.nn.config import ATVSNetConfig  # noqa: E402
from atvsnet.nn.loss import atvsnet_loss  # noqa: E402
from atvsnet.nn.model import ATVSNet  # noqa: E402
from atvsnet.pipelines.precision import autocast  # noqa: E402

GiB = 1024**3
MMAP_THRESHOLD = str(256 * 1024)


def make_inputs(V: int, H: int, W: int, D: int, *, seed: int = 0) -> dict:
    """Images and V cameras with small baselines around a reference at the origin."""
    g = torch.Generator().manual_seed(seed)
    K = torch.tensor([[0.8 * W, 0, (W - 1) / 2], [0, 0.8 * W, (H - 1) / 2], [0, 0, 1]]).expand(
        1, V, 3, 3
    )
    cam_T_world = torch.eye(4).repeat(1, V, 1, 1)
    cam_T_world[0, 1:, :3, 3] = 0.2 * (torch.rand(V - 1, 3, generator=g) - 0.5)
    return dict(
        images=torch.rand(1, V, 3, H, W, generator=g),
        K=K.contiguous(),
        cam_T_world=cam_T_world,
        planes=mvsgeom.disparity_planes(0.1, 0.5 / D, D).expand(1, D),
    )


def _inference(model: ATVSNet, inputs: dict):
    def run():
        with torch.inference_mode():
            return model(**inputs).disparity

    return run


def _model(config_name: str) -> ATVSNet:
    torch.manual_seed(0)
    return ATVSNet(getattr(ATVSNetConfig, config_name)()).eval()


def peaks(config_name: str, settings: list[tuple[int, int, int, int]]) -> list[int]:
    """Peak resident bytes added by one forward per setting, measured after a warm-up call.

    Run in a child interpreter with glibc's mmap threshold fixed at 256 KiB, so that freed
    tensors leave resident memory (the dynamic threshold keeps them up to 32 MiB); the timings
    run without it, since the extra page faults cost time.
    """
    env = {**os.environ, "MALLOC_MMAP_THRESHOLD_": MMAP_THRESHOLD}
    cmd = [
        sys.executable,
        __file__,
        "--peaks",
        config_name,
        json.dumps(settings),
        "--threads",
        str(torch.get_num_threads()),
    ]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if out.returncode:
        raise RuntimeError(f"peak-memory child failed:\n{out.stderr}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def _child_peaks(config_name: str, settings: list[list[int]]) -> None:
    model = _model(config_name)
    result = []
    for s in settings:
        run = _inference(model, make_inputs(*s))
        run()  # warm-up: first calls allocate one-time buffers
        result.append(_util.peak_extra_bytes(run))
    print(json.dumps(result))


def sweep(
    title: str, config_name: str, settings: list[tuple[int, int, int, int]], rounds: int
) -> str:
    """Markdown table for ``settings`` = [(V, H, W, D), ...], timed interleaved."""
    model = _model(config_name)
    runs = {s: _inference(model, make_inputs(*s)) for s in settings}
    times = _util.interleaved(runs, rounds=rounds, warmup=1)
    memory = dict(zip(settings, peaks(config_name, settings)))
    base = settings[0]
    rows = [
        f"**{title}** (median of {rounds} interleaved rounds)",
        "",
        "| V | W x H | D | time (s) | ratio | per source view (s) | peak memory (MiB) | ratio |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for s in settings:
        V, H, W, D = s
        rows.append(
            f"| {V} | {W} x {H} | {D} | {times[s]:.3f} | {times[s] / times[base]:.2f} | "
            f"{times[s] / (V - 1):.3f} | {memory[s] / 2**20:.0f} | {memory[s] / memory[base]:.2f} |"
        )
    print("\n".join(rows), "\n", flush=True)
    return "\n".join(rows) + "\n"


def training_step(config: ATVSNetConfig, V: int, H: int, W: int, D: int) -> str:
    """One forward + backward of the loss, for scale (not interleaved)."""
    torch.manual_seed(0)
    model = ATVSNet(config).train()
    inputs = make_inputs(V, H, W, D)
    target = torch.full((1, 1, H, W), 0.3)

    def step():
        model.zero_grad(set_to_none=True)
        atvsnet_loss(model(**inputs), target).backward()

    peak = _util.peak_extra_bytes(step)
    t = _util.interleaved({"step": step}, rounds=3, warmup=0)["step"]
    line = f"Training step (forward + backward), tiny config, V = {V}, {W} x {H}, D = {D}: "
    line += f"{t:.2f} s, peak {peak / 2**20:.0f} MiB."
    print(line, flush=True)
    return line + "\n"


def full_size() -> str:
    """The paper config at 960x640, D = 128, V = 5: one forward, time and peak memory."""
    torch.manual_seed(0)
    model = ATVSNet(ATVSNetConfig.paper()).eval()
    inputs = make_inputs(5, 640, 960, 128)
    run = _inference(model, inputs)
    t0 = time.perf_counter()
    peak = _util.peak_extra_bytes(run)
    t = time.perf_counter() - t0
    verdict = "fits" if peak < 24 * GiB else "does NOT fit"
    line = (
        f"Paper config, 960 x 640, D = 128, V = 5, `torch.inference_mode`: {t:.0f} s, peak resident "
        f"memory added {peak / GiB:.2f} GiB: {verdict} in 24 GB."
    )
    print(line, flush=True)
    return line + "\n"


def _variant(model: ATVSNet, precision: str, channels_last: bool, fp32_volume: bool = False):
    """``model`` set to the layout, and a callable running ``fn`` under ``precision``."""
    model.set_volume_format(torch.channels_last_3d if channels_last else torch.contiguous_format)

    def wrap(fn):
        def run():
            orig = mvsgeom.concat_volume
            if fp32_volume:  # the cost volume kept in float32 (the convolution casts it to bf16)
                mvsgeom.concat_volume = lambda ref, warped: orig(ref.float(), warped.float())
            try:
                model.set_volume_format(
                    torch.channels_last_3d if channels_last else torch.contiguous_format
                )
                with autocast(precision, "cpu"):
                    return fn()
            finally:
                mvsgeom.concat_volume = orig

        return run

    return wrap


VARIANTS = {  # name: (precision, channels_last, fp32 cost volume)
    "fp32, contiguous": ("fp32", False, False),
    "fp32, channels-last": ("fp32", True, False),
    "bf16, contiguous": ("bf16", False, False),
    "bf16, channels-last (default here)": ("bf16", True, False),
    "bf16, channels-last, fp32 cost volume": ("bf16", True, True),
}


def precision_rows(
    config_name: str, setting: tuple[int, int, int, int], rounds: int, *, train: bool
) -> str:
    """fp32 vs bf16 and contiguous vs channels-last, interleaved, on one model and input.

    Inference: ``torch.inference_mode`` forward; training: forward + backward of the loss.
    Accuracy: max and median |disparity - fp32 contiguous disparity| / disparity.
    """
    V, H, W, D = setting
    torch.manual_seed(0)
    model = ATVSNet(getattr(ATVSNetConfig, config_name)())
    model.train(train)
    inputs = make_inputs(V, H, W, D)
    target = torch.full((1, 1, H, W), 0.3)

    def forward():
        if train:
            model.zero_grad(set_to_none=True)
            atvsnet_loss(model(**inputs), target).backward()
            return None
        with torch.inference_mode():
            return model(**inputs).disparity.float()

    runs = {name: _variant(model, *v)(forward) for name, v in VARIANTS.items()}
    times = _util.interleaved(runs, rounds=rounds, warmup=1)
    ref = None if train else runs["fp32, contiguous"]()
    base = times["fp32, contiguous"]
    what = "training step (forward + backward)" if train else "inference"
    rows = [
        f"**{config_name}, {what}, V = {V}, {W} x {H}, D = {D}** (median of {rounds} interleaved rounds)",
        "",
        "| variant | time (s) | speed-up vs fp32 contiguous | median / max rel. disparity diff |",
        "|---|---|---|---|",
    ]
    for name in VARIANTS:
        diff = "-"
        if ref is not None:
            rel = ((runs[name]() - ref).abs() / ref.abs().clamp_min(1e-6)).flatten()
            diff = f"{rel.median():.2e} / {rel.max():.2e}"
        rows.append(f"| {name} | {times[name]:.3f} | {base / times[name]:.2f} | {diff} |")
    print("\n".join(rows), "\n", flush=True)
    return "\n".join(rows) + "\n"


def full_precision_pair() -> str:
    """The paper config at 960x640, D = 128, V = 5: one forward in fp32 contiguous, one in bf16 channels-last."""
    torch.manual_seed(0)
    model = ATVSNet(ATVSNetConfig.paper()).eval()
    inputs = make_inputs(5, 640, 960, 128)
    out, t = {}, {}
    for name in ("bf16, channels-last (default here)", "fp32, contiguous"):
        run = _variant(model, *VARIANTS[name])(_inference(model, inputs))
        t0 = time.perf_counter()
        out[name] = run().float()
        t[name] = time.perf_counter() - t0
        print(f"  {name}: {t[name]:.1f} s", flush=True)
    a, b = out["bf16, channels-last (default here)"], out["fp32, contiguous"]
    rel = ((a - b).abs() / b.abs().clamp_min(1e-6)).flatten()
    line = (
        f"Paper config, 960 x 640, D = 128, V = 5, one forward each (bf16 first, then fp32): fp32 contiguous "
        f"{t['fp32, contiguous']:.0f} s, bf16 channels-last {t['bf16, channels-last (default here)']:.0f} s, "
        f"ratio {t['fp32, contiguous'] / t['bf16, channels-last (default here)']:.2f}; relative disparity "
        f"difference median {rel.median():.2e}, max {rel.max():.2e} (random weights)."
    )
    print(line, flush=True)
    return line + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument(
        "--full", action="store_true", help="add the 960x640, D=128, V=5 paper-config run"
    )
    parser.add_argument(
        "--precision",
        action="store_true",
        help="fp32 vs bf16 and channels-last rows (tiny and paper config, a training step)",
    )
    parser.add_argument(
        "--precision-full",
        action="store_true",
        help="fp32 vs bf16 at 960x640, D=128, V=5 (one forward each; minutes)",
    )
    parser.add_argument(
        "--only",
        choices=["tiny", "paper", "full", "none"],
        default=None,
        help="one config's sweeps only, or only the --full runs",
    )
    parser.add_argument("--out", default=None, help="write the markdown results here")
    parser.add_argument("--peaks", nargs=2, metavar=("CONFIG", "SETTINGS"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if args.peaks:
        return _child_peaks(args.peaks[0], json.loads(args.peaks[1]))

    parts = [
        f"`{' '.join(['python', *sys.argv])}` on {platform.processor() or platform.machine()}, "
        f"{args.threads} threads, torch {torch.__version__}, batch 1; float32 and inference mode "
        "unless a row says otherwise.\n"
    ]
    tiny, paper = "tiny", "paper"
    if args.only in (None, "tiny"):
        parts.append(
            sweep(
                "tiny, versus V",
                tiny,
                [(2, 64, 96, 32), (3, 64, 96, 32), (5, 64, 96, 32)],
                args.rounds,
            )
        )
        parts.append(
            sweep(
                "tiny, versus D",
                tiny,
                [(3, 64, 96, 16), (3, 64, 96, 32), (3, 64, 96, 64)],
                args.rounds,
            )
        )
        parts.append(
            sweep(
                "tiny, versus resolution",
                tiny,
                [(3, 64, 96, 32), (3, 128, 192, 32), (3, 256, 384, 32)],
                args.rounds,
            )
        )
        parts.append(training_step(ATVSNetConfig.tiny(), 3, 64, 96, 32))
    if args.only in (None, "paper"):
        parts.append(
            sweep(
                "paper, versus V",
                paper,
                [(2, 128, 192, 32), (3, 128, 192, 32), (5, 128, 192, 32)],
                args.rounds,
            )
        )
        parts.append(
            sweep("paper, versus D", paper, [(3, 128, 192, 32), (3, 128, 192, 64)], args.rounds)
        )
        parts.append(
            sweep(
                "paper, versus resolution",
                paper,
                [(3, 128, 192, 32), (3, 256, 384, 32)],
                args.rounds,
            )
        )
    if args.full or args.only == "full":
        parts.append(full_size())
    if args.precision:
        parts.append(precision_rows("tiny", (3, 128, 192, 32), args.rounds, train=False))
        parts.append(precision_rows("paper", (3, 128, 192, 32), args.rounds, train=False))
        parts.append(precision_rows("tiny", (3, 64, 96, 32), args.rounds, train=True))
    if args.precision_full:
        parts.append(full_precision_pair())
    if args.out:
        with open(args.out, "w") as f:
            f.write("\n".join(parts))


if __name__ == "__main__":
    main()
