"""Table and curves of the robot_sim_lift.sh runs: per-step latency, realised updates per
env step, env steps/s and eval success, through the robot server vs in-process.

Writes OUT_DIR/table.md (per run), OUT_DIR/lift_curves.png and curves.csv (eval success
vs env steps, mean +/- std over seeds per env).

Usage: python benchmarks/robot_sim_table.py RUNS_ROOT "COMMAND" [OUT_DIR]
"""

from __future__ import annotations

import csv
import sys
import time
from pathlib import Path

import numpy as np
import yaml

from latentnn.experiments import stats

FINAL_EVALS = 3  # final success: the mean of the last 3 evaluations (the report's rule)


def column(path: Path, key: str) -> list[float]:
    if not path.exists():
        return []
    with path.open(newline="") as f:
        return [float(r[key]) for r in csv.DictReader(f) if r.get(key)]


def write_curves(curves: dict[str, list], out: Path) -> None:
    """lift_curves.png and curves.csv: eval success vs env steps, mean +/- std per env."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    grid = stats.common_grid([s for runs in curves.values() for s, _ in runs], num=24)
    fig, ax = plt.subplots(figsize=(6, 4))
    lines = ["step,env,mean,std,n"]
    for env, runs in sorted(curves.items()):
        mean, std, n = stats.curve_band(runs, grid)
        ax.plot(grid, mean, label=f"{env} ({len(runs)} seeds)")
        ax.fill_between(grid, mean - std, mean + std, alpha=0.2)
        lines += [f"{g},{env},{m:.4f},{d:.4f},{k}" for g, m, d, k in zip(grid, mean, std, n)]
    ax.set_xlabel("env steps")
    ax.set_ylabel("eval success rate")
    ax.set_ylim(-0.05, 1.05)
    ax.set_title("Lift, full, 10 updates / env step: robot server vs in-process")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "lift_curves.png", dpi=120)
    plt.close(fig)
    (out / "curves.csv").write_text("\n".join(lines) + "\n")


def main() -> None:
    root, command = Path(sys.argv[1]), sys.argv[2]
    out = Path(sys.argv[3]) if len(sys.argv) > 3 else Path("benchmarks/results/robot_sim")
    out.mkdir(parents=True, exist_ok=True)
    rows, methods, curves = [], set(), {}
    for run in sorted(p for p in root.glob("*/seed*") if p.is_dir()):
        methods.add(yaml.safe_load((run / "config.yaml").read_text())["train"]["method"])
        lat = column(run / "robot.csv", "robot/latency_ms")
        ups = column(run / "train.csv", "time/updates_per_step")
        sps = column(run / "train.csv", "time/steps_per_sec")
        lag = column(run / "train.csv", "time/policy_lag")
        steps = column(run / "eval.csv", "step")
        succ = column(run / "eval.csv", "eval/success_rate")
        clock = column(run / "eval.csv", "eval/wall_clock_s")
        faults = column(run / "robot.csv", "robot/fault")
        curves.setdefault(run.parent.name, []).append((steps, succ))
        evals = " ".join(f"{int(s)}:{x:.1f}" for s, x in zip(steps, succ)) or "-"
        lat_ms = f"{np.median(lat):.0f}" if lat else "-"
        fault_rate = f"{np.mean(faults):.3f}" if faults else "-"
        first80 = stats.steps_to_threshold(steps, succ) if steps else float("nan")
        final = f"{np.mean(succ[-FINAL_EVALS:]):.2f}" if succ else "-"
        minutes = f"{clock[-1] / 60:.0f}" if clock else "-"
        rows.append(
            f"| {run.parent.name} | {run.name} | {lat_ms} | {np.mean(ups):.2f} | "
            f"{np.mean(lag):.1f} | "
            f"{np.median(sps):.2f} | {fault_rate} | "
            f"{'-' if np.isnan(first80) else int(first80)} | {final} | "
            f"{int(steps[-1]) if steps else '-'} | {minutes} | {evals} |"
        )
    write_curves(curves, out)
    method = ", ".join(sorted(methods))
    md = [
        f"# Lift through the robot server vs in-process ({time.strftime('%Y-%m-%d')})",
        "",
        f"Command: `{command}`. Async mode, cpu preset, {method}, 5 scripted demos.",
        "Latency: median over logging windows of the mean step time of `RobotEnv` (request",
        "+ reply, recoveries included). Updates per step and env steps/s: means / medians of",
        "the logging windows (`time/updates_per_step`, `time/steps_per_sec`). Policy lag:",
        "mean of `time/policy_lag`, the updates between the weights that chose an action and",
        "the learner's when the step came in. `inprocess_paced`: in-process with",
        "`--env.min-step-s` equal to the server's injected latency (the same step time).",
        "",
        "First >= 0.8: env steps at the first evaluation with success >= 0.8. Final: mean of",
        f"the last {FINAL_EVALS} evaluations. Minutes: wall clock at the last evaluation (the",
        "run's own clock, over all its sessions).",
        "",
        "| env | seed | step latency ms | updates / env step | policy lag | env steps/s | "
        "fault rate | first >= 0.8 | final | last eval step | minutes | "
        "eval success (step:rate) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
        *rows,
        "",
    ]
    (out / "table.md").write_text("\n".join(md))
    print("\n".join(md))


if __name__ == "__main__":
    main()
