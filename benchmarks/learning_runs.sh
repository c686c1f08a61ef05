#!/usr/bin/env bash
# The learning runs recorded in benchmarks/results/learning.md, as they were started
# (one torch thread each, because four runs shared the 2 cores). Curves and tables
# are then made with `latentnn plot` and `latentnn report` on the run folders.
set -euo pipefail
cd "$(dirname "$0")/.."
L=.venv/bin/latentnn
$L collect --task lift --num-demos 5 --out demos/lift.hdf5 --image-size 64
$L collect --task pointmaze --num-demos 10 --out demos/pointmaze.hdf5 --image-size 64
for m in rad+is+vc full; do
  $L train --task lift --preset cpu --method $m --demos demos/lift.hdf5 --steps 20000 --seed 0 \
    --run-dir runs/lift-$m-s0 --train.num-threads 1 --no-progress &
  $L train --task pointmaze --preset cpu --method $m --demos demos/pointmaze.hdf5 --steps 8000 \
    --seed 0 --run-dir runs/pointmaze-$m-s0 --train.num-threads 1 --latent.max-updates 500 \
    --no-progress &
done
wait
$L plot --runs runs --out benchmarks/results/learning
$L report --runs runs --out benchmarks/results/learning
