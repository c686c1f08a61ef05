#!/usr/bin/env bash
# Issue 13's sim-server check: Lift through the robot protocol against the in-process env.
# `latentnn robot-server --sim lift` (optionally with the paper's ~0.5 s step:
# LATENCY=0.5) serves a simulated Panda on 127.0.0.1; `latentnn train --task robot` learns
# through it in async mode at UPS updates per env step. The in-process run uses the same
# settings. Both write run folders under $OUT; then a table of per-step latency, realised
# updates per step, env steps/s and eval success goes to benchmarks/results/robot_sim/.
# Runs one after the other (each uses both cores). Resumable: rerun to continue.
set -euo pipefail
cd "$(dirname "$0")/.."
STEPS=${STEPS:-600}
SEED=${SEED:-0}
LATENCY=${LATENCY:-0.5}
UPS=${UPS:-10}
OUT=${OUT:-runs/robot_sim}
PORT=${PORT:-5599}
common=(--preset cpu --method rad+is+vc --demos demos/lift.hdf5 --seed "$SEED" --steps "$STEPS"
        --no-progress --train.mode async --train.updates-per-step "$UPS")
[ -f demos/lift.hdf5 ] || .venv/bin/latentnn collect --task lift --num-demos 5 --out demos/lift.hdf5
.venv/bin/latentnn robot-server --sim lift --port "$PORT" --fault-latency-s "$LATENCY" \
  --session-timeout-s 30 > /tmp/robot_sim_server.log 2>&1 &
server=$!
trap 'kill $server 2>/dev/null || true' EXIT
resume() { [ -f "$1/config.yaml" ] && echo --resume || true; }
.venv/bin/latentnn train --task robot --robot.address "tcp://127.0.0.1:$PORT" \
  --robot.sim-task lift --robot.timeout-s 5 --run-dir "$OUT/server/seed$SEED" \
  $(resume "$OUT/server/seed$SEED") "${common[@]}"
kill $server
if [ "${INPROCESS:-1}" = 1 ]; then
  .venv/bin/latentnn train --task lift --run-dir "$OUT/inprocess/seed$SEED" \
    $(resume "$OUT/inprocess/seed$SEED") "${common[@]}"
fi
.venv/bin/python benchmarks/robot_sim_table.py "$OUT" "STEPS=$STEPS SEED=$SEED LATENCY=$LATENCY UPS=$UPS bash benchmarks/robot_sim_lift.sh"
