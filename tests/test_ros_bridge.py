"""``latentnn ros-bridge`` against a real ROS 1 master and a fake arm node.

The conversions run everywhere; the ``ros`` tests start ``rosmaster``,
``tests/ros_fake_arm.py`` and the bridge as subprocesses on 127.0.0.1 (free
ports), talk to the bridge with ``RobotClient`` / ``RobotEnv``, and check what
the fake arm received. Every process is killed at the end, also on failure.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import math
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from latentnn.config import RobotConfig
from latentnn.errors import LatentnnError
from latentnn.robot.client import RobotClient, RobotTimeout
from latentnn.robot.env import RobotEnv, robot_config_dict, robot_limits
from latentnn.robot.ros_convert import (
    franka_pose,
    image_to_rgb,
    matrix_to_quat,
    parse_pose,
    resize_square,
)
from latentnn.robot.safety import pose_violation, quat_angle, quat_conj, quat_mul

REPO = Path(__file__).resolve().parent.parent
HAVE_ROS = importlib.util.find_spec("rospy") is not None and shutil.which("rosmaster") is not None
ros = pytest.mark.skipif(
    not HAVE_ROS,
    reason="ROS 1 not found (rospy in the venv, rosmaster on PATH): run scripts/setup.sh as "
    "root (it apt-installs ros-core python3-rospy ... and links them into .venv)",
)

BOX = "0.3,-0.2,0.1,0.6,0.2,0.4"
MAX_STEP_M = 0.02
HOME = "0.45,0,0.25,1,0,0,0"  # also where the fake arm starts
ROBOT = RobotConfig(
    box=BOX,
    max_step_m=MAX_STEP_M,
    pos_gain=MAX_STEP_M,
    timeout_s=2.0,
    success="blue_patch",
    connect_timeout_s=5.0,
)
LIMITS = robot_limits(ROBOT)
SIZE = 32  # the smallest image size an env accepts
BRIDGE_NODE = "/latentnn_ros_bridge"


# ---- conversions (no ROS needed) -------------------------------------------------------
def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    return quat_mul(quat_mul(q, np.concatenate([v, [0.0]])), quat_conj(q))[:3]


def test_matrix_to_quat_inverts_rotation(rng):
    for _ in range(200):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        m = np.stack([rotate(q, e) for e in np.eye(3)], axis=1)  # columns: rotated axes
        assert quat_angle(matrix_to_quat(m), q) < 1e-6


def test_franka_pose_reads_column_major_transform():
    # 90 degrees about z, at (0.4, -0.1, 0.3): O_T_EE is the 4x4 matrix column by column
    t = np.array([[0, -1, 0, 0.4], [1, 0, 0, -0.1], [0, 0, 1, 0.3], [0, 0, 0, 1.0]])
    pose = franka_pose(t.T.reshape(-1))
    np.testing.assert_allclose(pose[:3], [0.4, -0.1, 0.3])
    s = math.sqrt(0.5)
    assert quat_angle(pose[3:], [0, 0, s, s]) < 1e-9


def test_image_to_rgb_handles_bgr_and_row_padding():
    bgr = np.array([[[1, 2, 3], [4, 5, 6]]], dtype=np.uint8)  # 1 row, 2 px
    data = bgr.tobytes() + b"\x00\x00"  # padded row: step 8
    out = image_to_rgb(1, 2, "bgr8", 8, data)
    np.testing.assert_array_equal(out, bgr[:, :, ::-1])
    with pytest.raises(LatentnnError, match="mono16"):
        image_to_rgb(1, 2, "mono16", 4, b"\x00" * 4, "/cam")


def test_resize_square_crops_centre_and_averages_blocks():
    img = np.zeros((4, 8, 3), dtype=np.uint8)
    img[:, 2:6] = 100  # the centre 4x4 square
    img[0, 2] = 200  # one bright pixel in the top-left 2x2 block of the crop
    out = resize_square(img, 2)
    assert out.shape == (2, 2, 3) and out.dtype == np.uint8
    np.testing.assert_array_equal(out[..., 0], [[125, 100], [100, 100]])  # (200+3*100)/4
    assert resize_square(img, 8).shape == (8, 8, 3)  # upsampling repeats pixels


def test_parse_pose_rejects_bad_text():
    np.testing.assert_allclose(parse_pose(HOME), [0.45, 0, 0.25, 1, 0, 0, 0])
    with pytest.raises(LatentnnError, match="7 numbers"):
        parse_pose("0.4,0,0.3")


def test_cli_refuses_a_home_pose_outside_the_box(capsys):
    from latentnn.cli import main

    rc = main(
        [
            "ros-bridge",
            "--camera-topics",
            "/a,/b",
            "--box",
            BOX,
            "--home-pose",
            "0.9,0,0.25,1,0,0,0",
        ]
    )
    assert rc == 2
    assert "--home-pose is outside the workspace" in capsys.readouterr().err


@pytest.mark.ros
@ros
def test_cli_without_a_master_fails_within_its_timeout(capsys, monkeypatch):
    from latentnn.cli import main

    monkeypatch.setenv("ROS_MASTER_URI", f"http://127.0.0.1:{free_port()}")
    t0 = time.monotonic()
    rc = main(["ros-bridge", "--camera-topics", "/a,/b", "--ros-timeout-s", "0.5"])
    assert rc == 2 and time.monotonic() - t0 < 5
    assert "no ROS master at http://127.0.0.1:" in capsys.readouterr().err


# ---- processes --------------------------------------------------------------------------
def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def stop(proc: subprocess.Popen) -> None:
    """SIGTERM the process group, SIGKILL what is left after 3 s."""
    if proc.poll() is None:
        for sig, wait in ((signal.SIGTERM, 3.0), (signal.SIGKILL, 3.0)):
            try:
                os.killpg(proc.pid, sig)
                proc.wait(timeout=wait)
                break
            except ProcessLookupError:
                break
            except subprocess.TimeoutExpired:
                continue
    for f in (proc.stdout, proc.stderr):
        if f:
            f.close()


class Ros:
    """A rosmaster and the fake arm; ``start`` runs more processes in the same graph."""

    def __init__(self, tmp: Path) -> None:
        self.tmp, self.procs = tmp, []
        self.record, self.pause = tmp / "record.jsonl", tmp / "pause"
        self.port = free_port()
        self.env = dict(
            os.environ,
            ROS_MASTER_URI=f"http://127.0.0.1:{self.port}",
            ROS_IP="127.0.0.1",
            ROS_HOME=str(tmp / "ros_home"),
            ROS_LOG_DIR=str(tmp / "ros_log"),
            PYTHONUNBUFFERED="1",
        )
        self.env.pop("ROS_HOSTNAME", None)

    def start(self, name: str, *cmd: str) -> subprocess.Popen:
        proc = subprocess.Popen(
            cmd,
            cwd=REPO,
            env=self.env,
            start_new_session=True,
            stdout=open(self.tmp / f"{name}.out", "w"),
            stderr=open(self.tmp / f"{name}.err", "w"),
        )
        self.procs.append(proc)
        return proc

    def up(self) -> None:
        self.start("rosmaster", "rosmaster", "--core", "-p", str(self.port))
        end = time.monotonic() + 15
        while True:
            try:
                socket.create_connection(("127.0.0.1", self.port), timeout=0.5).close()
                break
            except OSError:
                assert time.monotonic() < end, "rosmaster did not listen within 15 s"
                time.sleep(0.05)
        self.record.touch()
        self.start(
            "fake_arm",
            sys.executable,
            str(REPO / "tests" / "ros_fake_arm.py"),
            "--record",
            str(self.record),
            "--pause-file",
            str(self.pause),
            "--start-pose",
            HOME,
        )

    def bridge_cmd(self, *extra: str) -> list[str]:
        return [
            sys.executable,
            "-m",
            "latentnn.cli",
            "ros-bridge",
            "--port",
            "0",
            "--franka",
            "off",
            "--image-size",
            str(SIZE),
            "--box",
            BOX,
            "--max-step-m",
            str(MAX_STEP_M),
            "--home-pose",
            HOME,
            # the bridge's 1 s default would drop a gripper change that follows an earlier
            # test's within a second; debouncing is tested in test_robot.py
            "--gripper-debounce-s",
            "0",
            "--equilibrium-topic",
            "/fake/equilibrium_pose",
            "--state-topic",
            "/fake/ee_pose",
            "--camera-topics",
            "/fake/camera0,/fake/camera1",
            "--gripper-command-topic",
            "/fake/gripper_command",
            "--gripper-state-topic",
            "/fake/gripper_joints",
            "--recover-topic",
            "/fake/error_recovery",
            "--settle-s",
            "0.05",
            "--ros-timeout-s",
            "10",
            "--duration-s",
            "120",
            *extra,
        ]  # 120: if orphaned

    def bridge(self, name: str, *extra: str) -> tuple[subprocess.Popen, str]:
        """Start a bridge; (process, its address) once it listens (bounded wait)."""
        proc = self.start(name, *self.bridge_cmd(*extra))
        out, end = self.tmp / f"{name}.out", time.monotonic() + 30
        while True:
            m = re.search(r"listening on (tcp://\S+)", out.read_text())
            if m:
                return proc, m.group(1)
            if proc.poll() is not None or time.monotonic() > end:
                raise AssertionError(
                    f"ros-bridge did not start (rc {proc.poll()}): "
                    f"{(self.tmp / f'{name}.err').read_text()[-2000:]}"
                )
            time.sleep(0.05)

    def received(self, kind: str = "equilibrium", caller: str = BRIDGE_NODE) -> list[dict]:
        lines = self.record.read_text().splitlines()
        return [e for e in map(json.loads, lines) if e["kind"] == kind and e["caller"] == caller]

    def wait_received(
        self, n: int, kind: str = "equilibrium", caller: str = BRIDGE_NODE, timeout_s: float = 5.0
    ) -> list[dict]:
        end = time.monotonic() + timeout_s
        while len(got := self.received(kind, caller)) < n:
            assert time.monotonic() < end, f"fake arm got {len(got)} {kind} messages, not {n}"
            time.sleep(0.02)
        return got

    def close(self) -> None:
        for proc in reversed(self.procs):
            stop(proc)


@pytest.fixture(scope="module")
def rosgraph(tmp_path_factory):
    if not HAVE_ROS:
        pytest.skip("ROS 1 not found")
    graph = Ros(tmp_path_factory.mktemp("ros"))
    try:
        graph.up()
        _, address = graph.bridge("bridge")
        graph.address = address
        yield graph
    finally:
        graph.close()


@pytest.fixture
def client(rosgraph):
    c = RobotClient(
        rosgraph.address, robot_config_dict(ROBOT, SIZE), timeout_s=2.0, connect_timeout_s=5.0
    )
    c.connect()
    yield c
    c.close()


# ---- the bridge ---------------------------------------------------------------------------
@pytest.mark.ros
@ros
def test_move_arrives_as_pose_stamped(rosgraph, client):
    state = client.call("state")
    frames = state["frames"]
    assert frames.shape == (2, SIZE, SIZE, 3) and frames.dtype == np.uint8
    assert np.all(frames[0] == [0, 200, 0]) and np.all(frames[1] == [200, 0, 0])  # bgr8 -> RGB
    assert state["success"] is None and not state["stale"]
    n, n_grip = len(rosgraph.received()), len(rosgraph.received("gripper"))
    target = state["pose"] + np.array([0.015, -0.01, 0.01, 0, 0, 0, 0])
    reply = client.request("move", pose=target, gripper=1.0, ttl_s=3.0)
    assert reply["status"] == "ok", reply
    got = rosgraph.wait_received(n + 1)[n]
    np.testing.assert_allclose(got["pose"], target, atol=1e-12)
    assert got["frame_id"] == "panda_link0"
    assert rosgraph.wait_received(n_grip + 1, "gripper")[n_grip]["value"] == 1.0
    time.sleep(0.4)  # the fake arm tracks with tau 0.05 s
    state = client.call("state")
    np.testing.assert_allclose(state["pose"][:3], target[:3], atol=2e-3)
    assert state["gripper"] < 0.01  # closed fingers, from the JointState topic


@pytest.mark.ros
@ros
def test_a_gripper_node_that_subscribes_late_gets_the_last_command(rosgraph, client):
    # a subscriber that connects after the command (a gripper node started late, or one
    # that connected after the bridge's first command) still gets it: the topic is latched
    reply = client.request("move", pose=client.call("state")["pose"], gripper=1.0, ttl_s=3.0)
    assert reply["status"] == "ok", reply
    cmd = ["rostopic", "echo", "-n", "1", "/fake/gripper_command"]
    try:
        out = subprocess.run(cmd, env=rosgraph.env, capture_output=True, text=True, timeout=20)
    except subprocess.TimeoutExpired:
        pytest.fail("a late subscriber got no gripper command within 20 s")
    assert "data: 1.0" in out.stdout, out.stdout + out.stderr


@pytest.mark.ros
@ros
def test_far_move_is_clipped_per_step_and_reset_steps_home(rosgraph, client):
    n = len(rosgraph.received())
    pose = client.call("state")["pose"]
    far = np.array([5.0, 5.0, 5.0, 0.0, 0.0, math.sin(1.0), math.cos(1.0)])  # +2 rad about z
    for _ in range(14):
        assert client.request("move", pose=far, gripper=-1.0, ttl_s=3.0)["status"] == "clipped"
    got = rosgraph.wait_received(n + 14)
    previous = got[n - 1]["pose"] if n else None
    for entry in got[n:]:
        assert pose_violation(np.array(entry["pose"]), previous, LIMITS) == ""
        previous = entry["pose"]
    first = got[n - 1]["pose"] if n else pose  # the server clamps from its last command
    steps = np.abs(np.diff([first] + [e["pose"] for e in got[n:]], axis=0))[:, :3]
    assert steps.max() == pytest.approx(MAX_STEP_M)  # the step limit did the clipping
    np.testing.assert_allclose(got[-1]["pose"][:3], LIMITS.box_high, atol=1e-9)  # the corner

    n = len(got)
    state = client.call("reset", timeout_s=20.0)
    home = parse_pose(HOME)
    got = rosgraph.wait_received(n + 1)
    assert len(got) - n >= 10  # 0.2 m at 0.02 m a step
    previous = got[n - 1]["pose"]
    for entry in got[n:]:
        assert pose_violation(np.array(entry["pose"]), previous, LIMITS) == ""
        previous = entry["pose"]
    np.testing.assert_allclose(got[-1]["pose"], home, atol=1e-9)
    np.testing.assert_allclose(state["pose"][:3], home[:3], atol=0.011)  # tracked


@pytest.mark.ros
@ros
def test_stale_state_refuses_moves(rosgraph, client):
    pose = client.call("state")["pose"]
    n = len(rosgraph.received())
    rosgraph.pause.touch()  # the fake arm stops publishing its pose
    try:
        time.sleep(0.8)  # > --state-max-age-s 0.5
        state = client.call("state")
        assert state["stale"] and state["state_age_s"] > 0.5
        reply = client.request("move", pose=pose, gripper=-1.0, ttl_s=3.0)
        assert reply["status"] == "error" and "stale" in reply["error"], reply
        time.sleep(0.3)
        assert len(rosgraph.received()) == n  # nothing was published
    finally:
        rosgraph.pause.unlink()
    time.sleep(0.3)
    assert client.request("move", pose=pose, gripper=-1.0, ttl_s=3.0)["status"] == "ok"


@pytest.mark.ros
@ros
def test_robot_env_steps_through_the_bridge(rosgraph):
    env = RobotEnv(
        image_size=SIZE, max_steps=5, robot=dataclasses.replace(ROBOT, address=rosgraph.address)
    )
    try:
        obs, info = env.reset(seed=0)
        assert obs.shape == (6, SIZE, SIZE) and obs.dtype == np.uint8
        start = info["state"][:3]
        np.testing.assert_allclose(start, parse_pose(HOME)[:3], atol=0.011)
        n = len(rosgraph.received())
        obs, reward, terminated, truncated, info = env.step(
            np.array([1.0, 0, 0, 0, 0, 0, -1.0], dtype=np.float32)
        )
        # both ends step from the equilibrium reset published last (not the measured
        # pose that lags it), so the step arrives exactly and unclipped
        assert info["robot"]["status"] == "ok" and not info["robot"]["fault"]
        assert obs.shape == (6, SIZE, SIZE) and reward == -1.0 and not terminated
        received = rosgraph.wait_received(n + 1)
        got = np.array(received[-1]["pose"])
        before = np.array(received[-2]["pose"])  # reset's last published step
        assert pose_violation(got, before, LIMITS) == ""
        np.testing.assert_allclose(got[:3], before[:3] + [MAX_STEP_M, 0, 0], atol=1e-6)
    finally:
        env.close()


@pytest.mark.ros
@ros
def test_killed_bridge_times_out_and_the_arm_gets_nothing_more(rosgraph):
    node = "latentnn_ros_bridge_kill"
    proc, address = rosgraph.bridge("bridge_kill", "--node-name", node)
    c = RobotClient(address, robot_config_dict(ROBOT, SIZE), timeout_s=1.0)
    try:
        c.connect()
        pose = c.call("state")["pose"]
        assert c.request("move", pose=pose, gripper=-1.0, ttl_s=3.0)["status"] == "ok"
        rosgraph.wait_received(1, caller="/" + node)
        proc.kill()  # SIGKILL: no goodbye, no hold
        proc.wait(timeout=5)
        t0 = time.monotonic()
        with pytest.raises(RobotTimeout):
            c.request("state")
        assert time.monotonic() - t0 < 1.5
        n = len(rosgraph.received(caller="/" + node))
        time.sleep(1.0)
        assert len(rosgraph.received(caller="/" + node)) == n
    finally:
        c.close()
        stop(proc)


@pytest.mark.ros
@ros
def test_missing_camera_is_a_clear_startup_error(rosgraph):
    cmd = rosgraph.bridge_cmd(
        "--node-name",
        "latentnn_ros_bridge_nocam",
        "--camera-topics",
        "/fake/camera0,/nobody/camera1",
        "--ros-timeout-s",
        "1",
    )
    proc = rosgraph.start("bridge_nocam", *cmd)
    try:
        rc = proc.wait(timeout=20)
    finally:
        stop(proc)
    err = (rosgraph.tmp / "bridge_nocam.err").read_text()
    assert rc == 2, err
    assert "camera /nobody/camera1" in err and "within 1 s" in err, err
