"""Training against a robot server: robot/ metrics logged in both loop modes, and a
killed training run that resumes while the server notices and holds the arm."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from latentnn.checkpoint import find_checkpoint, load_state
from latentnn.cli import main

from .test_robot import serving


def robot_train_args(address: str, run_dir, *extra: str) -> list[str]:
    return [
        "train",
        "--preset",
        "debug",
        "--task",
        "robot",
        "--method",
        "rad",
        "--run-dir",
        str(run_dir),
        "--no-progress",
        "--robot.address",
        address,
        "--robot.sim-task",
        "point",
        "--env.max-steps",
        "20",
        "--train.eval-every",
        "3",
        "--train.num-eval-episodes",
        "1",
        "--train.log-every",
        "20",
        *extra,
    ]


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_train_against_a_robot_server_logs_robot_metrics(tmp_path, mode):
    with serving(session_timeout_s=2.0) as server:
        rc = main(
            robot_train_args(
                server.address, tmp_path / "run", "--steps", "80", "--train.mode", mode
            )
        )
        moves = server.stats["moves"]
    assert rc == 0
    state = load_state(find_checkpoint(tmp_path / "run"))
    assert state["counters"]["step"] == 80
    rows = list(csv.DictReader(open(tmp_path / "run" / "robot.csv")))
    latency = [float(r["robot/latency_ms"]) for r in rows if r.get("robot/latency_ms")]
    ok = [float(r["robot/status_ok"]) for r in rows if r.get("robot/status_ok")]
    assert latency and all(v > 0 for v in latency)
    assert ok and all(0.0 <= v <= 1.0 for v in ok)
    assert moves >= 80  # training steps, plus the evaluation episodes


def wait_for_checkpoint(run: Path, step: int, proc, timeout_s: float = 60) -> None:
    """Wait until ``run`` holds a checkpoint at ``step`` or later (training in ``proc``)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        ckpt = find_checkpoint(run) if run.exists() else None
        if ckpt is not None and load_state(ckpt)["counters"]["step"] >= step:
            return
        time.sleep(0.2)
    proc.kill()
    raise AssertionError(f"no checkpoint at step {step}: {proc.stderr.read()[-2000:]}")


class LineReader:
    """Collects a subprocess's output lines in a thread, so waits can be bounded."""

    def __init__(self, proc) -> None:
        self.lines: list[str] = []
        threading.Thread(target=self._read, args=(proc.stdout,), daemon=True).start()

    def _read(self, stream) -> None:
        for line in stream:
            self.lines.append(line.rstrip())

    def wait_for(self, pattern: str, timeout_s: float) -> str:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            for line in list(self.lines):
                if pattern in line:
                    return line
            time.sleep(0.05)
        raise AssertionError(f"no {pattern!r} within {timeout_s} s; got {self.lines[-5:]}")


def start_point_server(port: str, *extra: str):
    """``latentnn robot-server --sim point`` in a subprocess: (process, its output, address)."""
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "latentnn.cli",
            "robot-server",
            "--sim",
            "point",
            "--port",
            port,
            "--image-size",
            "32",
            "--duration-s",
            "120",
            *extra,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    out = LineReader(proc)
    address = out.wait_for("listening on", 30).split("listening on ")[1].split()[0]
    return proc, out, address


def test_kill9_of_the_training_client_server_holds_and_run_resumes(tmp_path):
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    server, out, address = start_point_server("0", "--session-timeout-s", "1.0")
    try:
        run = tmp_path / "run"
        args = [
            sys.executable,
            "-m",
            "latentnn.cli",
            *robot_train_args(address, run, "--steps", "200", "--train.checkpoint-every", "40"),
        ]
        train = subprocess.Popen(
            args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env, text=True
        )
        # wait for a checkpoint past step 40, then kill -9 mid-run
        wait_for_checkpoint(run, 40, train)
        train.send_signal(signal.SIGKILL)
        train.wait(10)
        # the server notices the silent client within its session timeout and holds
        out.wait_for("session released, arm holds", 10)
        resumed = subprocess.run(
            [*args, "--resume"], capture_output=True, text=True, env=env, timeout=120
        )
        assert resumed.returncode == 0, resumed.stderr[-2000:]
        assert load_state(find_checkpoint(run))["counters"]["step"] == 200
        assert Path(run, "train.csv").exists()
    finally:
        server.kill()
        server.wait(10)


