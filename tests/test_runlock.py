"""One process at a time in a run folder: `latentnn train` and sweeps refuse a held one."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from latentnn.cli import main
from latentnn.experiments.runner import execute_run
from latentnn.experiments.sweep import expand_grid, run_state, run_sweep
from latentnn.runlock import RunInUse, hold_run, is_held
from tests.helpers import train_args

HOLD = """
import sys, time
from latentnn.runlock import hold_run
with hold_run(sys.argv[1]):
    print("held", flush=True)
    time.sleep(60)
"""


def _holder(run_dir: Path) -> subprocess.Popen:
    """Another process holding ``run_dir`` (it says so on stdout once it has the lock)."""
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLD, str(run_dir)], stdout=subprocess.PIPE, text=True
    )
    assert proc.stdout.readline().strip() == "held"
    return proc


def test_a_held_folder_is_refused_and_freed_when_its_holder_is_killed(tmp_path):
    run = tmp_path / "run"
    proc = _holder(run)
    try:
        assert is_held(run)
        with pytest.raises(RunInUse, match=f"in use by pid {proc.pid}"), hold_run(run):
            pass
    finally:
        proc.send_signal(signal.SIGKILL)  # a crash: no clean-up runs
        proc.wait(timeout=30)
    assert not is_held(run)
    with hold_run(run):  # the kernel dropped the dead holder's lock
        assert is_held(run)
        assert (run / ".lock").read_text().strip() == str(os.getpid())
    assert not is_held(run)


def test_a_probe_or_a_holder_ending_within_the_retry_window_does_not_refuse(tmp_path):
    import fcntl
    import threading

    run = tmp_path / "run"
    with hold_run(run):
        pass
    fd = os.open(run / ".lock", os.O_RDONLY)
    fcntl.flock(fd, fcntl.LOCK_SH)  # what `latentnn status` takes for an instant
    threading.Timer(0.3, os.close, (fd,)).start()
    with hold_run(run):  # waits out the probe instead of refusing
        assert is_held(run)


def test_without_flock_a_run_goes_on_unlocked_with_a_warning(tmp_path, monkeypatch, capsys):
    import errno

    from latentnn import runlock

    def no_flock(fd, mode):
        raise OSError(errno.ENOLCK, "No locks available")

    monkeypatch.setattr(runlock.fcntl, "flock", no_flock)
    with hold_run(tmp_path / "run") as run:
        assert not is_held(run)
    assert "no file locking" in capsys.readouterr().err


def test_train_and_sweep_runs_hold_their_folder_while_they_train(tmp_path, fake_demos, monkeypatch):
    from latentnn.experiments import runner
    from latentnn.train import Trainer

    seen = []

    def run(self):
        seen.append(is_held(self.run_dir))
        return {"interrupted": False, "reached_target": False, "step": 0, "episode": 0,
                "last_success_rate": float("nan"), "elapsed": 0.0}  # fmt: skip

    monkeypatch.setattr(Trainer, "run", run)
    assert main(train_args(fake_demos, tmp_path / "run", "--steps", "40")) == 0
    (spec,) = expand_grid(
        ["fake"], ["rad+is+vc"], [0], tmp_path / "sw", preset="debug", budget=40,
        demos_dir=fake_demos.parent,
    )  # fmt: skip
    monkeypatch.setattr(
        runner, "_train", lambda spec, run_dir: run(type("T", (), {"run_dir": run_dir}))
    )
    assert runner.execute_run(spec)["status"] == "done"
    assert seen == [True, True]
    assert not is_held(tmp_path / "run") and not is_held(spec.run_dir)


def test_train_into_a_held_run_is_one_error_line_and_touches_nothing(tmp_path, fake_demos, capsys):
    run = tmp_path / "run"
    assert main(train_args(fake_demos, run, "--steps", "40")) == 0

    def files() -> dict[str, int]:  # the run's own files (the lock file is the lock's)
        return {p.name: p.stat().st_mtime_ns for p in run.iterdir() if p.name != ".lock"}

    before = files()
    assert {"config.yaml", "train.csv", "checkpoint"} <= set(before)
    capsys.readouterr()
    with hold_run(run):
        code = main(train_args(fake_demos, run, "--steps", "80", "--resume"))
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "is in use by pid" in err[0]
    assert files() == before
    # a file where the run folder should be: one line, the file kept
    afile = tmp_path / "notes.txt"
    afile.write_text("mine")
    assert main(train_args(fake_demos, afile, "--steps", "40")) == 2
    assert "is a file, not a run folder" in capsys.readouterr().err
    assert afile.read_text() == "mine"
    # once free, the same command resumes
    assert main(train_args(fake_demos, run, "--steps", "80", "--resume")) == 0
    assert "done: 80 env steps" in capsys.readouterr().out


def test_a_sweep_leaves_a_held_run_alone_and_trains_the_rest(tmp_path, fake_demos):
    specs = expand_grid(
        ["fake"], ["rad+is+vc"], [0, 1], tmp_path / "sw", preset="debug", budget=40,
        overrides={"train.eval_every": "1"}, demos_dir=fake_demos.parent,
    )  # fmt: skip
    busy = Path(specs[1].run_dir)
    proc = _holder(busy)
    try:
        assert run_state(specs[1]) == "running"
        # a worker handed the held run anyway (the grid was read before the other
        # process took it) reports it busy and writes nothing there
        res = execute_run(specs[1])
        assert res["status"] == "busy" and f"pid {proc.pid}" in res["error"]
        lines: list[str] = []
        rows = run_sweep(specs, workers=1, log=lines.append)
        assert f"in use by pid {proc.pid}" in rows[1]["error"]
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    assert [r["status"] for r in rows] == ["done", "busy"]
    assert "1 in use by another process" in lines[0]
    assert sorted(p.name for p in busy.iterdir()) == [".lock"]
    assert run_state(specs[1]) == "new"  # free again: the next sweep trains it
    # a file where a run folder should be: that run crashed, in one line, the file kept
    (spec,) = expand_grid(
        ["fake"], ["rad+is+vc"], [5], tmp_path / "sw", preset="debug", budget=40,
        demos_dir=fake_demos.parent,
    )  # fmt: skip
    Path(spec.run_dir).parent.mkdir(parents=True, exist_ok=True)
    Path(spec.run_dir).write_text("mine")
    res = execute_run(spec)
    assert res["status"] == "crashed" and "is a file, not a run folder" in res["error"]
    assert Path(spec.run_dir).read_text() == "mine"
