#!/usr/bin/env bash
# The learning runs recorded in benchmarks/results/lift_pointmaze_learning.md and benchmarks/results/lift_pointmaze_ladder_2026-12-15/,
# as they were started on 2026-12-15: one `latentnn sweep` per run, two at a time on the 2 cores
# (one torch thread each), all into one sweep folder. Curves, tables and statistics are then
# made with `latentnn plot` and `latentnn report` on that folder.
set -euo pipefail
cd "$(dirname "$0")/.."
L=.venv/bin/latentnn
OUT=${OUT:-sweeps/main}
run() {  # task method seed budget
  $L sweep --tasks "$1" --methods "$2" --seeds "$3" --preset cpu --budget "$4" --out "$OUT" \
    --demos-dir demos --workers 1
}
# demos: 5 scripted Lift demos (94 steps), 10 PointMaze demos (316 steps), 64 px
[ -f demos/lift.hdf5 ] || $L collect --task lift --num-demos 5 --out demos/lift.hdf5 --image-size 64
[ -f demos/pointmaze.hdf5 ] ||
  $L collect --task pointmaze --num-demos 10 --out demos/pointmaze.hdf5 --image-size 64
$L sweep --tasks lift --methods rad+is+vc --seeds 0-1 --preset cpu --budget 10000 --out "$OUT" \
  --demos-dir demos --workers 2
(run lift rad+is+vc 2 10000; run lift full 0 6000; run pointmaze full 0 5000
  run pointmaze rad 0 5000; run pointmaze rad+is+vc 1 5000) &
(run lift rad 0 10000; run lift full 1 6000; run pointmaze rad+is+vc 0 5000
  run pointmaze rad+is 0 5000; run pointmaze full 1 5000) &
wait
$L plot --runs "$OUT" --out benchmarks/results/lift_pointmaze_ladder_2026-12-15
$L report --runs "$OUT" --out benchmarks/results/lift_pointmaze_ladder_2026-12-15
