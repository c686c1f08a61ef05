#!/usr/bin/env bash
# The main job on its defaults: set up, collect 10 scripted PointMaze (U-maze) demos, then
# train rad+is+vc (cpu preset) with acting and learning in two processes (train.mode async)
# until an evaluation reaches 80% success (at most 10k env steps), with progress bars for
# every phase; at the end it prints where the run folder, the success curve and the last
# eval video are. PointMaze, not Lift: Lift's 15-minute runs did not get there on 2 cores
# (benchmarks/results/main_job/README.md). Extra arguments go to `latentnn train` (e.g.
# --seed 1, --task lift --demos demos/lift.hdf5, --train.stop-at-success 0).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export MUJOCO_GL=${MUJOCO_GL:-egl}
L=.venv/bin/latentnn
mkdir -p demos runs
[ -f demos/pointmaze.hdf5 ] ||
  $L collect --task pointmaze --num-demos 10 --image-size 64 --out demos/pointmaze.hdf5
RUN_DIR=${RUN_DIR:-runs/pointmaze-main}
resume=()
[ -d "$RUN_DIR/checkpoint" ] && resume=(--resume)
$L train --task pointmaze --preset cpu --method rad+is+vc --demos demos/pointmaze.hdf5 \
  --steps "${STEPS:-10000}" --seed 0 --run-dir "$RUN_DIR" --train.mode async \
  --train.eval-every 3 --train.stop-at-success 0.8 --train.video-every-evals 1 \
  "${resume[@]}" "$@"
$L plot --runs "$RUN_DIR" --out "$RUN_DIR/plots" >/dev/null
video=$(ls "$RUN_DIR"/videos/*.mp4 2>/dev/null | tail -n 1 || true)
echo "run folder:    $RUN_DIR"
echo "success curve: $(ls "$RUN_DIR"/plots/*.png | head -n 1)"
echo "last eval:     ${video:-none (no evaluation yet)}"
