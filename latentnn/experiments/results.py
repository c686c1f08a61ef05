"""Read run folders (a sweep's, or any folder of ``latentnn train`` runs) for plots and reports.

A run is any folder under the root that holds ``config.yaml``. Its eval curve
comes from ``eval.csv`` (or, with ``evals="release"``, from ``eval_release.csv``: the
authors' protocol, ``train.release_eval_every``; with ``evals="average"``, from
``eval_average.csv``: the averaged policy, ``train.eval_average_beside``); it counts as
finished when ``done.json`` (written by ``latentnn sweep``) covers the config's budget, or, for runs
without one, when ``train.csv`` reached the budget.
"""

from __future__ import annotations

import csv
import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from latentnn.config import METHODS
from latentnn.experiments import stats
from latentnn.experiments.runner import DONE_FILE, ERROR_FILE, META_FILE, read_json


@dataclass
class RunResult:
    path: Path
    task: str
    method: str
    seed: int
    budget: int
    steps: int
    """Env steps reached (done.json, else the last train.csv / eval.csv row)."""
    eval_steps: np.ndarray
    """int64 [E]: env step of each evaluation."""
    eval_success: np.ndarray
    """float64 [E]: eval success rate at each evaluation."""
    finished: bool
    crashed: bool
    elapsed: float | None
    """Wall seconds: done.json ``elapsed``, else estimated from train.csv throughput."""
    elapsed_estimated: bool
    num_demos: int | None
    demo_steps: int | None
    eval_clock: np.ndarray | None = None
    """float64 [E]: wall seconds of the run at each evaluation (``eval/wall_clock_s``);
    None for runs logged without it."""
    variant: str = ""
    """Folders above a sweep's ``task/method/seedN`` under the report root (e.g. ``lr3e-4``
    for ``root/lr3e-4/lift/rad+is+vc/seed0``): runs of one method made with different
    settings are told apart by it."""
    bonus_steps: np.ndarray | None = None
    """int64 [T]: env step of each train.csv row that logged the exploration bonus's
    rates (method ``full``); None for runs without them."""
    online_bonus_rate: np.ndarray | None = None
    """float64 [T]: ``explore/online_bonus_rate`` at those rows: the fraction of each
    sampled batch's online (non-demo) transitions that got the bonus."""
    model_steps: np.ndarray | None = None
    """int64 [P]: env step at which each latent-model phase ran (model.csv; method
    ``full``); None for runs without a latent model."""
    model_phase_seconds: np.ndarray | None = None
    """float64 [P]: wall seconds of each of those phases (``model/seconds``)."""
    steps_per_sec: float = math.nan
    """train.csv's last ``time/steps_per_sec`` (the recent speed; NaN: none logged)."""
    stop_at_success: float = 0.0
    """The config's ``train.stop_at_success`` (0: the run goes to its budget)."""

    @property
    def reached_target(self) -> bool:
        """The last evaluation met ``stop_at_success``: the run ended there on purpose."""
        return (
            self.stop_at_success > 0
            and len(self.eval_success) > 0
            and self.last_success >= self.stop_at_success
        )

    @property
    def label(self) -> str:
        """``method``, or ``method [variant]``: the name runs are grouped under."""
        return f"{self.method} [{self.variant}]" if self.variant else self.method

    @property
    def status(self) -> str:
        if self.finished:
            return "done"
        return "crashed" if self.crashed else "unfinished"

    @property
    def first_success_step(self) -> float:
        return stats.steps_to_first_success(self.eval_steps, self.eval_success)

    @property
    def first_80_step(self) -> float:
        return stats.steps_to_threshold(self.eval_steps, self.eval_success)

    @property
    def first_80_minutes(self) -> float:
        """Wall-clock minutes to the first evaluation >= 0.8 (NaN if not reached or the
        run did not log its clock)."""
        if self.eval_clock is None:
            return math.nan
        return stats.steps_to_threshold(self.eval_clock, self.eval_success) / 60

    @property
    def lowest_after_80(self) -> float:
        """Lowest eval success after the first eval >= 0.8 (NaN: not reached, or none
        after it)."""
        return stats.lowest_after_threshold(self.eval_success)

    @property
    def convergence_step(self) -> float:
        return stats.steps_to_convergence(self.eval_steps, self.eval_success)

    @property
    def online_bonus_before_success(self) -> float:
        """Mean online bonus rate over the train.csv rows up to the first successful
        evaluation (all rows if none succeeded; NaN without bonus rows): how selective the
        bonus was while the policy had not yet found the goal."""
        if self.online_bonus_rate is None:
            return math.nan
        first = self.first_success_step
        keep = self.bonus_steps <= first if not math.isnan(first) else slice(None)
        rates = self.online_bonus_rate[keep]
        return float(rates.mean()) if len(rates) else math.nan

    @property
    def online_bonus_overall(self) -> float:
        """Mean online bonus rate over every train.csv row (NaN without bonus rows)."""
        if self.online_bonus_rate is None or not len(self.online_bonus_rate):
            return math.nan
        return float(self.online_bonus_rate.mean())

    @property
    def model_share(self) -> float:
        """Fraction of the run's wall clock spent training the latent model (NaN without
        model phases or a known wall clock): the model's cost as a user waits for it."""
        if self.model_phase_seconds is None or not self.elapsed:
            return math.nan
        return float(self.model_phase_seconds.sum() / self.elapsed)

    @property
    def curve_area(self) -> float:
        """Area under the eval success curve over the budget, per env step
        (``stats.curve_area``)."""
        return stats.curve_area(self.eval_steps, self.eval_success, self.budget)

    @property
    def last_success(self) -> float:
        """Success rate of the last evaluation (NaN when the run has none)."""
        return float(self.eval_success[-1]) if len(self.eval_success) else math.nan

    @property
    def final_success(self) -> float:
        """Mean success rate of the last ``FINAL_EVALS`` evaluations (fewer if the run has
        fewer; NaN when it has none): one evaluation of 10 episodes is too noisy to end a
        curve on."""
        tail = self.eval_success[-FINAL_EVALS:]
        return float(np.mean(tail)) if len(tail) else math.nan


