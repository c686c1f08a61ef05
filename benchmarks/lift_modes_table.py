"""Per-seed table of the lift_modes.sh runs: eval success at 5k and 10k env steps (mean of
the last 3 evaluations at or before), first eval >= 0.8, wall clock and env steps/s.

Usage: python benchmarks/lift_modes_table.py [SWEEPS_DIR]   (default sweeps/lift_modes)
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import numpy as np

from latentnn.checkpoint import find_checkpoint, load_state


def at(steps: list[int], success: list[float], budget: int, reached: int) -> float | None:
    """Mean of the last 3 evals at or before ``budget``; None if the run (at ``reached``
    env steps) has not got there."""
    kept = [x for s, x in zip(steps, success) if s <= budget]
    if reached < budget or not kept:
        return None
    return float(np.mean(kept[-3:]))


def last_step(run: Path) -> int:
    with (run / "train.csv").open(newline="") as f:
        return max((int(float(r["step"])) for r in csv.DictReader(f)), default=0)


def main() -> None:
    root = Path(sys.argv[1] if len(sys.argv) > 1 else "sweeps/lift_modes")
    rows, by_mode = [], {}
    for run in sorted(root.glob("*/lift/rad+is+vc/seed*")):
        mode = run.parts[-4]
        ckpt = find_checkpoint(run)
        if ckpt is None or not (run / "eval.csv").exists():
            continue  # not started far enough
        with (run / "eval.csv").open(newline="") as f:
            evals = list(csv.DictReader(f))
        steps = [int(float(r["step"])) for r in evals]
        success = [float(r["eval/success_rate"]) for r in evals]
        c = load_state(ckpt)["counters"]
        first = next((s for s, x in zip(steps, success) if x >= 0.8), None)
        reached = max(c["step"], last_step(run))
        s5, s10 = at(steps, success, 5000, reached), at(steps, success, 10000, reached)
        by_mode.setdefault(mode, {"5k": [], "10k": []})
        for key, v in (("5k", s5), ("10k", s10)):
            if v is not None:
                by_mode[mode][key].append(v)
        fmt = lambda v: "-" if v is None else f"{v:.2f}"  # noqa: E731
        rows.append(
            f"| {mode} | {run.name} | {reached} | {fmt(s5)} | {fmt(s10)} | "
            f"{first if first is not None else '-'} | {c['elapsed'] / 60:.1f} | "
            f"{c['step'] / max(c['elapsed'], 1e-9):.2f} |"
        )
    print(
        "| mode | seed | env steps | success at 5k | at 10k | first eval >= 0.8 | "
        "minutes | env steps/s |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    print("\n".join(rows))
    print()
    print("| mode | success at 5k: mean +/- std (seeds) | at 10k |")
    print("| --- | --- | --- |")
    for mode, d in sorted(by_mode.items()):
        cells = [
            f"{np.mean(v):.2f} +/- {np.std(v):.2f} ({len(v)})" if v else "-"
            for v in (d["5k"], d["10k"])
        ]
        print(f"| {mode} | {cells[0]} | {cells[1]} |")


if __name__ == "__main__":
    main()
