"""A markdown report of a sweep: final success, aggregate IQM/mean with CIs, probability
of improvement of ``full``, and a sample-efficiency table like the paper's real-robot table.

Statistics use finished runs only (``done.json`` or a train.csv at the budget);
unfinished and crashed runs are listed, and every run is in ``runs.csv``.
A run's final success is the mean success rate of its last 3 evaluations. Writes
``report.md``, ``runs.csv``, ``final_success.csv``, ``aggregate.csv``,
``improvement.csv`` (P over final success), ``improvement_area.csv`` (P over the area
under the success curve) and ``efficiency.csv``.
"""

from __future__ import annotations

import csv
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from latentnn.errors import LatentnnError
from latentnn.experiments import stats
from latentnn.experiments.results import (
    EVAL_SOURCES,
    FINAL_EVALS,
    RunResult,
    group,
    load_runs,
    method_order,
)
from latentnn.experiments.runner import ERROR_FILE

BASELINE_TARGET = "full"


def fmt_number(x: float | None, digits: int = 2) -> str:
    """``x`` with ``digits`` decimals; "-" for None or NaN."""
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"


def _pm(values: Sequence[float], digits: int = 2) -> str:
    v = np.asarray([x for x in values if not math.isnan(x)], dtype=np.float64)
    if not len(v):
        return "-"
    return f"{v.mean():.{digits}f} ± {v.std():.{digits}f}"


def _ci(point: float, lo: float, hi: float) -> str:
    return "-" if math.isnan(point) else f"{point:.2f} [{lo:.2f}, {hi:.2f}]"


def markdown_table(head: Sequence[str], rows: Sequence[Sequence[Any]]) -> list[str]:
    """A markdown table's lines (and a blank one after it)."""
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(" --- " for _ in head) + "|"]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return lines + [""]


def _write_csv(path: Path, rows: list[dict[str, Any]], fields: Sequence[str]) -> None:
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(fields))
        w.writeheader()
        w.writerows(rows)


def _error_line(run: RunResult) -> str:
    path = run.path / ERROR_FILE
    if not path.exists():
        return ""
    lines = [s for s in path.read_text().splitlines() if s.strip()]
    return lines[-1].strip() if lines else ""


def run_rows(runs: list[RunResult]) -> list[dict[str, Any]]:
    rows = []
    for r in runs:
        rows.append(
            {
                "task": r.task,
                "method": r.label,
                "seed": r.seed,
                "status": r.status,
                "steps": r.steps,
                "budget": r.budget,
                "final_success": r.final_success,
                "first_success_step": r.first_success_step,
                "first_80_step": r.first_80_step,
                "convergence_step": r.convergence_step,
                "lowest_after_80": r.lowest_after_80,
                "online_bonus_before_success": r.online_bonus_before_success,
                "online_bonus_overall": r.online_bonus_overall,
                "elapsed_s": r.elapsed,
                "elapsed_estimated": r.elapsed_estimated,
                "model_share": r.model_share,
                "num_demos": r.num_demos,
                "demo_steps": r.demo_steps,
                "path": str(r.path),
            }
        )
    return rows


def _reached(values: list[float], digits: int = 0) -> str:
    got = [v for v in values if not math.isnan(v)]
    if not got:
        return f"not reached (0/{len(values)})"
    return f"{_pm(got, digits)} ({len(got)}/{len(values)})"


#: "success holds": every eval after the first >= 0.8 stays at least this high
HOLD_FLOOR = 0.6


def _held(lows: list[float]) -> str:
    """How many of the runs with evals after their first >= 0.8 never fell below
    ``HOLD_FLOOR`` after it."""
    if not lows:
        return "-"
    return f"{sum(v >= HOLD_FLOOR for v in lows)}/{len(lows)}"


def _counts(values: list[int | None]) -> str:
    got = sorted({v for v in values if v is not None})
    return "/".join(str(v) for v in got) if got else "?"


