"""One sweep run, executed inside a worker process (local pool or Ray task).

A run folder of a sweep holds, besides the usual run files (``config.yaml``,
``train.csv``, ``eval.csv``, ``checkpoint/``):

- ``sweep_run.json``: task, method, seed, budget and the demo file (with its
  demo count and total steps), written when the run starts;
- ``log.txt``: the trainer's messages (workers share one terminal, so each run
  writes its own log instead);
- ``done.json``: the trainer's summary, written once the budget is reached;
  a sweep skips runs whose ``done.json`` covers the budget;
- ``error.txt``: the traceback of the last failed attempt (removed when an
  attempt starts);
- ``.lock``: held while a process trains the run (``latentnn.runlock``; it keeps that
  process's pid).

This module imports torch lazily, so a spawned worker can set its thread
environment variables before torch is loaded.
"""

from __future__ import annotations

import contextlib
import json
import os
import threading
import time
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from latentnn.errors import LatentnnError  # (neither imports torch)
from latentnn.runlock import RunInUse, hold_run

DONE_FILE = "done.json"
ERROR_FILE = "error.txt"
META_FILE = "sweep_run.json"
LOG_FILE = "log.txt"


@dataclass
class RunSpec:
    """Everything a worker needs to train one (task, method, seed) cell of a sweep."""

    task: str
    method: str
    seed: int
    run_dir: str
    demos_path: str | None
    preset: str
    budget: int
    overrides: dict[str, str] = field(default_factory=dict)
    """Extra ``section.field`` overrides shared by every run of the sweep."""
    threads: int = 1
    """torch threads of this run (``train.num_threads``)."""
    demo_info: dict[str, Any] = field(default_factory=dict)
    """``num_demos`` and ``total_steps`` of the demo file (for the report)."""

    def config_overrides(self) -> dict[str, Any]:
        return {
            **self.overrides,
            "env.task": self.task,
            "train.method": self.method,
            "train.seed": self.seed,
            "train.steps": self.budget,
            "train.num_threads": self.threads,
        }

    def make_config(self):
        from latentnn.config import make_config

        return make_config(self.preset, self.config_overrides())


def read_json(path: Path) -> dict[str, Any] | None:
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


def write_json(path: Path, data: dict[str, Any]) -> None:
    """Write atomically (aside, then rename): a half-written done.json would read as done."""
    tmp = Path(f"{path}.tmp")
    tmp.write_text(json.dumps(data, indent=1, default=float))
    os.replace(tmp, path)


def is_finished(run_dir: Path, budget: int) -> bool:
    """True when ``done.json`` says the run reached ``budget`` env steps."""
    done = read_json(Path(run_dir) / DONE_FILE)
    return done is not None and int(done.get("step", -1)) >= budget


def set_thread_env(threads: int) -> None:
    """OpenMP/MKL thread counts; effective only before torch is imported in this process."""
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[var] = str(threads)


#: seconds a worker whose sweep process died gets to checkpoint (after SIGTERM) before it exits
ORPHAN_GRACE_S = 120.0

#: set while this process trains a run (``job_running``): an orphaned worker exits as soon
#: as it is clear, instead of waiting out ORPHAN_GRACE_S with its checkpoint already written
_JOB_RUNNING = threading.Event()


@contextlib.contextmanager
def job_running():
    """Marks this process as busy with a run for the orphan watchdog of ``init_worker``."""
    _JOB_RUNNING.set()
    try:
        yield
    finally:
        _JOB_RUNNING.clear()


