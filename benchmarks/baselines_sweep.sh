#!/usr/bin/env bash
# The paper's results-figure comparison at the cpu preset: full against its baselines
# (coder, modem, dreamerv2) on one TASK with the same scripted demos and budget, 3 seeds.
# Seed by seed, two lanes side by side on the 2 cores (one torch thread each): lane A
# runs METHODS_A, lane B METHODS_B (split so the two take about as long), and the next
# seed starts when both are done, so every method has as many finished seeds whenever the
# machine stops. `latentnn sweep` is resumable: re-running continues where it left off
# (a larger BUDGET extends finished runs). modem and dreamerv2 run with fixed-length
# episodes (their method default, as in the paper); full and coder with the paper's
# terminating episodes. Besides each method's own evaluations (every 10 training episodes:
# every 1000 env steps for fixed-length PointMaze episodes, more often for terminating
# ones), every run also evaluates GRID_EPISODES episodes at the first episode end after
# every GRID env steps (eval_release.csv), so that all methods share one step grid
# (`latentnn report/plot --eval release`).
#   TASK=pointmaze BUDGET=5000 bash benchmarks/baselines_sweep.sh
#   TASK=lift BUDGET=10000 bash benchmarks/baselines_sweep.sh
#   TASK=pointmaze_medium BUDGET=20000 bash benchmarks/baselines_sweep.sh
set -euo pipefail
cd "$(dirname "$0")/.."
L=${L:-.venv/bin/latentnn}
TASK=${TASK:-pointmaze}
BUDGET=${BUDGET:-5000}
SEEDS=${SEEDS:-0 1 2}
OUT=${OUT:-sweeps/baselines/$TASK}
# set but empty (METHODS_B=) leaves that lane idle
METHODS_A=${METHODS_A-full modem}
METHODS_B=${METHODS_B-coder dreamerv2}
GRID=${GRID:-500}
GRID_EPISODES=${GRID_EPISODES:-10}
lane() {  # seed methods...
  local seed=$1
  shift
  for m in "$@"; do
    nice $L sweep --tasks "$TASK" --methods "$m" --seeds "$seed" --preset cpu \
      --budget "$BUDGET" --out "$OUT" --demos-dir demos --workers 1 --threads-per-run 1 \
      --train.release-eval-every "$GRID" --train.release-eval-episodes "$GRID_EPISODES"
  done
}
for seed in $SEEDS; do
  # shellcheck disable=SC2086
  lane "$seed" $METHODS_A &
  # shellcheck disable=SC2086
  lane "$seed" $METHODS_B &
  wait
done
RES=benchmarks/results/baselines/$TASK
$L report --runs "$OUT" --target full --out "$RES"
$L plot --runs "$OUT" --out "$RES"
$L report --runs "$OUT" --target full --eval release --out "$RES/step_grid"
$L plot --runs "$OUT" --eval release --out "$RES/step_grid"
