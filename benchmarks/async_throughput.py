"""Sync vs async training loop: env steps/s of whole runs (rendering, updates and evals
included), interleaved (sync, async, sync, async, ...) so drift hits both alike.

    MUJOCO_GL=egl .venv/bin/python benchmarks/async_throughput.py \
        --tasks lift,pointmaze,fake --steps 1500 --repeats 2 --out benchmarks/results/async

Each run is ``latentnn train`` in a subprocess (cpu preset, rad+is+vc, the task's demo
file from ``demos/``, default eval schedule) with nothing else running. Writes
``throughput.csv`` and ``throughput.md`` under ``--out``.
"""

from __future__ import annotations

import argparse
import csv
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

from latentnn.checkpoint import find_checkpoint, load_state

ROOT = Path(__file__).resolve().parents[1]


def mean_of(path: Path, key: str) -> float:
    with path.open(newline="") as f:
        vals = [float(r[key]) for r in csv.DictReader(f) if r.get(key)]
    return statistics.fmean(vals) if vals else float("nan")


def one_run(task: str, variant: str, steps: int, method: str, extra: list[str]) -> dict:
    """``variant``: ``sync``, ``async`` or ``async+FLAG=VALUE+...`` (more train flags)."""
    mode, *flags = variant.split("+")
    extra = [*extra, *(x for f in flags for x in f"--train.{f}".split("=", 1))]
    demos = ROOT / "demos" / f"{task}.hdf5"
    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "run"
        cmd = [
            sys.executable, "-m", "latentnn.cli", "train", "--task", task, "--preset", "cpu",
            "--method", method, "--demos", str(demos), "--steps", str(steps), "--run-dir",
            str(run), "--train.mode", mode, "--no-progress", *extra,
        ]  # fmt: skip
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True, timeout=7200)
        wall = time.perf_counter() - t0
        c = load_state(find_checkpoint(run))["counters"]
        train = run / "train.csv"
        return {
            "task": task,
            "mode": variant,
            "steps": c["step"],
            "evals": c["num_evals"],
            "elapsed_s": round(c["elapsed"], 1),
            "wall_s": round(wall, 1),
            "steps_per_s": round(c["step"] / c["elapsed"], 2),
            "updates_per_step": round(mean_of(train, "time/updates_per_step"), 3),
            "policy_lag": round(mean_of(train, "time/policy_lag"), 1),
            "env_ms": round(mean_of(train, "time/env_ms"), 1),
            "update_ms": round(mean_of(train, "time/update_ms"), 1),
        }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--tasks", default="lift,pointmaze,fake")
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument(
        "--variants",
        default="sync,async",
        help="comma-separated; each sync, async or async+FLAG=VALUE (train flags), e.g. "
        "async+eval-lead=400",
    )
    ap.add_argument("--method", default="rad+is+vc")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "async")
    ap.add_argument("extra", nargs="*", help="more `latentnn train` flags (after --)")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for task in args.tasks.split(","):
        for r in range(args.repeats):
            for variant in args.variants.split(","):
                row = one_run(task, variant, args.steps, args.method, args.extra)
                row["repeat"] = r
                rows.append(row)
                print(row, flush=True)
    with (args.out / "throughput.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    lines = [
        f"# Sync vs async loop: env steps/s of whole runs ({time.strftime('%Y-%m-%d')})",
        "",
        f"`{' '.join(sys.argv)}`; cpu preset, {args.method}, {args.steps} env steps per run "
        f"(evals, rendering and updates included), {torch.get_num_threads()} cores, runs "
        "interleaved sync/async, nothing else running.",
        "",
        "| task | variant | steps/s per repeat | vs sync | updates/step | policy lag (updates) |",
        "|---|---|---|---|---|---|",
    ]
    for task in args.tasks.split(","):
        here = [x for x in rows if x["task"] == task]
        sync = statistics.fmean(x["steps_per_s"] for x in here if x["mode"] == "sync")
        for variant in args.variants.split(","):
            v = [x for x in here if x["mode"] == variant]
            rate = statistics.fmean(x["steps_per_s"] for x in v)
            lines.append(
                f"| {task} | {variant} | {' / '.join(str(x['steps_per_s']) for x in v)} | "
                f"{rate / sync:.2f}x | {statistics.fmean(x['updates_per_step'] for x in v):.3f} | "
                f"{statistics.fmean(x['policy_lag'] for x in v):.1f} |"
            )
    (args.out / "throughput.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
