#!/usr/bin/env bash
# The PointMaze distance table with one process per seed, side by side (one torch thread
# each), then one pooled table: per-seed files NAME_seedS.{csv,log} and NAME.csv / NAME.md
# in benchmarks/results/distance_table/. Arguments after the script name go to every
# seed's `latentnn distance-table` (e.g. --set latent.fg_weight=100). A seed whose CSV is
# already there is not run again; a stopped seed goes on from its checkpoints
# (NAME_seedS.tmp.csv.ckpt/, every 100 updates) when the script is run again.
#   NAME=top72_fg100_pstd001 SEEDS="0 1 2" bash benchmarks/distance_table_seeds.sh \
#       --set latent.fg_weight=100 --set latent.posterior_init_std=0.01
set -euo pipefail
cd "$(dirname "$0")/.."
NAME=${NAME:?set NAME, the files prefix}
SEEDS=${SEEDS:-0 1 2}
UPDATES=${UPDATES:-1500}
DIR=${DIR:-benchmarks/results/distance_table}
mkdir -p "$DIR"
# the settings of the 2026-12-17 runs: 72 px top view, release recipe with lr 1e-3 and the
# encoder LayerNorm, no stop rule (every model gets exactly UPDATES updates)
common=(--seeds 1 --image-size 72 --cameras top --recipe release --threads 1
        --max-updates "$UPDATES" --set latent.stop_mse=0 --set latent.patience=100000
        --set latent.lr=1e-3 --set latent.encoder_layernorm=true)
csvs=() pids=()
trap 'kill "${pids[@]}" 2>/dev/null' INT TERM  # stopping the script stops its seeds
for s in $SEEDS; do
  csvs+=("$DIR/${NAME}_seed$s.csv")
  [ -f "$DIR/${NAME}_seed$s.csv" ] && continue
  # a seed's CSV appears only once its run has finished (the next call skips that seed)
  ( MUJOCO_GL=${MUJOCO_GL:-egl} OMP_NUM_THREADS=1 exec nice -n 5 .venv/bin/latentnn \
      distance-table "${common[@]}" --first-seed "$s" "$@" \
      --out "$DIR/${NAME}_seed$s.tmp.csv" >> "$DIR/${NAME}_seed$s.log" 2>&1 ) &
  pids+=($!)
done
failed=0
for i in "${!pids[@]}"; do wait "${pids[$i]}" || failed=1; done
for s in $SEEDS; do
  [ -f "$DIR/${NAME}_seed$s.tmp.csv" ] && mv "$DIR/${NAME}_seed$s.tmp.csv" "$DIR/${NAME}_seed$s.csv"
done
if [ "$failed" != 0 ]; then
  echo "distance_table_seeds: a seed failed (see $DIR/${NAME}_seed*.log); not pooling" >&2
  exit 1
fi
.venv/bin/latentnn distance-table --combine "${csvs[@]}" --out "$DIR/$NAME.csv" > "$DIR/$NAME.md"
cat "$DIR/$NAME.md"
