#!/usr/bin/env bash
# Issue 12's "success that holds" on Lift: rad+is+vc with 1-step (the paper's) vs 3-step
# TD targets (replay.n_step), 5 seeds each, 20k env steps, cpu preset, async loop. Each
# variant is its own resumable sweep under $OUT/<variant>/ (run it again to continue);
# two runs at a time share the cores. Then:
#   latentnn report --runs $OUT --target 'rad+is+vc [n3]' --out benchmarks/results/lift_hold
#   latentnn plot --runs $OUT --out benchmarks/results/lift_hold
# The target: every seed that reaches 0.8 stays >= 0.6 on every later eval, and the
# median steps to 0.8 is no worse than the 1-step runs'.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-sweeps/lift_hold}
SEEDS=${SEEDS:-0-4}
BUDGET=${BUDGET:-20000}
common=(--tasks lift --methods rad+is+vc --seeds "$SEEDS" --preset cpu --budget "$BUDGET"
        --num-demos 5 --demos-dir demos --workers 1 --threads-per-run 1 --train.mode async)
nice -n 10 .venv/bin/latentnn sweep "${common[@]}" --out "$OUT/n1" --replay.n-step 1 \
  > /tmp/lift_hold_n1.log 2>&1 &
nice -n 10 .venv/bin/latentnn sweep "${common[@]}" --out "$OUT/n3" --replay.n-step 3 \
  > /tmp/lift_hold_n3.log 2>&1 &
wait