#: evaluations averaged into a run's final success
FINAL_EVALS = 3


def read_rows(path: Path) -> list[dict[str, str]]:
    """The CSV's rows ([] if there is no file); a row cut short (a file being rewritten by
    a running trainer as a column appears) is left out."""
    if not path.exists():
        return []
    with path.open(newline="") as f:
        return [r for r in csv.DictReader(f) if None not in r.values() and None not in r]


def _elapsed_from_train_csv(rows: list[dict[str, str]]) -> float | None:
    """Sum of (steps between log rows) / steps_per_sec: wall time between the logs,
    evaluations and model phases included (the loop measures throughput on the wall clock)."""
    total, prev = 0.0, 0
    for r in rows:
        step, sps = int(float(r["step"])), r.get(RATE_KEY, "")
        if sps not in ("", None) and float(sps) > 0:
            total += (step - prev) / float(sps)
            prev = step
    return total if prev else None


#: train.csv's throughput column (env steps per wall second over the last log interval)
RATE_KEY = "time/steps_per_sec"
#: train.csv's column with the bonus rate over a batch's online transitions
BONUS_KEY = "explore/online_bonus_rate"
#: model.csv's column with the wall seconds of each latent-model phase
MODEL_SECONDS_KEY = "model/seconds"

#: which evaluation a report reads: the run's own, the authors' protocol or the averaged
#: policy's (if logged)
EVALS = {"ours": "eval", "release": "eval_release", "average": "eval_average"}
#: what each is, for reports: the file and the setting that writes it (none for ours)
EVAL_SOURCES = {
    "release": "the authors' release protocol (`train.release_eval_every`, eval_release.csv)",
    "average": "the averaged policy's (`train.eval_average_beside`, eval_average.csv)",
}


def load_run(path: Path, evals: str = "ours") -> RunResult | None:
    """One run folder, or None if ``config.yaml`` is unreadable. ``evals``: ``ours``
    (eval.csv), ``release`` (eval_release.csv, ``train.release_eval_every``) or ``average``
    (eval_average.csv, ``train.eval_average_beside``)."""
    path = Path(path)
    try:
        cfg = yaml.safe_load((path / "config.yaml").read_text())
    except (OSError, yaml.YAMLError):
        return None
    if not isinstance(cfg, dict) or "env" not in cfg or "train" not in cfg:
        return None
    budget = int(cfg["train"]["steps"])
    ns = EVALS[evals]
    rows = read_rows(path / f"{ns}.csv")
    eval_steps = np.array([int(float(r["step"])) for r in rows], dtype=np.int64)
    eval_success = np.array([float(r[f"{ns}/success_rate"]) for r in rows], dtype=np.float64)
    eval_clock = None
    if rows and all(r.get(f"{ns}/wall_clock_s") for r in rows):
        eval_clock = np.array([float(r[f"{ns}/wall_clock_s"]) for r in rows], dtype=np.float64)
    train = read_rows(path / "train.csv")
    bonus = [r for r in train if r.get(BONUS_KEY) not in ("", None)]
    bonus_steps = online_bonus = None
    if bonus:
        bonus_steps = np.array([int(float(r["step"])) for r in bonus], dtype=np.int64)
        online_bonus = np.array([float(r[BONUS_KEY]) for r in bonus], dtype=np.float64)
    phases = [
        r for r in read_rows(path / "model.csv") if r.get(MODEL_SECONDS_KEY) not in ("", None)
    ]
    model_steps = model_seconds = None
    if phases:
        model_steps = np.array([int(float(r["step"])) for r in phases], dtype=np.int64)
        model_seconds = np.array([float(r[MODEL_SECONDS_KEY]) for r in phases])
    steps = max([int(float(train[-1]["step"])) if train else 0, *eval_steps.tolist(), 0])
    done = read_json(path / DONE_FILE)
    meta = read_json(path / META_FILE) or {}
    # demos.json: written by every run; sweep metadata and done.json may add to it
    demo_info = {
        **(read_json(path / "demos.json") or {}),
        **(meta.get("demo_info") or {}),
        **(done or {}),
    }
    elapsed, estimated = None, False
    if done is not None:
        steps = int(done.get("step", steps))
        elapsed = float(done["elapsed"]) if done.get("elapsed") is not None else None
    if elapsed is None:
        elapsed, estimated = _elapsed_from_train_csv(train), True
    finished = steps >= budget
    rates = [float(r[RATE_KEY]) for r in train if r.get(RATE_KEY) not in ("", None)]
    return RunResult(
        path=path,
        task=str(cfg["env"]["task"]),
        method=str(cfg["train"]["method"]),
        seed=int(cfg["train"]["seed"]),
        budget=budget,
        steps=steps,
        eval_steps=eval_steps,
        eval_success=eval_success,
        eval_clock=eval_clock,
        finished=finished,
        crashed=(path / ERROR_FILE).exists() and not finished,
        elapsed=elapsed,
        elapsed_estimated=estimated and elapsed is not None,
        num_demos=_int_or_none(demo_info.get("num_demos")),
        demo_steps=_int_or_none(demo_info.get("demo_steps")),
        bonus_steps=bonus_steps,
        online_bonus_rate=online_bonus,
        model_steps=model_steps,
        model_phase_seconds=model_seconds,
        steps_per_sec=rates[-1] if rates else math.nan,
        stop_at_success=float(cfg["train"].get("stop_at_success") or 0.0),
    )


