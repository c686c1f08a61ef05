#!/usr/bin/env bash
# Long-horizon sparse maze where exploration must matter (pointmaze_medium: 11-cell
# shortest path, 72-step episodes): rad, rad+is+vc and full, 10 scripted demos, 5 seeds,
# cpu preset, two lanes side by side on the 2 cores (one torch thread each; lane A seeds
# 0, 2, 4, lane B seeds 1, 3; LANES=A runs lane A alone). Seeds are the outer loop so that
# every method has about the same number of finished seeds whenever the machine stops;
# `latentnn sweep` is resumable: re-running this script continues where it left off (a
# larger BUDGET extends finished runs).
set -euo pipefail
cd "$(dirname "$0")/.."
L=.venv/bin/latentnn
BUDGET=${BUDGET:-20000}
OUT=${OUT:-sweeps/maze_medium}
METHODS=${METHODS:-rad+is+vc full rad}
lane() {  # seeds...
  for s in "$@"; do
    for m in $METHODS; do
      nice $L sweep --tasks pointmaze_medium --methods "$m" --seeds "$s" --preset cpu \
        --budget "$BUDGET" --num-demos 10 --out "$OUT" --demos-dir demos --workers 1
    done
  done
}
[ -f demos/pointmaze_medium.hdf5 ] ||
  $L collect --task pointmaze_medium --num-demos 10 --image-size 64 --out demos/pointmaze_medium.hdf5
LANES=${LANES:-AB}
[[ $LANES == *A* ]] && lane 0 2 4 &
[[ $LANES == *B* ]] && lane 1 3 &
wait
$L report --runs "$OUT" --target full --out benchmarks/results/maze_medium
$L plot --runs "$OUT" --out benchmarks/results/maze_medium