def build_report(
    runs_dir: Path,
    num_bootstrap: int = 2000,
    seed: int = 0,
    max_step: int | None = None,
    target: str = BASELINE_TARGET,
    evals: str = "ours",
) -> dict[str, Any]:
    """All tables of the report as lists of dicts, plus the markdown text (``"markdown"``).
    ``max_step``: compare every run as if its budget were at most that many env steps.
    ``evals``: which evaluations (``results.load_run``)."""
    runs = load_runs(runs_dir, max_step, evals)
    if not runs:
        raise LatentnnError(f"no run folders (with config.yaml) under {runs_dir}")
    per_run = run_rows(runs)
    done = [r for r in runs if r.finished]
    grouped = group(done)
    methods = sorted({r.label for r in runs}, key=method_order)

    final_rows, eff_rows = [], []
    for task, by_method in group(runs).items():
        for method, all_runs in by_method.items():
            fin = grouped.get(task, {}).get(method, [])
            scores = [r.final_success for r in fin]
            v = np.asarray([s for s in scores if not math.isnan(s)])
            area = np.asarray([a for a in (r.curve_area for r in fin) if not math.isnan(a)])
            final_rows.append(
                {
                    "task": task,
                    "method": method,
                    "n_runs": len(all_runs),
                    "n_finished": len(fin),
                    "mean": float(v.mean()) if len(v) else math.nan,
                    "std": float(v.std()) if len(v) else math.nan,
                    "area_mean": float(area.mean()) if len(area) else math.nan,
                    "area_std": float(area.std()) if len(area) else math.nan,
                }
            )
            first = [r.first_success_step for r in fin]
            conv = [r.convergence_step for r in fin]
            to80 = [r.first_80_step for r in fin]
            to80_min = [r.first_80_minutes for r in fin if r.eval_clock is not None]
            wall = [r.elapsed for r in fin if r.elapsed is not None]
            lows = [r.lowest_after_80 for r in fin if not math.isnan(r.lowest_after_80)]
            eff_rows.append(
                {
                    "task": task,
                    "method": method,
                    "num_demos": _counts([r.num_demos for r in all_runs]),
                    "demo_steps": _counts([r.demo_steps for r in all_runs]),
                    "n_finished": len(fin),
                    "first_success": _reached(first) if fin else "-",
                    "first_80": _reached(to80) if fin else "-",
                    "first_80_min": _reached(to80_min, 1) if to80_min else "-",
                    "convergence": _reached(conv) if fin else "-",
                    "wall_clock_min": _pm([w / 60 for w in wall], 1) if wall else "-",
                    "wall_clock_estimated": any(r.elapsed_estimated for r in fin),
                    "model_share": _pm([r.model_share for r in fin]),
                    "held": _held(lows),
                    "lowest_after_80": "/".join(f"{v:.2f}" for v in lows) or "-",
                    "online_bonus_before_success": _pm(
                        [r.online_bonus_before_success for r in fin]
                    ),
                    "online_bonus_overall": _pm([r.online_bonus_overall for r in fin]),
                }
            )

    def scores_of(method: str, score: str = "final_success") -> dict[str, list[float]]:
        return {t: [getattr(r, score) for r in bm.get(method, [])] for t, bm in grouped.items()}

    agg_rows = []
    for method in methods:
        sc = {t: s for t, s in scores_of(method).items() if s}
        iqm = stats.aggregate_ci(sc, "iqm", num_bootstrap, seed=seed)
        mean = stats.aggregate_ci(sc, "mean", num_bootstrap, seed=seed)
        agg_rows.append(
            {
                "method": method,
                "n_runs": sum(len(s) for s in sc.values()),
                "n_tasks": len(sc),
                "iqm": iqm[0],
                "iqm_lo": iqm[1],
                "iqm_hi": iqm[2],
                "mean": mean[0],
                "mean_lo": mean[1],
                "mean_hi": mean[2],
                "computed_by": stats.backend(sc),
            }
        )

    def improvement(score: str) -> list[dict[str, Any]]:
        rows: list[dict[str, Any]] = []
        if target not in methods:
            return rows
        x = {t: s for t, s in scores_of(target, score).items() if s}
        for other in methods:
            if other == target:
                continue
            y = {t: s for t, s in scores_of(other, score).items() if s}
            p, lo, hi = stats.probability_of_improvement_ci(x, y, num_bootstrap, seed=seed)
            common = set(x) & set(y)
            rows.append(
                {
                    "x": target,
                    "y": other,
                    "p": p,
                    "lo": lo,
                    "hi": hi,
                    "n_tasks": len(common),
                    "computed_by": stats.backend(
                        {t: x[t] for t in common}, {t: y[t] for t in common}
                    ),
                }
            )
        return rows

    report = {
        "runs": per_run,
        "final_success": final_rows,
        "aggregate": agg_rows,
        "improvement": improvement("final_success"),
        "improvement_area": improvement("curve_area"),
        "efficiency": eff_rows,
    }
    report["markdown"] = _markdown(Path(runs_dir), runs, report, num_bootstrap, evals)
    return report


