"""Ablation sweeps: a (task x method x seed) grid of runs, resumable, on local workers or Ray.

    latentnn sweep --tasks lift,pointmaze --methods rad,rad+is,rad+is+vc,full --seeds 0-4 \
        --preset cpu --budget 30000 --out sweeps/ablation

Each run gets ``<out>/<task>/<method>/seed<k>/`` (method names are kept as
they are: ``+`` is legal on every common file system, and the folder then
reads like the ``--method`` flag). Demos come from ``<demos-dir>/<task>.hdf5``,
collected with the scripted policy when missing. Re-running the same command
skips runs whose ``done.json`` covers the budget, resumes runs that have a
checkpoint, and retries crashed ones; a crash is saved to ``<run>/error.txt``
and the other runs go on. A run that another process is training (two sweeps over
overlapping grids, or a ``latentnn train`` in the same folder: ``latentnn.runlock``) is
left alone and reported ``busy``.

Local runs go to a process pool (spawn context: each worker starts a fresh
interpreter, so its OpenMP thread count is set before torch loads). With
``--ray-address`` each run is one Ray task and Ray does the scheduling.
"""

from __future__ import annotations

import collections
import csv
import math
import multiprocessing
import os
import re
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any

import yaml

from latentnn.config import METHODS, make_config
from latentnn.errors import LatentnnError
from latentnn.experiments.runner import (
    DONE_FILE,
    ERROR_FILE,
    RunSpec,
    execute_run,
    init_worker,
    is_finished,
    read_json,
)
from latentnn.runlock import is_held, lock_pid

#: keys the grid sets itself; passing them as overrides is a mistake
GRID_KEYS = ("env.task", "train.method", "train.seed", "train.steps", "train.num_threads")


# ---- grid -----------------------------------------------------------------------
def parse_list(text: str, what: str) -> list[str]:
    items = [s.strip() for s in text.split(",") if s.strip()]
    if not items:
        raise LatentnnError(f"--{what} is empty: give a comma-separated list")
    return list(dict.fromkeys(items))


def parse_seeds(text: str) -> list[int]:
    """``"0-4"`` -> [0, 1, 2, 3, 4]; ``"0,3,7-8"`` -> [0, 3, 7, 8]."""
    seeds: list[int] = []
    for part in parse_list(text, "seeds"):
        m = re.fullmatch(r"(\d+)(?:-(\d+))?", part)
        if m is None or (m.group(2) is not None and int(m.group(2)) < int(m.group(1))):
            raise LatentnnError(f"--seeds: cannot read {part!r}; use e.g. 0-4 or 0,2,5")
        lo, hi = int(m.group(1)), int(m.group(2) or m.group(1))
        seeds += [s for s in range(lo, hi + 1) if s not in seeds]
    return seeds


def safe_name(text: str) -> str:
    """A folder name: letters, digits and ``. _ + -`` kept, anything else -> ``_``."""
    return re.sub(r"[^A-Za-z0-9._+-]", "_", text)


def run_dir_for(out: Path, task: str, method: str, seed: int) -> Path:
    return Path(out) / safe_name(task) / safe_name(method) / f"seed{seed}"


def expand_grid(
    tasks: Sequence[str],
    methods: Sequence[str],
    seeds: Sequence[int],
    out: Path,
    *,
    preset: str = "cpu",
    budget: int | None = None,
    overrides: dict[str, str] | None = None,
    demos_dir: Path = Path("demos"),
    threads: int = 1,
) -> list[RunSpec]:
    """One ``RunSpec`` per (task, method, seed), in that nesting order.

    Every config is resolved here (raises ``LatentnnError`` on a bad task,
    method or override) so a typo fails before any run starts.
    """
    # absolute paths: workers (Ray's especially) need not share the caller's working dir
    out, demos_dir = Path(out).resolve(), Path(demos_dir).resolve()
    overrides = dict(overrides or {})
    clash = [k for k in GRID_KEYS if k in overrides]
    if clash:
        raise LatentnnError(
            f"{', '.join(clash)} are set by the sweep grid: use --tasks, --methods, --seeds, "
            "--budget and --threads-per-run instead"
        )
    bad = [m for m in methods if m not in METHODS]
    if bad:
        raise LatentnnError(f"unknown method(s) {', '.join(bad)}: choose from {', '.join(METHODS)}")
    if budget is None:
        budget = make_config(preset, overrides | {"env.task": "fake"}).train.steps
    specs = []
    for task in tasks:
        for method in methods:
            for seed in seeds:
                spec = RunSpec(
                    task=task,
                    method=method,
                    seed=int(seed),
                    run_dir=str(run_dir_for(out, task, method, seed)),
                    demos_path=str(Path(demos_dir) / f"{safe_name(task)}.hdf5"),
                    preset=preset,
                    budget=int(budget),
                    overrides=overrides,
                    threads=threads,
                )
                spec.make_config()  # validate now
                specs.append(spec)
    return specs


