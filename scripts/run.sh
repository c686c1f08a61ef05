#!/usr/bin/env bash
# The main job on its defaults: set up, collect 5 scripted Lift demos, then a
# short real training run (cpu preset) that prints progress and eval success.
# Extra arguments go to `latentnn train` (e.g. --steps 20000 --method rad+is+vc).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export MUJOCO_GL=${MUJOCO_GL:-egl}
mkdir -p demos runs
[ -f demos/lift.hdf5 ] || .venv/bin/latentnn collect --task lift --num-demos 5 --out demos/lift.hdf5
RUN_DIR=${RUN_DIR:-runs/lift-full-seed0}
resume=()
[ -d "$RUN_DIR/checkpoint" ] && resume=(--resume)
.venv/bin/latentnn train --task lift --preset cpu --method full --demos demos/lift.hdf5 \
  --steps "${STEPS:-2000}" --seed 0 --run-dir "$RUN_DIR" "${resume[@]}" "$@"
