#!/usr/bin/env bash
# Lift stability runs of 2026-12-15 (benchmarks/results/stability/): two changes aimed at Lift success
# that does not hold once reached, each rad+is+vc on Lift with the cpu preset, 5 scripted
# demos, 10k env steps, one `latentnn sweep` per run, the two lanes side by side on the 2 cores
# (one torch thread each). The baseline is the 2026-12-15 ladder runs' sweeps/main (benchmarks/lift_pointmaze_ladder.sh),
# copied (run folders only) to sweeps/s3/base so that one report compares all three. Then one
# run alone on the machine (two torch threads) for the wall-clock to 80%. (The cpu preset turns
# critic LayerNorm on since these runs; the flags below spell each variant out.)
set -euo pipefail
cd "$(dirname "$0")/.."
L=.venv/bin/latentnn
run() {  # variant seed extra-flags...
  local variant=$1 seed=$2
  shift 2
  $L sweep --tasks lift --methods rad+is+vc --seeds "$seed" --preset cpu --budget 10000 \
    --out "sweeps/s3/$variant" --demos-dir demos --workers 1 "$@"
}
SEEDS=${SEEDS:-0 1 2}
(for s in $SEEDS; do run lr3e-4 "$s" --agent.actor-lr 3e-4 --agent.critic-lr 3e-4 \
  --agent.critic-layernorm false; done) &
(for s in $SEEDS; do run critic-ln "$s" --agent.critic-layernorm true; done) &
wait
mkdir -p sweeps/s3/base
[ -e sweeps/s3/base/lift/rad+is+vc ] ||
  (cd sweeps/main && tar cf - --exclude=checkpoint lift/rad+is+vc) | (cd sweeps/s3/base && tar xf -)
$L report --runs sweeps/s3 --target 'rad+is+vc [critic-ln]' --out benchmarks/results/stability
$L plot --runs sweeps/s3 --out benchmarks/results/stability
# alone on the machine: wall-clock to the first eval >= 0.8 (eval.csv eval/wall_clock_s)
$L sweep --tasks lift --methods rad+is+vc --seeds 3 --preset cpu --budget 10000 \
  --out sweeps/s3_alone/critic-ln --demos-dir demos --workers 1 --threads-per-run 2 \
  --agent.critic-layernorm true
$L report --runs sweeps/s3_alone --out benchmarks/results/stability/alone
