"""Table of the robot_sim_lift.sh runs: per-step latency, realised updates per env step,
env steps/s and eval success, through the robot server vs in-process.

Usage: python benchmarks/robot_sim_table.py RUNS_ROOT "COMMAND" [OUT_DIR]
"""

from __future__ import annotations

import csv
import sys
import time
from pathlib import Path

import numpy as np
import yaml


def column(path: Path, key: str) -> list[float]:
    if not path.exists():
        return []
    with path.open(newline="") as f:
        return [float(r[key]) for r in csv.DictReader(f) if r.get(key)]


def main() -> None:
    root, command = Path(sys.argv[1]), sys.argv[2]
    out = Path(sys.argv[3]) if len(sys.argv) > 3 else Path("benchmarks/results/robot_sim")
    out.mkdir(parents=True, exist_ok=True)
    rows, methods = [], set()
    for run in sorted(p for p in root.glob("*/seed*") if p.is_dir()):
        methods.add(yaml.safe_load((run / "config.yaml").read_text())["train"]["method"])
        lat = column(run / "robot.csv", "robot/latency_ms")
        ups = column(run / "train.csv", "time/updates_per_step")
        sps = column(run / "train.csv", "time/steps_per_sec")
        steps = column(run / "eval.csv", "step")
        succ = column(run / "eval.csv", "eval/success_rate")
        faults = column(run / "robot.csv", "robot/fault")
        evals = " ".join(f"{int(s)}:{x:.1f}" for s, x in zip(steps, succ)) or "-"
        lat_ms = f"{np.median(lat):.0f}" if lat else "-"
        fault_rate = f"{np.mean(faults):.3f}" if faults else "-"
        rows.append(
            f"| {run.parent.name} | {run.name} | {lat_ms} | {np.mean(ups):.2f} | "
            f"{np.median(sps):.2f} | {fault_rate} | {evals} |"
        )
    method = ", ".join(sorted(methods))
    md = [
        f"# Lift through the robot server vs in-process ({time.strftime('%Y-%m-%d')})",
        "",
        f"Command: `{command}`. Async mode, cpu preset, {method}, 5 scripted demos.",
        "Latency: median over logging windows of the mean step time of `RobotEnv` (request",
        "+ reply, recoveries included). Updates per step and env steps/s: means / medians of",
        "the logging windows (`time/updates_per_step`, `time/steps_per_sec`).",
        "",
        "| env | seed | step latency ms | updates / env step | env steps/s | fault rate | "
        "eval success (step:rate) |",
        "| --- | --- | --- | --- | --- | --- | --- |",
        *rows,
        "",
    ]
    (out / "README.md").write_text("\n".join(md))
    print("\n".join(md))


if __name__ == "__main__":
    main()
