#!/usr/bin/env bash
# Issue 12's "success that holds" on Lift: rad+is+vc (cpu preset, critic LayerNorm, async
# loop), 5 seeds, 20k env steps, the current default against each lever on the same seeds:
#   base    the default (1-step TD targets, a' from the target encoder, tanh features);
#           its evaluations act online (eval.csv, as the default does) and an averaged
#           (Polyak) actor and encoder play the same episodes after each
#           (--agent.eval-average-tau 0.01 --train.eval-average-beside true:
#           eval_average.csv), the fourth lever, paired with base by trajectory; its
#           runs spend twice as long evaluating, so compare variants by env steps, not
#           by wall clock
#   n3      3-step TD targets (replay.n_step 3)
#   online  a' from the online encoder's features (agent.target_encoder false)
#   notanh  no tanh on the RL features (agent.feature_tanh false; the authors' encoder)
#   n3avg   n3 and base's averaged evaluations together (eval.csv acts online,
#           eval_average.csv with the averaged actor): on seed 0 the soonest to 80% (n3)
#           and the fewest dips below 0.6 after it (the averaged actor), combined; not in
#           the default VARIANTS (VARIANTS=n3avg)
# Each variant is its own resumable sweep under $OUT/<variant>/ (run it again to continue);
# two sweeps at a time share the cores (one torch thread each), variants in the order of
# VARIANTS. Then:
#   latentnn report --runs $OUT --target 'rad+is+vc [base]' --out benchmarks/results/lift_hold_2026-12-25
#   latentnn plot --runs $OUT --out benchmarks/results/lift_hold_2026-12-25
#   latentnn report --runs $OUT/base --eval average --out benchmarks/results/lift_hold_2026-12-25/averaged
# The target: every seed that reaches 0.8 stays >= 0.6 on every later eval, and the
# median steps to 0.8 is no worse than the base runs' (the report's "Success that holds"
# and "Sample efficiency" tables).
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-sweeps/lift_hold}
SEEDS=${SEEDS:-0-4}
BUDGET=${BUDGET:-20000}
VARIANTS=${VARIANTS:-base n3 online notanh}
common=(--tasks lift --methods rad+is+vc --seeds "$SEEDS" --preset cpu --budget "$BUDGET"
        --num-demos 5 --demos-dir demos --workers 1 --threads-per-run 1 --train.mode async)
flags() {
  case $1 in
    base) echo "--agent.eval-average-tau 0.01 --train.eval-average-beside true" ;;
    n3) echo "--replay.n-step 3" ;;
    online) echo "--agent.target-encoder false" ;;
    notanh) echo "--agent.feature-tanh false" ;;
    n3avg) echo "$(flags n3) $(flags base)" ;;
    *) echo "unknown variant $1" >&2; exit 2 ;;
  esac
}
lane() {
  for v in "$@"; do
    # shellcheck disable=SC2046
    nice -n 10 .venv/bin/latentnn sweep "${common[@]}" --out "$OUT/$v" $(flags "$v") \
      > "/tmp/lift_hold_$v.log" 2>&1
  done
}
read -ra vs <<< "$VARIANTS"
odd=() even=()
for i in "${!vs[@]}"; do
  if (( i % 2 )); then odd+=("${vs[$i]}"); else even+=("${vs[$i]}"); fi
done
lane "${even[@]}" &
[ ${#odd[@]} -gt 0 ] && lane "${odd[@]}" &
wait
