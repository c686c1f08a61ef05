#!/usr/bin/env bash
# The paper's results-figure comparison at the cpu preset: full against its baselines
# (coder, modem, dreamerv2) on one TASK with the same scripted demos and budget, 3 seeds,
# two lanes side by side on the 2 cores (one torch thread each; lane A seeds 0 and 2,
# lane B seed 1). Seeds are the outer loop so every method has about as many finished
# seeds whenever the machine stops; `latentnn sweep` is resumable: re-running continues
# where it left off (a larger BUDGET extends finished runs). modem and dreamerv2 run with
# fixed-length episodes (their method default, as in the paper); full and coder with the
# paper's terminating episodes.
#   TASK=lift BUDGET=10000 bash benchmarks/baselines_sweep.sh
#   TASK=pointmaze BUDGET=5000 bash benchmarks/baselines_sweep.sh
#   TASK=pointmaze_medium BUDGET=20000 bash benchmarks/baselines_sweep.sh
set -euo pipefail
cd "$(dirname "$0")/.."
L=.venv/bin/latentnn
TASK=${TASK:-lift}
BUDGET=${BUDGET:-10000}
OUT=${OUT:-sweeps/baselines/$TASK}
METHODS=${METHODS:-full coder modem dreamerv2}
lane() {  # seeds...
  for s in "$@"; do
    for m in $METHODS; do
      nice $L sweep --tasks "$TASK" --methods "$m" --seeds "$s" --preset cpu \
        --budget "$BUDGET" --out "$OUT" --demos-dir demos --workers 1
    done
  done
}
LANES=${LANES:-AB}
[[ $LANES == *A* ]] && lane 0 2 &
[[ $LANES == *B* ]] && lane 1 &
wait
RES=benchmarks/results/baselines/$TASK
$L report --runs "$OUT" --target full --out "$RES"
$L plot --runs "$OUT" --out "$RES"