def init_worker(threads: int, parent_pid: int, poll_s: float = 1.0) -> None:
    """Initializer of a sweep's worker processes: thread counts, and a watchdog so that a
    worker never outlives its sweep. Without it, a worker whose sweep process is killed
    goes on training, then blocks for ever on handing its result to the dead process. The
    watchdog sends the worker SIGTERM when its parent is gone (a run then checkpoints and
    stops, as on Ctrl-C) and ends the process once the run has stopped, at the latest
    ``ORPHAN_GRACE_S`` seconds later."""
    import signal

    from latentnn.runtime import watch_parent

    set_thread_env(threads)
    watch_parent(
        parent_pid,
        lambda: os.kill(os.getpid(), signal.SIGTERM),
        ORPHAN_GRACE_S,
        poll_s,
        busy=_JOB_RUNNING.is_set,
    )


def execute_run(spec: RunSpec) -> dict[str, Any]:
    """Train (or resume) one run; never raises for a failed run.

    Returns ``{"status": "done" | "interrupted" | "crashed" | "busy", "step",
    "last_success_rate", "error"}``. A crash leaves its traceback in ``<run>/error.txt``;
    ``busy``: another process holds the run folder (``latentnn.runlock``), nothing written.
    """
    with job_running():  # to the last file written: done.json
        return _execute_run(spec)


def _execute_run(spec: RunSpec) -> dict[str, Any]:
    try:
        with hold_run(Path(spec.run_dir)) as run_dir:
            return _execute_held_run(spec, run_dir)
    except RunInUse as e:  # another sweep or `latentnn train` has it: leave its files alone
        return {"status": "busy", "step": None, "last_success_rate": None, "error": str(e)}
    except (LatentnnError, OSError) as e:  # no usable run folder (a file there, no access)
        return {"status": "crashed", "step": None, "last_success_rate": None, "error": _line(e)}


def clear_sweep_error(run_dir: Path) -> None:
    """``latentnn train`` in a sweep's run folder (a resume by hand) is a new attempt: the
    traceback of the sweep's last failed one is stale (a sweep's own retry removes it in
    ``_execute_held_run``). Only a sweep's folder (it has ``sweep_run.json``) is touched: an
    ``error.txt`` a person keeps elsewhere stays."""
    if (run_dir / META_FILE).exists():
        (run_dir / ERROR_FILE).unlink(missing_ok=True)


def _execute_held_run(spec: RunSpec, run_dir: Path) -> dict[str, Any]:
    (run_dir / ERROR_FILE).unlink(missing_ok=True)
    write_json(run_dir / META_FILE, {**asdict(spec), "started": time.time()})
    set_thread_env(spec.threads)
    try:
        with (
            open(run_dir / LOG_FILE, "a", buffering=1) as log,
            contextlib.redirect_stdout(log),
            contextlib.redirect_stderr(log),
        ):
            summary = _train(spec, run_dir)
    except Exception as e:  # noqa: BLE001 - any failure of one run must not stop the sweep
        (run_dir / ERROR_FILE).write_text(traceback.format_exc())
        return {"status": "crashed", "step": None, "last_success_rate": None, "error": _line(e)}
    status = "interrupted" if summary["interrupted"] else "done"
    if status == "done":
        done = {
            **summary,
            "task": spec.task,
            "method": spec.method,
            "seed": spec.seed,
            "budget": spec.budget,
            "demos": spec.demos_path,
            **spec.demo_info,
            "finished": time.time(),
        }
        write_json(run_dir / DONE_FILE, done)
    return {
        "status": status,
        "step": summary["step"],
        "last_success_rate": summary["last_success_rate"],
        "error": None,
    }


def _train(spec: RunSpec, run_dir: Path) -> dict[str, Any]:
    from latentnn.checkpoint import find_checkpoint
    from latentnn.run import build_trainer

    cfg = spec.make_config()
    # a run with a checkpoint but no (sufficient) done.json was stopped or crashed: continue it
    resume = find_checkpoint(run_dir) is not None
    if resume:
        (run_dir / DONE_FILE).unlink(missing_ok=True)  # a done.json for a smaller budget
    demos = Path(spec.demos_path) if spec.demos_path else None
    trainer = build_trainer(cfg, demos, run_dir, resume=resume, progress=False)
    return trainer.run()


def _line(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[0] if text else ''}"