# ---- status -------------------------------------------------------------------------
def last_eval(run_dir: Path) -> tuple[int | None, float | None]:
    """(step of the last train/eval row, last eval success rate) from the run's CSVs."""
    step, success = None, None
    for name in ("train.csv", "eval.csv"):
        path = Path(run_dir) / name
        if not path.exists():
            continue
        with path.open(newline="") as f:
            rows = list(csv.DictReader(f))
        if rows:
            step = max(step or 0, int(float(rows[-1]["step"])))
            if name == "eval.csv":
                success = float(rows[-1]["eval/success_rate"])
    return step, success


def run_state(spec: RunSpec) -> str:
    """``done``, ``running`` (another process holds it), ``partial`` (checkpoint, no
    done.json), ``crashed`` (error.txt) or ``new``."""
    from latentnn.checkpoint import find_checkpoint

    run_dir = Path(spec.run_dir)
    if is_finished(run_dir, spec.budget):
        return "done"
    if is_held(run_dir):
        return "running"
    if (run_dir / ERROR_FILE).exists():
        return "crashed"
    return "partial" if find_checkpoint(run_dir) is not None else "new"


# ---- execution ----------------------------------------------------------------------
Report = Callable[[RunSpec, dict[str, Any]], None]


def run_local(
    specs: Sequence[RunSpec],
    workers: int,
    on_result: Report,
    job: Callable[[RunSpec], dict[str, Any]] = execute_run,
) -> dict[str, dict]:
    """Run ``job(spec)`` for each spec on ``workers`` spawned processes, at most ``workers``
    in flight (``job`` must be importable by the workers).

    Keeping the window at ``workers`` means a worker that dies hard (out of
    memory, killed) breaks only the runs in flight: they are marked crashed
    (they resume from their checkpoints next time) and a fresh pool continues.
    """
    results: dict[str, dict] = {}
    queue = list(specs)
    ctx = multiprocessing.get_context("spawn")
    while queue:
        pool = ProcessPoolExecutor(
            max_workers=workers,
            mp_context=ctx,
            initializer=init_worker,
            initargs=(specs[0].threads, os.getpid()),
        )
        inflight: dict[Future, RunSpec] = {}
        broken = False
        try:
            while queue or inflight:
                while queue and len(inflight) < workers and not broken:
                    spec = queue.pop(0)
                    inflight[pool.submit(job, spec)] = spec
                if not inflight:
                    break
                finished, _ = wait(inflight, return_when=FIRST_COMPLETED)
                for fut in finished:
                    spec = inflight.pop(fut)
                    try:
                        res = fut.result()
                    except BrokenProcessPool:
                        broken = True
                        res = _died(spec, "its worker process died (out of memory? killed?)")
                    results[spec.run_dir] = res
                    on_result(spec, res)
                if broken and not inflight:
                    break
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
    return results


def _died(spec: RunSpec, why: str) -> dict[str, Any]:
    Path(spec.run_dir).mkdir(parents=True, exist_ok=True)
    (Path(spec.run_dir) / ERROR_FILE).write_text(f"{why}\n")
    return {"status": "crashed", "step": None, "last_success_rate": None, "error": why}


def run_ray(
    specs: Sequence[RunSpec], address: str, gpus_per_run: float, on_result: Report
) -> dict[str, dict]:
    """One Ray task per run (``num_cpus = threads``); Ray schedules them on the cluster."""
    try:
        import ray
    except ImportError:
        raise LatentnnError(
            "--ray-address needs Ray: pip install 'latentnn[ray]' (or 'ray[default]')"
        ) from None
    started_here = not ray.is_initialized()
    if started_here:
        # "local" starts a private instance; "auto" or host:port joins a running cluster
        kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
        if address != "local":
            kwargs["address"] = address
        try:
            ray.init(**kwargs)
        except (ConnectionError, RuntimeError, ValueError) as e:
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise LatentnnError(
                f"no Ray cluster reachable at --ray-address {address} ({first}); start one "
                f"with `ray get-auth-token --generate` then `ray start --head` (the same "
                f"token on every node), or use --ray-address local"
            ) from None
    try:
        threads = specs[0].threads if specs else 1
        task = ray.remote(execute_run).options(
            num_cpus=threads,
            num_gpus=gpus_per_run,
            # a retried run resumes from its checkpoint, so one retry of a dead worker is cheap
            max_retries=1,
            runtime_env={"env_vars": {"OMP_NUM_THREADS": str(threads)}},
        )
        pending = {task.remote(spec): spec for spec in specs}
        results: dict[str, dict] = {}
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                spec = pending.pop(ref)
                try:
                    res = ray.get(ref)
                except ray.exceptions.RayError as e:
                    res = _died(spec, f"Ray task failed: {str(e).strip().splitlines()[0]}")
                results[spec.run_dir] = res
                on_result(spec, res)
        return results
    finally:
        if started_here:
            ray.shutdown()


