"""Where the runs under a folder stand, while they train: ``latentnn status --runs DIR``.

One line per run (task, method [variant], seed): its state, env steps against its budget,
the last and best evaluation, the step of the first evaluation >= 0.8, the recent speed
(train.csv's last ``time/steps_per_sec``), the time left at that speed, and how long ago
the run last logged. States:

- ``done``: the budget is reached;
- ``reached``: it ended at its ``train.stop_at_success`` target (the last evaluation);
- ``running``: a process holds the folder (``latentnn.runlock``; its pid is shown);
- ``stopped``: unfinished and nobody holds it (a ``--resume`` or the same sweep goes on);
- ``crashed``: like stopped, with ``error.txt`` from the last attempt.

Reads the run files only; safe beside running trainers.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from latentnn.errors import LatentnnError
from latentnn.experiments.results import RunResult, load_runs
from latentnn.experiments.sweep import text_table
from latentnn.runlock import is_held, lock_pid

STATES = ("done", "reached", "running", "stopped", "crashed")


@dataclass
class RunStatus:
    run: RunResult
    state: str
    pid: int | None
    logged_s_ago: float
    """Seconds since the run last wrote train.csv or eval.csv (NaN: neither exists)."""

    @property
    def steps_per_sec(self) -> float:
        """The recent speed (``RunResult.steps_per_sec``; NaN when none is logged yet)."""
        return self.run.steps_per_sec

    @property
    def eta_s(self) -> float:
        """Seconds to the budget at the recent speed (only while running; else NaN)."""
        if self.state != "running" or not self.steps_per_sec > 0:
            return math.nan
        return max(self.run.budget - self.run.steps, 0) / self.steps_per_sec


def run_status(run: RunResult, now: float | None = None) -> RunStatus:
    now = time.time() if now is None else now
    held = is_held(run.path)
    if run.finished:
        state = "done"
    elif held:
        state = "running"
    elif run.reached_target:
        state = "reached"
    else:
        state = "crashed" if run.crashed else "stopped"
    stamps = [p.stat().st_mtime for p in (run.path / "train.csv", run.path / "eval.csv")
              if p.exists()]  # fmt: skip
    return RunStatus(
        run=run,
        state=state,
        pid=lock_pid(run.path) if held else None,  # None: held, its pid not written yet
        logged_s_ago=now - max(stamps) if stamps else math.nan,
    )


def collect_status(root: Path) -> list[RunStatus]:
    root = Path(root)
    if not root.is_dir():
        raise LatentnnError(f"--runs {root} is not a folder")
    runs = load_runs(root)
    if not runs:
        raise LatentnnError(f"no runs under {root} (a run folder holds config.yaml)")
    now = time.time()
    return [run_status(r, now) for r in runs]


def _duration(s: float) -> str:
    if not math.isfinite(s):
        return "-"
    if s < 90:
        return f"{s:.0f} s"
    if s < 5400:
        return f"{s / 60:.0f} min"
    return f"{s / 3600:.1f} h"


def _rate(x: float) -> str:
    return "-" if math.isnan(x) else f"{x:.2f}"


def _step(x: float) -> str:
    return "-" if math.isnan(x) else str(int(x))


def format_status(rows: list[RunStatus]) -> str:
    head = ("task", "method", "seed", "state", "steps", "last", "best", "first 0.8",
            "steps/s", "left", "logged")  # fmt: skip
    body = []
    for st in rows:
        r = st.run
        best = float(r.eval_success.max()) if len(r.eval_success) else math.nan
        state = f"running (pid {st.pid})" if st.pid is not None else st.state
        body.append((
            r.task, r.label, str(r.seed), state,
            f"{r.steps}/{r.budget} ({100 * r.steps / max(r.budget, 1):.0f}%)",
            _rate(r.last_success), _rate(best), _step(r.first_80_step),
            "-" if st.state in ("done", "reached") else _rate(st.steps_per_sec),
            _duration(st.eta_s),
            "-" if math.isnan(st.logged_s_ago) else f"{_duration(st.logged_s_ago)} ago",
        ))  # fmt: skip
    lines = text_table(head, body)
    counts = Counter(st.state for st in rows)
    done_steps = sum(min(st.run.steps, st.run.budget) for st in rows)
    budget = sum(st.run.budget for st in rows)
    summary = ", ".join(f"{counts[k]} {k}" for k in STATES if counts[k])
    lines.append(f"{len(rows)} runs: {summary}; {100 * done_steps / max(budget, 1):.0f}% of "
                 f"their env steps")  # fmt: skip
    return "\n".join(lines)
