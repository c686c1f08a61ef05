"""Per-run table of a sweep's `full` runs: latent-model phases and their seconds, the
model's share of the wall clock, the median SAC update and env step, and the learning
figures (markdown on stdout).

    .venv/bin/python benchmarks/model_share_table.py \
        benchmarks/results/lift_model_share_2026-12-22/runs
"""

from __future__ import annotations

import statistics
import sys
from pathlib import Path

from latentnn.experiments.report import fmt_number, markdown_table
from latentnn.experiments.results import load_runs, read_rows


def median_of(rows: list[dict], key: str) -> float:
    vals = [float(r[key]) for r in rows if r.get(key)]
    return statistics.median(vals) if vals else float("nan")


def main() -> None:
    root = Path(sys.argv[1])
    cols = [
        "variant", "seed", "latent phases", "model s", "s per update", "wall clock", "share",
        "SAC update ms", "env step ms", "first success", "first >= 80%", "converged", "final",
    ]  # fmt: skip
    rows = []
    for r in sorted(load_runs(str(root)), key=lambda r: (r.path.parts[-4], r.seed)):
        phases = read_rows(r.path / "model.csv")  # for the update counts
        secs = float(r.model_phase_seconds.sum())
        updates = [int(float(p["model/updates"])) for p in phases]
        train = read_rows(r.path / "train.csv")
        per_phase = f"{len(phases)} x {updates[0]}" if len(set(updates)) == 1 else str(updates)
        cells = [
            r.path.parts[-4],
            r.seed,
            per_phase,
            f"{secs:.0f}",
            f"{secs / sum(updates):.2f}",
            f"{r.elapsed / 60:.1f} min",
            f"{r.model_share:.3f}",
            fmt_number(median_of(train, "time/update_ms"), 0),
            fmt_number(median_of(train, "time/env_ms"), 1),
            fmt_number(r.first_success_step, 0),
            fmt_number(r.first_80_step, 0),
            fmt_number(r.convergence_step, 0),
            f"{r.final_success:.2f}",
        ]
        rows.append(cells)
    print("\n".join(markdown_table(cols, rows)))


if __name__ == "__main__":
    main()