def default_workers(threads: int, async_mode: bool = False) -> int:
    """Runs side by side: one per ``threads`` cores, or per ``threads`` + 1 for async
    runs (their actor process takes a core of its own)."""
    per_run = max(1, threads) + (1 if async_mode else 0)
    return max(1, len(os.sched_getaffinity(0)) // per_run)


def run_sweep(
    specs: Sequence[RunSpec],
    *,
    workers: int | None = None,
    ray_address: str | None = None,
    gpus_per_run: float = 0.0,
    log: Callable[[str], None] = print,
) -> list[dict[str, Any]]:
    """Skip finished runs, run the rest; returns one status row per spec (grid order)."""
    todo, results = [], {}
    states = {spec.run_dir: run_state(spec) for spec in specs}
    for spec in specs:
        if states[spec.run_dir] == "done":
            results[spec.run_dir] = {"status": "skipped"}
        elif states[spec.run_dir] == "running":
            pid = lock_pid(spec.run_dir)
            who = f"pid {pid}" if pid is not None else "another process"
            why = f"in use by {who} (a sweep or `latentnn train` training it)"
            results[spec.run_dir] = {"status": "busy", "error": why}
        else:
            todo.append(spec)
    counts = collections.Counter(states.values())
    log(
        f"sweep: {len(specs)} runs, {counts['done']} already finished, "
        f"{counts['partial']} to resume, {counts['crashed']} to retry"
        + (f", {counts['running']} in use by another process" if counts["running"] else "")
    )

    def on_result(spec: RunSpec, res: dict[str, Any]) -> None:
        what = res["status"] + (f": {res['error']}" if res.get("error") else "")
        log(f"  {spec.task} {spec.method} seed {spec.seed}: {what}")

    t0 = time.perf_counter()
    try:
        if todo and ray_address:
            results |= run_ray(todo, ray_address, gpus_per_run, on_result)
        elif todo:
            is_async = todo[0].overrides.get("train.mode") == "async"
            n = min(workers or default_workers(todo[0].threads, is_async), len(todo))
            log(
                f"sweep: {len(todo)} runs on {n} local worker(s), {todo[0].threads} thread(s) "
                f"each{' + an actor process' if is_async else ''}"
            )
            results |= run_local(todo, n, on_result)
    except KeyboardInterrupt:
        # the workers got the same SIGINT: running trainers checkpoint and stop
        log("sweep: interrupted; re-run the same command to resume")
        for spec in todo:
            if spec.run_dir not in results and run_state(spec) != "done":
                results[spec.run_dir] = {"status": "interrupted"}
    log(f"sweep: {(time.perf_counter() - t0) / 60:.1f} min")
    return [status_row(spec, results.get(spec.run_dir, {})) for spec in specs]


def status_row(spec: RunSpec, result: dict[str, Any]) -> dict[str, Any]:
    step, success = last_eval(Path(spec.run_dir))
    done = read_json(Path(spec.run_dir) / DONE_FILE)
    if done is not None:
        step = int(done["step"])
    status = result.get("status") or run_state(spec)
    return {
        "task": spec.task,
        "method": spec.method,
        "seed": spec.seed,
        "status": status,
        "steps": step,
        "last_success": success,
        "error": result.get("error"),
    }


def format_table(rows: Sequence[dict[str, Any]]) -> str:
    head = ("task", "method", "seed", "status", "steps", "last success")
    body = [
        (
            r["task"],
            r["method"],
            str(r["seed"]),
            r["status"],
            "-" if r["steps"] is None else str(r["steps"]),
            "-"
            if r["last_success"] is None or math.isnan(r["last_success"])
            else f"{r['last_success']:.2f}",
        )
        for r in rows
    ]
    return "\n".join(text_table(head, body))


def text_table(head: Sequence[str], body: Sequence[Sequence[str]]) -> list[str]:
    """Left-aligned columns two spaces apart, a dashed rule under the head."""
    widths = [max(len(h), *(len(b[i]) for b in body)) for i, h in enumerate(head)]
    rows = [head, ["-" * w for w in widths], *body]
    return ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]


def write_sweep_yaml(out: Path, specs: Sequence[RunSpec], command: str, **grid: Any) -> list[str]:
    """``<out>/sweep.yaml``: the grid, the command and the run folders (relative to out).

    Returns the run-defining settings (preset, overrides) that differ from
    an earlier sweep.yaml in ``out``: finished runs are kept as they were made.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    changed = []
    try:
        old = yaml.safe_load((out / "sweep.yaml").read_text()) or {}
    except (OSError, yaml.YAMLError):
        old = {}
    for key in ("preset", "overrides"):  # a new budget just extends the runs
        if key in old and key in grid and old[key] != grid[key]:
            changed.append(f"{key}: {old[key]!r} -> {grid[key]!r}")
    data = {
        "command": command,
        **grid,
        "updated": time.strftime("%Y-%m-%d %H:%M:%S"),
        "runs": [os.path.relpath(s.run_dir, out.resolve()) for s in specs],
    }
    (out / "sweep.yaml").write_text(yaml.safe_dump(data, sort_keys=False))
    return changed
