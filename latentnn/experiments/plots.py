"""Learning curves: eval success rate vs env steps, one figure per task.

Each method's curve is the mean over seeds with a shaded +/- std band (the
paper's style). Seeds are put on a shared step grid first
(``stats.common_grid`` / ``stats.interpolate``); a run contributes only
within its own evaluated step range, so a partly finished run shortens
nothing but its own coverage (``n`` in the CSV counts the seeds at each step).

Writes ``<out>/<task>.png`` and ``<out>/<task>.csv`` (columns step, method,
mean, std, n), and for tasks with runs that logged the exploration bonus (method
``full``) ``<out>/<task>_bonus.png`` / ``.csv``: the bonus rate over each batch's
online transitions (``explore/online_bonus_rate``) against env steps, the same way.
"""

from __future__ import annotations

import csv
from collections.abc import Callable
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from latentnn.errors import LatentnnError  # noqa: E402
from latentnn.experiments.results import RunResult, group, load_runs  # noqa: E402
from latentnn.experiments.stats import common_grid, curve_band  # noqa: E402

#: the y label's suffix per evaluation (``results.EVALS``)
EVAL_LABELS = {"ours": "", "release": " (release protocol)", "average": " (averaged policy)"}
#: fixed colours so a method looks the same in every figure
COLORS = {
    "rad": "tab:gray",
    "rad+is": "tab:blue",
    "rad+is+vc": "tab:orange",
    "full": "tab:red",
    "coder": "tab:green",
}
LABELS = {
    "rad": "RAD",
    "rad+is": "RAD+IS",
    "rad+is+vc": "RAD+IS+VC",
    "full": "Ours (full)",
    "coder": "CoDER",
}


def eval_curve(run: RunResult) -> tuple[np.ndarray, np.ndarray] | None:
    return (run.eval_steps, run.eval_success) if len(run.eval_steps) else None


def bonus_curve(run: RunResult) -> tuple[np.ndarray, np.ndarray] | None:
    if run.bonus_steps is None or not len(run.bonus_steps):
        return None
    return run.bonus_steps, run.online_bonus_rate


def task_curves(
    by_method: dict[str, list[RunResult]], curve: Callable = eval_curve
) -> list[dict[str, float]]:
    """CSV rows (step, method, mean, std, n) for one task: each run's ``curve(run)``
    ((steps, values) or None), methods without any left out."""
    rows = []
    for method, runs in by_method.items():
        curves = [c for c in map(curve, runs) if c is not None]
        if not curves:
            continue
        grid = common_grid([c[0] for c in curves])
        mean, std, n = curve_band(curves, grid)
        for k, step in enumerate(grid):
            if n[k]:
                rows.append(
                    {
                        "step": int(step),
                        "method": method,
                        "mean": float(mean[k]),
                        "std": float(std[k]),
                        "n": int(n[k]),
                    }
                )
    return rows


#: colours of the curves that cannot have their method's own (no method has these)
SPARE_COLORS = ("tab:purple", "tab:brown", "tab:pink", "tab:olive", "tab:cyan")


def style(method: str, methods: list[str]) -> tuple[str | None, str]:
    """(colour, legend name) of a curve among the figure's ``methods``: a method's own
    colour, which a variant (``full [lr3e-4]``) keeps when it is its method's only curve;
    the curves that share a method, and methods without a colour, take the spare colours
    in the order of ``methods``, so no two curves look alike (None: matplotlib's next
    colour, past the spares)."""

    def shares(m: str) -> bool:
        b = m.partition(" [")[0]
        return b not in COLORS or sum(x.partition(" [")[0] == b for x in methods) > 1

    base, _, variant = method.partition(" [")
    name = LABELS.get(base, base) + (f" [{variant}" if variant else "")
    if not shares(method):
        return COLORS[base], name
    k = [m for m in methods if shares(m)].index(method)
    return (SPARE_COLORS[k] if k < len(SPARE_COLORS) else None), name


def plot_task(
    task: str, rows: list[dict[str, float]], path: Path, ylabel: str = "eval success rate"
) -> None:
    fig, ax = plt.subplots(figsize=(5.0, 3.6), dpi=120)
    methods = list(dict.fromkeys(r["method"] for r in rows))
    for method in methods:
        pts = [r for r in rows if r["method"] == method]
        seeds = max(r["n"] for r in pts)
        # draw only where every run has data: past the end of some runs' evals the
        # mean of the rest is not the method's curve (the CSV keeps those points, with n)
        pts = [r for r in pts if r["n"] == seeds]
        x = [r["step"] for r in pts]
        m = [r["mean"] for r in pts]
        lo = [max(0.0, r["mean"] - r["std"]) for r in pts]
        hi = [min(1.0, r["mean"] + r["std"]) for r in pts]
        color, name = style(method, methods)
        label = f"{name} (n={seeds})"
        # dots where a single run was evaluated (with several seeds the grid is shared)
        marker = "o" if seeds == 1 else None
        (line,) = ax.plot(x, m, color=color, label=label, lw=1.6, marker=marker, ms=3)
        ax.fill_between(x, lo, hi, color=line.get_color(), alpha=0.2, lw=0)
    ax.set_title(task)
    ax.set_xlabel("env steps")
    ax.set_ylabel(ylabel)
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def plot_runs(
    runs_dir: Path, out: Path, max_step: int | None = None, evals: str = "ours"
) -> list[Path]:
    """One PNG + CSV per task found under ``runs_dir`` (curves cut at ``max_step`` env
    steps if given, from ``evals``: ``results.load_run``); returns the paths written."""
    runs = load_runs(runs_dir, max_step, evals)
    if not runs:
        raise LatentnnError(f"no run folders (with config.yaml) under {runs_dir}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for task, by_method in group(runs).items():
        figures = [
            (task, task_curves(by_method), "eval success rate" + EVAL_LABELS[evals]),
            (
                f"{task}_bonus",
                task_curves(by_method, bonus_curve),
                "online transitions with the bonus",
            ),
        ]
        for name, rows, label in figures:
            if name != task and not rows:
                continue  # no run of this task logged the bonus
            csv_path = out / f"{name}.csv"
            with csv_path.open("w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=["step", "method", "mean", "std", "n"])
                w.writeheader()
                w.writerows(rows)
            written.append(csv_path)
            if rows:
                plot_task(task, rows, out / f"{name}.png", label)
                written.append(out / f"{name}.png")
    return written
