#!/usr/bin/env bash
# Issue 11's learning check: Lift, cpu preset, rad+is+vc, updates_per_step 1, 3 seeds in
# sync mode and 3 in async mode. The two sweeps run at the same time (one run of each mode
# at a time, one torch thread per learner), so both see the same machine load. Resumable:
# run it again (or with a larger BUDGET) and each run continues from its checkpoint.
# Then: a report and curves per mode under benchmarks/results/lift_modes/.
set -euo pipefail
cd "$(dirname "$0")/.."
BUDGET=${BUDGET:-10000}
SEEDS=${SEEDS:-0,1,2}
OUT=${OUT:-sweeps/lift_modes}
common=(--tasks lift --methods rad+is+vc --seeds "$SEEDS" --preset cpu --budget "$BUDGET"
        --num-demos 5 --demos-dir demos --workers 1 --threads-per-run 1)
nice -n 10 .venv/bin/latentnn sweep "${common[@]}" --out "$OUT/sync" --train.mode sync \
  > /tmp/lift_modes_sync.log 2>&1 &
nice -n 10 .venv/bin/latentnn sweep "${common[@]}" --out "$OUT/async" --train.mode async \
  > /tmp/lift_modes_async.log 2>&1 &
wait
