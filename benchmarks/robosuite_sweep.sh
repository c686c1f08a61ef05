#!/usr/bin/env bash
# Issue 12's runs: the paper's four robosuite tasks at the cpu preset, async loop, with
# the authors' evaluation protocol logged beside ours (20 episodes every 2000 env steps,
# eval_release.csv). Per task: full and rad+is+vc with 3 seeds; on Stack and Move-Can
# also rad and rad+is with 2 seeds (where the paper's ablation separates them). Demos as
# the paper: Lift 5, Door 10, Stack 10, Move-Can 20 (scripted, collected on first use).
# Budgets: Lift 20k, Door 30k, Stack 50k, Move-Can 60k env steps (BUDGET_<TASK> to change).
# Two runs at a time (one torch thread each); seeds are the outer loop so every method
# has as many finished seeds whenever the machine stops; every sweep resumes where it
# left off when run again (a larger budget extends finished runs). Then, per task:
#   latentnn report --runs sweeps/robosuite/<task> --target 'rad+is+vc' ...
#   latentnn report --runs sweeps/robosuite/<task> --eval release ...
#   latentnn plot --runs sweeps/robosuite/<task> --out benchmarks/results/robosuite/<task>
#   TASKS="door stack" bash benchmarks/robosuite_sweep.sh
set -euo pipefail
cd "$(dirname "$0")/.."
L=${L:-.venv/bin/latentnn}
TASKS=${TASKS:-door stack move_can lift}
OUT=${OUT:-sweeps/robosuite}
declare -A BUDGET=([lift]=${BUDGET_LIFT:-20000} [door]=${BUDGET_DOOR:-30000}
                   [stack]=${BUDGET_STACK:-50000} [move_can]=${BUDGET_MOVE_CAN:-60000})
run() {  # task methods seeds
  nice $L sweep --tasks "$1" --methods "$2" --seeds "$3" --preset cpu \
    --budget "${BUDGET[$1]}" --out "$OUT/$1" --demos-dir demos --workers 2 \
    --threads-per-run 1 --train.mode async --train.release-eval-every 2000
}
for task in $TASKS; do
  for seed in 0 1 2; do
    run "$task" full,rad+is+vc "$seed"
    if [[ $task == stack || $task == move_can ]] && (( seed < 2 )); then
      run "$task" rad,rad+is "$seed"
    fi
  done
done
