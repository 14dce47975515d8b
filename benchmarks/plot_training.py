"""Draw a training run's loss curve and, optionally, the evaluations of its checkpoints (docs/training.md).

Run:  PYTHONPATH=. .venv/bin/python benchmarks/plot_training.py --run runs/real/s1m-128x160 \
          [--run OTHER ...] [--evals evals.json] --out docs/images/s1m_training.png

* ``--run DIR`` (repeatable): ``DIR/metrics.jsonl`` of ``atvsnet train``; the training loss per
  logged step and its running mean over ``--window`` lines, one colour per run;
* ``--evals JSON``: ``{"series name": {"STEP": value, ...}, ...}``, e.g. the mean real-data
  L1_rel of each checkpoint as ``benchmarks/bench_realdata.py`` printed it; drawn on a second
  axis against the same steps, with ``--evals-reference NAME=VALUE`` lines (a baseline's value).
Needs matplotlib (the ``plot`` extra).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def read_losses(run: Path) -> tuple[list[int], list[float]]:
    """Steps and training losses of a run folder's ``metrics.jsonl``."""
    rows = [
        json.loads(line)
        for line in (run / "metrics.jsonl").read_text().splitlines()
        if line.strip()
    ]
    return [int(r["step"]) for r in rows], [float(r["loss"]) for r in rows]


def running_mean(values: list[float], window: int) -> list[float]:
    """Mean of the last ``window`` values at each position (fewer at the start).

    Example:
        >>> running_mean([1.0, 3.0, 5.0], 2)
        [1.0, 2.0, 4.0]
    """
    out = []
    for i in range(len(values)):
        part = values[max(0, i - window + 1) : i + 1]
        out.append(sum(part) / len(part))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--run", type=Path, action="append", required=True, help="a run folder (repeatable)"
    )
    ap.add_argument("--evals", type=Path, default=None, help="JSON of evaluation series per step")
    ap.add_argument(
        "--evals-reference",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="a horizontal reference line on the evaluation axis (repeatable)",
    )
    ap.add_argument(
        "--window", type=int, default=10, help="running-mean window in logged lines (default 10)"
    )
    ap.add_argument("--out", type=Path, required=True, help="PNG to write")
    args = ap.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    evals = json.loads(args.evals.read_text()) if args.evals else {}
    fig, axes = plt.subplots(
        1, 2 if evals else 1, figsize=(11 if evals else 6, 3.6), dpi=110, squeeze=False
    )
    ax = axes[0, 0]
    for run in args.run:
        steps, losses = read_losses(run)
        (line,) = ax.plot(steps, losses, lw=0.6, alpha=0.35)
        ax.plot(
            steps,
            running_mean(losses, args.window),
            lw=1.6,
            color=line.get_color(),
            label=f"{run.name} (running mean of {args.window})",
        )
    ax.set_xlabel("step of the run")
    ax.set_ylabel("training loss")
    ax.legend(fontsize=7)
    if evals:
        ax = axes[0, 1]
        for name, series in evals.items():
            points = sorted((int(k), float(v)) for k, v in series.items())
            ax.plot([p[0] for p in points], [p[1] for p in points], marker="o", label=name)
        for item in args.evals_reference:
            name, _, value = item.partition("=")
            ax.axhline(float(value), ls="--", lw=1, color="grey")
            ax.annotate(
                name, (ax.get_xlim()[0], float(value)), fontsize=7, va="bottom", color="grey"
            )
        ax.set_xlabel("step of the run (checkpoint)")
        ax.set_ylabel("L1_rel")
        ax.legend(fontsize=7)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
