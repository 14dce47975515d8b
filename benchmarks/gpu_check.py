"""GPU check: the CUDA-relevant tests, a few AMP training steps, paper-config inference timing.

Run on a machine with a CUDA GPU (under 10 minutes):

    .venv/bin/python benchmarks/gpu_check.py [--steps 5] [--skip-tests]

Prints one short table: the tests' result, the AMP training steps (dtype, s/step, finite
losses), and one paper-config forward at 960x640, D = 128, V = 5 in fp32 and in the default
precision (bf16/fp16 autocast, channels-last), with their ratio and the disparity difference.
Exits with status 2 and a clear message when CUDA is absent; it never prints numbers it did
not measure. Record the table in docs/benchmarks.md with the GPU's name.
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import time

import torch

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

# tests that exercise devices, dtypes and autocast; on CUDA they pick the GPU where they can
GPU_TESTS = [
    "tests/test_autocast.py",
    "tests/test_precision.py",
    "tests/test_geom_sweep.py",
    "tests/test_geom_warp.py",
    "tests/test_model.py",
    "tests/test_train.py",
]


def run_tests(timeout: int) -> str:
    cmd = [
        sys.executable,
        "-m",
        "pytest",
        "-q",
        "-x",
        "-p",
        "no:cacheprovider",
        "-m",
        "not slow",
        *GPU_TESTS,
    ]
    t0 = time.perf_counter()
    try:
        out = subprocess.run(
            cmd,
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=timeout,
            env={**os.environ, "PYTHONPATH": ROOT},
        )
    except subprocess.TimeoutExpired:
        return f"timed out after {timeout} s"
    last = (out.stdout.strip().splitlines() or ["(no output)"])[-1]
    return f"{last} ({time.perf_counter() - t0:.0f} s, rc {out.returncode})"


def _sync(dev: torch.device) -> None:
    if dev.type == "cuda":
        torch.cuda.synchronize()


def train_steps(steps: int, dev: torch.device, size=(256, 384, 64)) -> str:
    from atvsnet.nn.config import ATVSNetConfig
    from atvsnet.nn.loss import atvsnet_loss
    from atvsnet.nn.model import ATVSNet
    from atvsnet.pipelines.precision import autocast, describe
    from bench_model import make_inputs

    torch.manual_seed(0)
    model = ATVSNet(ATVSNetConfig.paper()).to(dev).train()
    opt = torch.optim.RMSprop(model.parameters(), lr=1e-3)
    dtype = describe("auto", dev)
    scaler = torch.amp.GradScaler(dev.type, enabled=dtype == "fp16")
    H, W, D = size
    inputs = {k: v.to(dev) for k, v in make_inputs(3, H, W, D).items()}
    target = torch.full((1, 1, H, W), 0.3, device=dev)
    losses, times = [], []
    for _ in range(steps):
        _sync(dev)
        t0 = time.perf_counter()
        with autocast("auto", dev):
            out = model(**inputs)
        out.disparity = out.disparity.float()
        out.stack_disparities = tuple(d.float() for d in out.stack_disparities)
        loss = atvsnet_loss(out, target)
        opt.zero_grad(set_to_none=True)
        scaler.scale(loss).backward()
        scaler.step(opt)
        scaler.update()
        _sync(dev)
        times.append(time.perf_counter() - t0)
        losses.append(float(loss))
    ok = all(math.isfinite(x) for x in losses)
    rest = times[1:] or times
    return (
        f"{steps} steps, paper config, V=3, {W}x{H}, D={D}, {dtype}: {sorted(rest)[len(rest) // 2]:.3f} s/step "
        f"(first {times[0]:.2f} s), losses {'finite' if ok else 'NOT finite'} {losses[0]:.4f} -> {losses[-1]:.4f}"
    )


def paper_inference(dev: torch.device, size=(640, 960, 128)) -> list[tuple[str, str]]:
    from atvsnet.nn.config import ATVSNetConfig
    from atvsnet.nn.model import ATVSNet
    from atvsnet.pipelines.precision import autocast, describe
    from bench_model import make_inputs

    torch.manual_seed(0)
    model = ATVSNet(ATVSNetConfig.paper()).to(dev).eval()
    H, W, D = size
    inputs = {k: v.to(dev) for k, v in make_inputs(5, H, W, D).items()}
    cuda = dev.type == "cuda"
    rows, outs, times = [], {}, {}
    for name, precision, fmt in (
        ("fp32, contiguous", "fp32", torch.contiguous_format),
        (f"{describe('auto', dev)}, channels-last (default)", "auto", torch.channels_last_3d),
    ):
        model.set_volume_format(fmt)
        with torch.inference_mode(), autocast(precision, dev):
            model(**inputs)  # warm-up (cuDNN autotuning, allocator)
            _sync(dev)
            if cuda:
                torch.cuda.reset_peak_memory_stats()
            t0 = time.perf_counter()
            outs[name] = model(**inputs).disparity.float()
            _sync(dev)
            times[name] = time.perf_counter() - t0
        peak = f", peak {torch.cuda.max_memory_allocated() / 2**30:.2f} GiB" if cuda else ""
        rows.append((f"paper {W}x{H} D={D} V=5, {name}", f"{times[name]:.2f} s{peak}"))
    a, b = list(outs)
    rel = ((outs[b] - outs[a]).abs() / outs[a].abs().clamp_min(1e-6)).flatten()
    rows.append(
        (
            "ratio fp32 / default",
            f"{times[a] / times[b]:.2f}x; rel. disparity diff median {rel.median():.2e}",
        )
    )
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=5, help="AMP training steps (default 5)")
    ap.add_argument("--skip-tests", action="store_true", help="only the timings")
    ap.add_argument(
        "--test-timeout", type=int, default=300, help="seconds for the tests (default 300)"
    )
    ap.add_argument(
        "--cpu-smoke", action="store_true", help=argparse.SUPPRESS
    )  # the script's own check, tiny sizes
    args = ap.parse_args()
    if args.cpu_smoke:
        dev = torch.device("cpu")
        for k, v in [
            ("AMP training", train_steps(2, dev, (64, 96, 16))),
            *paper_inference(dev, (64, 96, 16)),
        ]:
            print(f"| {k} | {v} |  (CPU smoke run, tiny sizes: not a GPU result)")
        return 0
    if not torch.cuda.is_available():
        print(
            "gpu_check: CUDA is not available on this machine (torch "
            f"{torch.__version__}, cuda build {torch.version.cuda}); nothing measured.",
            file=sys.stderr,
        )
        return 2
    t0 = time.perf_counter()
    rows = [
        (
            "device",
            f"{torch.cuda.get_device_name()} (torch {torch.__version__}, CUDA {torch.version.cuda}, "
            f"bf16 {'yes' if torch.cuda.is_bf16_supported() else 'no'})",
        )
    ]
    if not args.skip_tests:
        rows.append(("tests", run_tests(args.test_timeout)))
    dev = torch.device("cuda")
    rows.append(("AMP training", train_steps(args.steps, dev)))
    rows.extend(paper_inference(dev))
    rows.append(("total", f"{time.perf_counter() - t0:.0f} s"))
    width = max(len(k) for k, _ in rows)
    print("\n| what | result |\n|---|---|")
    for k, v in rows:
        print(f"| {k:<{width}} | {v} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