def test_a_simulated_robot_run_takes_the_simulated_tasks_demos(fake_demos):
    from latentnn.config import make_config
    from latentnn.errors import LatentnnError
    from latentnn.run import load_run_demos

    cfg = make_config("debug", {"env.task": "robot", "robot.sim_task": "fake"})
    assert len(load_run_demos(cfg, fake_demos)) == 5
    cfg = make_config("debug", {"env.task": "robot", "robot.sim_task": "lift"})
    with pytest.raises(LatentnnError, match="holds fake demos, not robot or lift"):
        load_run_demos(cfg, fake_demos)


def test_kill9_of_the_server_ends_training_with_one_line_and_it_resumes(tmp_path):
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}

    server, _, address = start_point_server("0")
    port = address.rsplit(":", 1)[1]
    run = tmp_path / "run"
    args = [
        sys.executable,
        "-m",
        "latentnn.cli",
        *robot_train_args(
            address,
            run,
            "--steps",
            "160",
            "--train.checkpoint-every",
            "20",
            "--robot.timeout-s",
            "0.5",
            "--robot.recover-timeout-s",
            "1",
            "--robot.reset-timeout-s",
            "1",
            "--robot.connect-timeout-s",
            "1",
        ),
    ]
    train = subprocess.Popen(
        args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env
    )
    try:
        wait_for_checkpoint(run, 20, train)
        server.send_signal(signal.SIGKILL)
        server.wait(10)
        t0 = time.monotonic()
        _, err = train.communicate(timeout=60)  # bounded: every wait has a timeout
        assert train.returncode == 2 and time.monotonic() - t0 < 30
        assert "did not reset" in err.strip().splitlines()[-1]
        step = load_state(find_checkpoint(run))["counters"]["step"]
        assert 20 <= step < 160
        server, _, _ = start_point_server(port)  # the robot is back: resume
        resumed = subprocess.run(
            [*args, "--resume"], capture_output=True, text=True, env=env, timeout=120
        )
        assert resumed.returncode == 0, resumed.stderr[-2000:]
        assert load_state(find_checkpoint(run))["counters"]["step"] == 160
    finally:
        train.kill()
        server.kill()
        server.wait(10)


@pytest.mark.robosuite
def test_scripted_lift_demos_replay_through_a_simulated_robot_server():
    """The simulated arm applies each delta to its measured pose, as the in-process env
    does: a scripted Lift demo recorded in-process replays to success through the server."""
    pytest.importorskip("robosuite")
    from latentnn.config import RobotConfig
    from latentnn.demos.collect import collect_demos
    from latentnn.robot.env import RobotEnv
    from latentnn.robot.safety import SIM_LIMITS
    from latentnn.robot.sim_arm import SimArm

    episodes, _ = collect_demos("lift", 2, image_size=32, seed=0)
    arm = SimArm("lift", image_size=32)
    assert arm.tracks_measured
    try:
        with serving(arm=arm, limits=SIM_LIMITS) as server:
            env = RobotEnv(
                32,
                max_steps=40,
                robot=RobotConfig(address=server.address, sim_task="lift", timeout_s=5.0),
            )
            try:
                for k, ep in enumerate(episodes):
                    env.reset(seed=k)  # the seed collect_demos used for attempt k
                    for a in ep.actions:
                        _, _, term, trunc, info = env.step(a)
                        assert info["robot"]["status"] == "ok"  # nothing clipped
                        if term or trunc:
                            break
                    assert term and info["success"], f"demo {k} did not replay to success"
            finally:
                env.close()
    finally:
        arm.close()
