#!/usr/bin/env bash
# Copy the small files of every run under a sweep folder (config, CSVs, logs, sweep metadata;
# not checkpoints or TensorBoard) into a results folder, keeping the layout.
# usage: benchmarks/collect_run_files.sh sweeps/main benchmarks/results/lift_pointmaze_ladder_2026-12-15/runs
set -euo pipefail
src=$1 dst=$2
find "$src" -path '*/checkpoint' -prune -o -type f \
  \( -name config.yaml -o -name '*.csv' -o -name '*.json' -o -name log.txt \) -print |
  while read -r f; do
    rel=${f#"$src"/}
    mkdir -p "$dst/$(dirname "$rel")"
    cp "$f" "$dst/$rel"
  done
