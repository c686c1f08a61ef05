#!/usr/bin/env bash
# Long-horizon sparse maze where exploration must matter (pointmaze_medium: 11-cell
# shortest path, 72-step episodes): rad, rad+is+vc and full (and variants of full), 10
# scripted demos, cpu preset, two lanes side by side on the 2 cores (one torch thread
# each; lane A seeds 0, 2, 4, lane B seeds 1, 3; LANES=A runs lane A alone). Seeds are the
# outer loop so that every method has about the same number of finished seeds whenever
# the machine stops; `latentnn sweep` is resumable: re-running this script continues
# where it left off (a larger BUDGET extends finished runs).
#
# TASK, NUM_DEMOS and RESULTS run the same comparison on another task (e.g. the Lift rerun:
# TASK=lift NUM_DEMOS=5 BUDGET=10000 RUNS="full:full_fresh rad+is+vc" OUT=sweeps/lift_bonus
# RESULTS=benchmarks/results/lift_bonus).
#
# RUNS lists `method` or `method:variant` entries, in the order each seed runs them; a
# method's default settings go to $OUT/base, a variant's (flags in VARIANTS) to
# $OUT/<variant>, so `latentnn report --runs $OUT` tells them apart.
set -euo pipefail
cd "$(dirname "$0")/.."
L=${L:-.venv/bin/latentnn}
TASK=${TASK:-pointmaze_medium}
NUM_DEMOS=${NUM_DEMOS:-10}
BUDGET=${BUDGET:-8000}
OUT=${OUT:-sweeps/maze_medium_bonus}
RESULTS=${RESULTS:-benchmarks/results/maze_medium_bonus}
RUNS=${RUNS:-"full:full_meanimg_fg100 rad+is+vc rad full"}
declare -A VARIANTS=(
  # the mean image at the encoder's input and the foreground weight (the distance
  # table's configuration, benchmarks/results/distance_table/)
  [full_meanimg_fg100]="--latent.mean-image true --latent.fg-weight 100"
  # the same model budget as the paper's schedule over 8000 steps (2000 updates), spent
  # in phases every 1000 env steps, so the model has seen the states the agent visits (the
  # cpu preset's default since 2026-12-18; the flags keep this variant what it was)
  [full_fresh]="--latent.model-every 1000 --latent.max-updates 250"
  # 3-step TD targets (with full: each summed step's own bonus), e.g.
  # RUNS="full:n3 rad+is+vc:n3" (benchmarks/results/maze_n_step_actions_2026-12-18/); the
  # latent model as the cpu preset had it then (32-channel decoder, model-encoder strides
  # 2,1,1, batches of 128)
  [n3]="--replay.n-step 3 --latent.encoder-strides 2,1,1 --latent.decoder-channels 32 --latent.batch-size 128"
  # the same with the cheaper latent model the cpu preset has since (strides 2,2,2, a
  # 16-channel decoder, batches of 64): RUNS="full:cheap_n3"
  # (benchmarks/results/maze_cheap_model_2026-12-18/)
  [cheap_n3]="--replay.n-step 3 --latent.encoder-strides 2,2,2 --latent.decoder-channels 16 --latent.batch-size 64"
  # the same with the bonus as a potential (explore.shaping potential): RUNS="full:cheap_n3_potential"
  [cheap_n3_potential]="--replay.n-step 3 --latent.encoder-strides 2,2,2 --latent.decoder-channels 16 --latent.batch-size 64 --explore.shaping potential"
)
lane() {  # seeds...
  for s in "$@"; do
    for entry in $RUNS; do
      method=${entry%%:*} variant=${entry#*:}
      [ "$variant" = "$entry" ] && variant=base
      # shellcheck disable=SC2086  # the flags are words
      nice $L sweep --tasks "$TASK" --methods "$method" --seeds "$s" --preset cpu \
        --budget "$BUDGET" --num-demos "$NUM_DEMOS" --out "$OUT/$variant" --demos-dir demos --workers 1 \
        ${VARIANTS[$variant]:-}
    done
  done
}
[ -f "demos/$TASK.hdf5" ] ||
  $L collect --task "$TASK" --num-demos "$NUM_DEMOS" --image-size 64 --out "demos/$TASK.hdf5"
LANES=${LANES:-AB}
[[ $LANES == *A* ]] && lane 0 2 4 &
[[ $LANES == *B* ]] && lane 1 3 &
wait
$L report --runs "$OUT" --target "${TARGET:-full [base]}" --out "$RESULTS"
$L plot --runs "$OUT" --out "$RESULTS"
