#!/usr/bin/env bash
# Lift, full with the release recipe and match (model retrained every 300 env steps to the
# MSE stop rule; o' embedded with a random crop, demo states o_1..o_T, d^2 < epsilon), cpu
# preset, 5 scripted demos, 10k env steps, against the recorded rad+is+vc runs (critic
# LayerNorm, benchmarks/results/stability/). Logs explore/bonus_rate and
# explore/online_bonus_rate over training and the latent model's share of the wall clock
# (model.csv model/seconds against eval.csv eval/wall_clock_s). SEEDS="0 1 2" by default;
# resumable (latentnn sweep).
set -euo pipefail
cd "$(dirname "$0")/.."
L=.venv/bin/latentnn
[ -f demos/lift.hdf5 ] || $L collect --task lift --num-demos 5 --out demos/lift.hdf5
for s in ${SEEDS:-0 1 2}; do
  nice $L sweep --tasks lift --methods full --seeds "$s" --preset cpu --budget 10000 \
    --out sweeps/lift_release_bonus --demos-dir demos --workers 1 --latent.recipe release
done
