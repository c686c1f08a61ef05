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

import yaml

from latentnn.errors import LatentnnError
from latentnn.experiments.results import RunResult, load_runs
from latentnn.runlock import holder_pid, is_held

STATES = ("done", "reached", "running", "stopped", "crashed")
#: train.csv's throughput column (env steps per wall second over the last log interval)
RATE_KEY = "time/steps_per_sec"


@dataclass
class RunStatus:
    run: RunResult
    state: str
    pid: int | None
    steps_per_sec: float
    """NaN when train.csv has no rate yet."""
    logged_s_ago: float
    """Seconds since the run last wrote train.csv or eval.csv (NaN: neither exists)."""

    @property
    def eta_s(self) -> float:
        """Seconds to the budget at the recent speed (only while running; else NaN)."""
        if self.state != "running" or not self.steps_per_sec > 0:
            return math.nan
        return max(self.run.budget - self.run.steps, 0) / self.steps_per_sec


def _last_rate(path: Path) -> float:
    """The last ``time/steps_per_sec`` in train.csv, read from the file's tail only."""
    train = path / "train.csv"
    try:
        with train.open("rb") as f:
            head = f.readline().decode().strip().split(",")
            f.seek(0, 2)
            f.seek(max(f.tell() - 65536, 0))
            tail = f.read().decode(errors="replace").splitlines()
    except OSError:
        return math.nan
    if RATE_KEY not in head:
        return math.nan
    col = head.index(RATE_KEY)
    for line in reversed(tail[1:] if len(tail) > 1 else tail):
        cells = line.split(",")
        if len(cells) == len(head) and cells[col] not in ("", RATE_KEY):
            try:
                return float(cells[col])
            except ValueError:
                continue
    return math.nan


def run_status(run: RunResult, now: float | None = None) -> RunStatus:
    now = time.time() if now is None else now
    pid = holder_pid(run.path)
    if run.finished:
        state = "done"
    elif pid is not None or is_held(run.path):  # held, its pid not written yet
        state = "running"
    elif _reached_target(run):
        state = "reached"
    else:
        state = "crashed" if run.crashed else "stopped"
    stamps = [p.stat().st_mtime for p in (run.path / "train.csv", run.path / "eval.csv")
              if p.exists()]  # fmt: skip
    return RunStatus(
        run=run,
        state=state,
        pid=pid,
        steps_per_sec=_last_rate(run.path),
        logged_s_ago=now - max(stamps) if stamps else math.nan,
    )


def _reached_target(run: RunResult) -> bool:
    """The run's last evaluation met its ``train.stop_at_success`` (so it ended there)."""
    try:
        cfg = yaml.safe_load((run.path / "config.yaml").read_text())
        target = float(cfg["train"].get("stop_at_success") or 0.0)
    except (OSError, yaml.YAMLError, KeyError, TypeError, ValueError):
        return False
    return target > 0 and len(run.eval_success) > 0 and run.last_success >= target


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
    widths = [max(len(h), *(len(b[i]) for b in body)) for i, h in enumerate(head)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(head, widths)).rstrip()]
    lines.append("  ".join("-" * w for w in widths))
    lines += ["  ".join(c.ljust(w) for c, w in zip(b, widths)).rstrip() for b in body]
    counts = Counter(st.state for st in rows)
    done_steps = sum(min(st.run.steps, st.run.budget) for st in rows)
    budget = sum(st.run.budget for st in rows)
    summary = ", ".join(f"{counts[k]} {k}" for k in STATES if counts[k])
    lines.append(f"{len(rows)} runs: {summary}; {100 * done_steps / max(budget, 1):.0f}% of "
                 f"their env steps")  # fmt: skip
    return "\n".join(lines)