def truncate(run: RunResult, max_step: int) -> RunResult:
    """``run`` as if its budget had been ``min(budget, max_step)`` env steps: evaluations
    after ``max_step`` dropped; a run that got that far counts as finished; wall-clock
    pro rata (marked estimated). Compares methods run with different budgets at one."""
    if max_step >= run.budget:
        return run
    keep = run.eval_steps <= max_step
    per_row: dict[str, np.ndarray] = {}  # train.csv and model.csv series, cut too
    if run.bonus_steps is not None:
        cut = run.bonus_steps <= max_step
        per_row["bonus_steps"] = run.bonus_steps[cut]
        per_row["online_bonus_rate"] = run.online_bonus_rate[cut]
    if run.model_steps is not None:  # a phase at max_step ran before the step after it
        cut = run.model_steps < max_step
        per_row["model_steps"] = run.model_steps[cut]
        per_row["model_phase_seconds"] = run.model_phase_seconds[cut]
    reached = run.steps >= max_step
    elapsed = run.elapsed
    if elapsed is not None and reached and run.steps > max_step:
        elapsed = elapsed * max_step / run.steps
    return dataclasses.replace(
        run,
        budget=max_step,
        steps=min(run.steps, max_step),
        eval_steps=run.eval_steps[keep],
        eval_success=run.eval_success[keep],
        eval_clock=None if run.eval_clock is None else run.eval_clock[keep],
        finished=reached,
        crashed=run.crashed and not reached,
        elapsed=elapsed,
        elapsed_estimated=run.elapsed_estimated or elapsed != run.elapsed,
        **per_row,
    )


def _int_or_none(x: Any) -> int | None:
    return None if x is None else int(x)


def load_runs(root: Path, max_step: int | None = None, evals: str = "ours") -> list[RunResult]:
    """Every run folder under ``root`` (``root`` itself included), sorted by task, method
    (ablation-ladder order), seed; cut at ``max_step`` env steps if given (``truncate``);
    their curves from ``evals`` (``load_run``)."""
    root = Path(root)
    runs = []
    for cfg_path in sorted(root.rglob("config.yaml")):
        if "checkpoint" in cfg_path.parts[len(root.parts) :]:
            continue
        run = load_run(cfg_path.parent, evals)
        if run is None:
            continue
        parts = cfg_path.parent.relative_to(root).parts
        if len(parts) > 3 and parts[-3:] == (run.task, run.method, f"seed{run.seed}"):
            run = dataclasses.replace(run, variant="/".join(parts[:-3]))
        runs.append(run if max_step is None else truncate(run, max_step))
    return sorted(runs, key=lambda r: (r.task, method_order(r.label), r.seed, str(r.path)))


def method_order(label: str) -> tuple[int, str]:
    """Ablation-ladder order of the method, then the label (``method [variant]``)."""
    method = label.split(" [", 1)[0]
    return (METHODS.index(method) if method in METHODS else len(METHODS), label)


def group(runs: list[RunResult]) -> dict[str, dict[str, list[RunResult]]]:
    """task -> label (method [variant]) -> runs, in ablation-ladder order."""
    out: dict[str, dict[str, list[RunResult]]] = {}
    for r in runs:
        out.setdefault(r.task, {}).setdefault(r.label, []).append(r)
    return {
        t: dict(sorted(by_m.items(), key=lambda kv: method_order(kv[0])))
        for t, by_m in sorted(out.items())
    }