def _markdown(
    runs_dir: Path, runs: list[RunResult], rep: dict[str, Any], num_bootstrap: int, evals: str
) -> str:
    n_done = sum(r.finished for r in runs)
    n_crash = sum(r.crashed for r in runs)
    out = [
        f"# Sweep report: {runs_dir}",
        "",
        f"{time.strftime('%Y-%m-%d %H:%M')}; {len(runs)} runs: {n_done} finished, "
        f"{len(runs) - n_done - n_crash} unfinished, {n_crash} crashed. Statistics use the "
        f"finished runs; a run's final success is the mean success rate of its last {FINAL_EVALS} "
        "evaluations.",
        "",
        *(
            [
                f"Evaluations: {EVAL_SOURCES[evals]}, not the runs' own. Runs without such "
                f"evaluations: {sum(len(r.eval_success) == 0 for r in runs)} (their final "
                "success is unknown and left out).",
                "",
            ]
            if evals in EVAL_SOURCES
            else []
        ),
        "## Final success rate",
        "",
        "Mean ± std (population std) over finished seeds. Area under the curve: the eval "
        "success curve's area over the budget per env step (linear between evaluations "
        "from 0 at step 0, the last value held to the budget), 1.0 = success from the "
        "start: it still separates methods that all end at 1.0.",
        "",
    ]
    out += markdown_table(
        ("task", "method", "finished / runs", "final success", "area under the curve"),
        [
            (
                r["task"],
                r["method"],
                f"{r['n_finished']}/{r['n_runs']}",
                _pm_row(r),
                _pm_row({"mean": r["area_mean"], "std": r["area_std"]}),
            )
            for r in rep["final_success"]
        ],
    )
    out += [
        "## Aggregate over tasks",
        "",
        f"IQM (mean of the middle 50% of runs) and mean of final success over all finished "
        f"runs; 95% percentile CIs from {num_bootstrap} stratified bootstrap resamples "
        "(runs resampled within each task). Computed by rliable where each task has the same "
        "number of runs of the method, else by latentnn's implementation of the same "
        "definitions (`computed by`).",
        "",
    ]
    out += markdown_table(
        ("method", "runs", "tasks", "IQM [95% CI]", "mean [95% CI]", "computed by"),
        [
            (
                r["method"],
                r["n_runs"],
                r["n_tasks"],
                _ci(r["iqm"], r["iqm_lo"], r["iqm_hi"]),
                _ci(r["mean"], r["mean_lo"], r["mean_hi"]),
                r["computed_by"],
            )
            for r in rep["aggregate"]
        ],
    )
    if rep["improvement"]:
        out += [
            f"## Probability of improvement of `{rep['improvement'][0]['x']}`",
            "",
            "P(X > Y): chance that a random finished run of X has a higher score than one "
            "of Y (ties count 1/2), averaged over tasks; 95% bootstrap CI. Scores: final "
            "success, and the area under the success curve (which counts how soon success "
            "came).",
            "",
        ]
        area = {r["y"]: r for r in rep["improvement_area"]}
        out += markdown_table(
            ("comparison", "P(X > Y), final success [95% CI]",
             "P(X > Y), area under the curve [95% CI]", "tasks", "computed by"),
            [
                (
                    f"{r['x']} > {r['y']}",
                    _ci(r["p"], r["lo"], r["hi"]),
                    _ci(area[r["y"]]["p"], area[r["y"]]["lo"], area[r["y"]]["hi"]),
                    r["n_tasks"],
                    r["computed_by"],
                )
                for r in rep["improvement"]
            ],
        )  # fmt: skip
    out += [
        "## Sample efficiency",
        "",
        "As the paper's real-robot table. Steps: mean ± std over the finished runs that "
        "reached it (reached / finished). First success: first evaluation with success "
        "rate > 0. First >= 80%: first evaluation with success rate >= 0.8. Convergence: "
        "first evaluation from which every later evaluation has success rate >= 0.8, with "
        "at least 3 of them. Minutes to first >= 80%: wall-clock at that evaluation (runs "
        "that log `eval/wall_clock_s`). Wall-clock: minutes per run (~ = estimated from "
        "train.csv throughput). Latent-model share: the fraction of that wall-clock spent in "
        "latent-model phases (model.csv `model/seconds`; method `full`).",
        "",
    ]
    out += markdown_table(
        (
            "task",
            "method",
            "demo trajectories",
            "demo steps",
            "steps to first success",
            "steps to first >= 80%",
            "minutes to first >= 80%",
            "steps to convergence",
            "wall-clock (min)",
            "latent-model share",
        ),
        [
            (
                r["task"],
                r["method"],
                r["num_demos"],
                r["demo_steps"],
                r["first_success"],
                r["first_80"],
                r["first_80_min"],
                r["convergence"],
                ("~" if r["wall_clock_estimated"] and r["wall_clock_min"] != "-" else "")
                + r["wall_clock_min"],
                r["model_share"],
            )
            for r in rep["efficiency"]
        ],
    )
    out += [
        "## Success that holds",
        "",
        f"Of the finished runs with evaluations after their first one >= 0.8: how many "
        f"stayed >= {HOLD_FLOOR} on every later evaluation, and each one's lowest later "
        "success rate.",
        "",
    ]
    out += markdown_table(
        ("task", "method", f"held >= {HOLD_FLOOR}", "lowest success after the first >= 80%"),
        [(r["task"], r["method"], r["held"], r["lowest_after_80"]) for r in rep["efficiency"]],
    )
    bonus_rows = [r for r in rep["efficiency"] if r["online_bonus_overall"] != "-"]
    if bonus_rows:
        out += [
            "## How selective the exploration bonus was",
            "",
            "Fraction of each sampled batch's online (non-demo) transitions that got the "
            "bonus (`explore/online_bonus_rate` in train.csv), averaged over the logged rows "
            "up to the first successful evaluation (all rows for a run that never succeeded) "
            "and over the whole run; mean ± std over the finished runs. A bonus that fires "
            "on most online transitions before any success does not tell the agent where "
            "the demonstrations went.",
            "",
        ]
        out += markdown_table(
            ("task", "method", "online bonus rate before the first success", "over the run"),
            [
                (
                    r["task"],
                    r["method"],
                    r["online_bonus_before_success"],
                    r["online_bonus_overall"],
                )
                for r in bonus_rows
            ],
        )
    pending = [r for r in runs if not r.finished]
    out += ["## Unfinished runs", ""]
    if not pending:
        out += ["None: every run reached its budget.", ""]
    else:
        out += markdown_table(
            ("run", "status", "steps / budget", "last success", "error"),
            [
                (
                    str(r.path),
                    r.status,
                    f"{r.steps}/{r.budget}",
                    fmt_number(r.last_success),
                    _error_line(r).replace("|", "/"),
                )
                for r in pending
            ],
        )
    return "\n".join(out)


def _pm_row(r: dict[str, Any]) -> str:
    if math.isnan(r["mean"]):
        return "-"
    return f"{r['mean']:.2f} ± {r['std']:.2f}"


def write_report(
    runs_dir: Path,
    out: Path,
    num_bootstrap: int = 2000,
    seed: int = 0,
    max_step: int | None = None,
    target: str = BASELINE_TARGET,
    evals: str = "ours",
) -> Path:
    """Write report.md and its CSVs to ``out``; returns the report's path."""
    rep = build_report(runs_dir, num_bootstrap, seed, max_step, target, evals)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for name in (
        "runs", "final_success", "aggregate", "improvement", "improvement_area", "efficiency"
    ):  # fmt: skip
        rows = rep[name]
        if rows:
            _write_csv(out / f"{name}.csv", rows, list(rows[0]))
    path = out / "report.md"
    path.write_text(rep["markdown"])
    return path
