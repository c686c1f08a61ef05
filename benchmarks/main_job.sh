#!/usr/bin/env bash
# The README's main job (scripts/run.sh) on seeds 0 1 2, one after the other, alone on
# the machine; then a table of each run's end (steps, last eval success, minutes of
# training) in benchmarks/results/main_job.md. SEEDS=... picks seeds; extra arguments go
# to scripts/run.sh (and from there to `latentnn train`).
set -euo pipefail
cd "$(dirname "$0")/.."
SEEDS=${SEEDS:-0 1 2}
OUT=${OUT:-runs/main_job}
for s in $SEEDS; do
  RUN_DIR="$OUT/pointmaze/rad+is+vc/seed$s" bash scripts/run.sh --seed "$s" --no-progress "$@" \
    > "/tmp/main_job_seed$s.log" 2>&1 || { echo "seed $s failed: /tmp/main_job_seed$s.log"; exit 1; }
  tail -n 3 "/tmp/main_job_seed$s.log"
done
.venv/bin/python - "$OUT" "$*" <<'EOF'
import sys, time
from pathlib import Path
from latentnn.checkpoint import find_checkpoint, load_state

root, extra = Path(sys.argv[1]), sys.argv[2]
rows = []
for run in sorted(root.glob("pointmaze/rad+is+vc/seed*")):
    c = load_state(find_checkpoint(run))["counters"]
    first = next((s for s, x in zip(c["history"]["eval_step"], c["history"]["eval_success"])
                  if x >= 0.8), None)
    rows.append(f"| {run.name} | {c['step']} | {c['last_success_rate']:.2f} | {first} | "
                f"{c['elapsed'] / 60:.1f} |")
md = [
    f"# The main job, 3 seeds ({time.strftime('%Y-%m-%d')})",
    "",
    f"`SEEDS='{' '.join(p.split('seed')[-1] for p in map(str, sorted(root.glob('pointmaze/rad+is+vc/seed*'))))}' "
    f"bash benchmarks/main_job.sh {extra}` (each seed `bash scripts/run.sh --seed S`), one run at "
    "a time on this 2-core machine. Minutes: training wall clock (`counters.elapsed`: demo "
    "collection and set-up excluded, evaluations included).",
    "",
    "| seed | env steps at the end | last eval success | first eval >= 0.8 at | minutes |",
    "|---|---|---|---|---|",
    *rows,
]
out = Path("benchmarks/results/main_job/runs.md")
out.write_text("\n".join(md) + "\n")
print("\n".join(md))
EOF
