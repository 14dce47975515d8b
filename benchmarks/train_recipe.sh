#!/usr/bin/env bash
# Training recipe for real photographs (issue 12): stage 1 -> stage 2 at 128x160, then
# fine-tuning at 256x320 (stage 1 with --init, then a short stage 2), then export.
#
#   benchmarks/train_recipe.sh [all|s1|s2|ft|ft2|export]      (default all)
#
# Every command passes --resume: rerunning the script (or one step of it) after a crash, a kill
# or a reboot continues each run from its last atomic checkpoint (OUT/checkpoint-last.pt,
# written every $CKPT_EVERY steps), and a run that already reached its --steps only rewrites
# its checkpoint. Raising STEPS1 (etc.) and rerunning continues a finished run further.
# Settings come from the environment (defaults below); docs/training.md records what ran.
#
# Choices, and why:
# * --config small (ATVSNetConfig.small(), 1.03M parameters) with norm=instance: the same
#   per-image statistics in training and at test time (as the shipped tiny-synthetic).
# * --planes demon_gt: planes from the GT inverse-depth 10th / 90th percentiles widened by 1.3,
#   the way test-time protocols draw them, never the GT-tight min..max of --planes camera.
# * --synthetic natural_textures=0.5 photometric=1 noise=0.01: photographs as textures on half
#   the surfaces, per-view exposure / white balance / gamma, sensor noise.
# * D = 64 at 128x160 and 256x320; batch 4 then 2 (memory grows with H * W * D).
# * $PRECISION: extra flags for speed, e.g. PRECISION="--precision bf16" once that option exists
#   (empty: float32).
set -euo pipefail

cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
RUNS=${RUNS:-runs/real}
SEED=${SEED:-0}
STEPS1=${STEPS1:-20000}    # stage 1, 128x160
STEPS2=${STEPS2:-2000}     # stage 2, 128x160
STEPS3=${STEPS3:-5000}     # fine-tuning, 256x320 (stage 1 with --init)
STEPS4=${STEPS4:-500}      # stage 2 again, 256x320
CKPT_EVERY=${CKPT_EVERY:-100}
LOG_EVERY=${LOG_EVERY:-10}
WORKERS=${WORKERS:-2}
PRECISION=${PRECISION:-}
SYNTH=(--synthetic natural_textures=0.5 --synthetic photometric=1.0 --synthetic noise=0.01)
COMMON=(--data synthetic "${SYNTH[@]}" --planes demon_gt --num-planes 64 --seed "$SEED"
        --log-every "$LOG_EVERY" --checkpoint-every "$CKPT_EVERY" --workers "$WORKERS" --resume $PRECISION)
what=${1:-all}

run() { echo "+ $*" >&2; "$@"; }

if [[ $what == all || $what == s1 ]]; then  # the two-view network from scratch
  run "$PY" -m atvsnet train --config small --set norm=instance --stage 1 --steps "$STEPS1" \
      --batch-size 4 --size 128x160 "${COMMON[@]}" --out "$RUNS/s1-128x160"
fi
if [[ $what == all || $what == s2 ]]; then  # AAM1 + AAM2 only, V = 3
  run "$PY" -m atvsnet train --stage 2 --init "$RUNS/s1-128x160" --steps "$STEPS2" \
      --batch-size 4 --size 128x160 "${COMMON[@]}" --out "$RUNS/s2-128x160"
fi
if [[ $what == all || $what == ft ]]; then  # every weight at 256x320, lower learning rate
  run "$PY" -m atvsnet train --stage 1 --init "$RUNS/s2-128x160" --lr 1e-4 --steps "$STEPS3" \
      --batch-size 2 --size 256x320 "${COMMON[@]}" --out "$RUNS/ft-256x320"
fi
if [[ $what == all || $what == ft2 ]]; then  # re-fit AAM1 + AAM2 to the fine-tuned network
  run "$PY" -m atvsnet train --stage 2 --init "$RUNS/ft-256x320" --lr 1e-4 --steps "$STEPS4" \
      --batch-size 2 --size 256x320 "${COMMON[@]}" --out "$RUNS/ft2-256x320"
fi
if [[ $what == all || $what == export ]]; then  # the inference part only (config, weights, options)
  run "$PY" -c "from atvsnet.pipelines.checkpoint import export_weights; \
export_weights('$RUNS/ft2-256x320', '$RUNS/small-real.pt')"
fi
