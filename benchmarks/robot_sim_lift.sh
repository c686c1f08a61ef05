#!/usr/bin/env bash
# Issue 13's sim-server check: Lift through the robot protocol against the in-process env.
# For each seed, `latentnn robot-server --sim lift` (with the paper's ~0.5 s step:
# LATENCY=0.5) serves a simulated Panda on 127.0.0.1 and `latentnn train --task robot`
# learns through it in async mode at UPS updates per env step; the in-process run of the
# same seed uses the same settings. All runs go at once, one torch thread per learner, so
# server and in-process runs share the same load (absolute rates here drift between
# sessions). Episodes are Lift's 40 steps in both. Run folders go under $OUT; then a table
# of per-step latency, realised updates per step, env steps/s and eval success goes to
# benchmarks/results/robot_sim/. Resumable: rerun to continue.
set -euo pipefail
cd "$(dirname "$0")/.."
STEPS=${STEPS:-600}
SEEDS=${SEEDS:-0}
LATENCY=${LATENCY:-0.5}
UPS=${UPS:-10}
METHOD=${METHOD:-full}
OUT=${OUT:-runs/robot_sim}
PORT=${PORT:-5599}
# which to run: server, inprocess, inprocess_paced (in-process with the server's step time:
# --env.min-step-s LATENCY, so the policy lag is the server run's); server + inprocess default
ENVS=${ENVS:-server inprocess}
PY=${PY:-.venv/bin/python}
LN=${LN:-.venv/bin/latentnn}
[ -f demos/lift.hdf5 ] || $LN collect --task lift --num-demos 5 --out demos/lift.hdf5
mkdir -p "$OUT/server" "$OUT/inprocess" "$OUT/inprocess_paced"
pids=()
servers=()
trap 'kill "${servers[@]}" "${pids[@]}" 2>/dev/null || true' EXIT
resume() { [ -f "$1/config.yaml" ] && echo --resume || true; }
for seed in $SEEDS; do
  common=(--preset cpu --method "$METHOD" --demos demos/lift.hdf5 --seed "$seed"
          --steps "$STEPS" --no-progress --train.mode async --train.updates-per-step "$UPS"
          --train.num-threads 1 --env.max-steps 40)
  port=$((PORT + seed))
  srv="$OUT/server/seed$seed"
  inp="$OUT/inprocess/seed$seed"
  paced="$OUT/inprocess_paced/seed$seed"
  if [[ " $ENVS " == *" server "* ]]; then
    $LN robot-server --sim lift --port "$port" --fault-latency-s "$LATENCY" \
      --session-timeout-s 60 > "/tmp/robot_sim_server$port.log" 2>&1 &
    servers+=($!)
    $LN train --task robot --robot.address "tcp://127.0.0.1:$port" \
      --robot.sim-task lift --robot.timeout-s 5 --run-dir "$srv" $(resume "$srv") \
      "${common[@]}" >> "$srv.log" 2>&1 &
    pids+=($!)
  fi
  if [[ " $ENVS " == *" inprocess "* ]]; then
    $LN train --task lift --run-dir "$inp" $(resume "$inp") "${common[@]}" \
      >> "$inp.log" 2>&1 &
    pids+=($!)
  fi
  if [[ " $ENVS " == *" inprocess_paced "* ]]; then
    $LN train --task lift --run-dir "$paced" $(resume "$paced") "${common[@]}" \
      --env.min-step-s "$LATENCY" >> "$paced.log" 2>&1 &
    pids+=($!)
  fi
done
status=0
for p in "${pids[@]}"; do wait "$p" || status=1; done
$PY benchmarks/robot_sim_table.py "$OUT" \
  "STEPS=$STEPS SEEDS='$SEEDS' LATENCY=$LATENCY UPS=$UPS METHOD=$METHOD bash benchmarks/robot_sim_lift.sh"
exit $status
