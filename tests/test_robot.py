"""The robot path on 127.0.0.1: wire protocol, safety limits, server sessions and
faults, RobotEnv recovery, and training against a robot server."""

from __future__ import annotations

import threading
import time
from contextlib import contextmanager

import numpy as np
import pytest

from latentnn.config import RobotConfig
from latentnn.errors import LatentnnError
from latentnn.robot import protocol
from latentnn.robot.client import RobotClient, RobotError, RobotTimeout
from latentnn.robot.env import RobotEnv, robot_config_dict, robot_limits
from latentnn.robot.point_arm import GOAL, PointArm
from latentnn.robot.safety import (
    SIM_LIMITS,
    GripperDebounce,
    SafetyLimits,
    clamp_pose,
    pose_violation,
    quat_from_rotvec,
    quat_normalize,
)
from latentnn.robot.server import FaultConfig, RobotServer, check_bind_address

SIZE = 32


class RecordingArm(PointArm):
    """Checks every pose the server hands over against the arm's pose before it."""

    def __init__(self, limits=SIM_LIMITS, reflex_once: bool = False) -> None:
        super().__init__(image_size=SIZE, seed=0, limits=limits)
        self.violations: list[str] = []
        self.reflex_once = reflex_once

    def move(self, pose, gripper):
        v = pose_violation(pose, self.reference_pose(), self.limits)
        if v:
            self.violations.append(v)
        if self.reflex_once:
            self.reflex_once = False
            return "reflex"
        return super().move(pose, gripper)


class LaggingArm(RecordingArm):
    """An impedance-like arm: the measured pose only goes half way to the commanded one,
    so a server that limited steps from the measured pose would be caught."""

    def reset(self, seed):
        super().reset(seed)
        self.cmd = np.concatenate([self.pos, self.quat])

    def reference_pose(self):
        return self.cmd.copy()

    def move(self, pose, gripper):
        v = pose_violation(pose, self.cmd, self.limits)
        if v:
            self.violations.append(v)
        self.received.append(np.array(pose))
        self.cmd = np.array(pose, dtype=np.float64)
        self.pos = self.pos + 0.5 * (self.cmd[:3] - self.pos)
        self.quat = self.cmd[3:].copy()
        return "ok"


@contextmanager
def serving(arm=None, limits=SIM_LIMITS, **kwargs):
    arm = arm or RecordingArm(limits)
    server = RobotServer(arm, limits, "tcp://127.0.0.1:0", **kwargs)
    stop, ready = threading.Event(), threading.Event()
    thread = threading.Thread(
        target=server.serve, kwargs={"stop": stop, "ready": ready}, daemon=True
    )
    thread.start()
    assert ready.wait(5)
    try:
        yield server
    finally:
        stop.set()
        thread.join(5)
        assert not thread.is_alive()


def robot_cfg(server, **kw) -> RobotConfig:
    return RobotConfig(
        address=server.address,
        sim_task="point",
        timeout_s=kw.pop("timeout_s", 1.0),
        connect_timeout_s=kw.pop("connect_timeout_s", 2.0),
        **kw,
    )


def client_for(server, **kw) -> RobotClient:
    cfg = robot_cfg(server)
    return RobotClient(
        server.address, robot_config_dict(cfg, SIZE), timeout_s=1.0, connect_timeout_s=2.0, **kw
    )


def pose_at(pos, quat=(1.0, 0.0, 0.0, 0.0)):
    return np.array([*pos, *quat], dtype=np.float64)


# ---- wire format --------------------------------------------------------------------
def test_protocol_round_trip_keeps_arrays_and_refuses_unsafe_content():
    msg = {
        "a": np.arange(12, dtype=np.float32).reshape(3, 4),
        "b": np.zeros((2, 4, 4, 3), np.uint8),
        "c": [1, "x", None],
        "d": np.bool_(True),
    }
    out = protocol.decode(protocol.encode(msg))
    assert out["a"].dtype == np.float32 and out["a"].shape == (3, 4)
    np.testing.assert_array_equal(out["a"], msg["a"])
    assert out["b"].shape == (2, 4, 4, 3) and out["c"] == [1, "x", None] and out["d"] is True
    with pytest.raises(protocol.ProtocolError, match="dtype object"):
        protocol.encode({"x": np.array([object()])})
    import msgpack

    forged = msgpack.packb({"x": {"__nd__": ["|O", [1], b"12345678"]}})
    with pytest.raises(protocol.ProtocolError, match="refused array dtype"):
        protocol.decode(forged)
    short = msgpack.packb({"x": {"__nd__": ["<f4", [4], b"1234"]}})
    with pytest.raises(protocol.ProtocolError, match="does not match"):
        protocol.decode(short)
    with pytest.raises(protocol.ProtocolError, match="undecodable"):
        protocol.decode(b"\xc1\xff garbage")
    with pytest.raises(protocol.ProtocolError, match="must be a map"):
        protocol.decode(msgpack.packb([1, 2]))


# ---- safety limits --------------------------------------------------------------------
def test_clamp_pose_never_leaves_the_box_or_exceeds_a_step(rng):
    limits = SafetyLimits()
    low, high = np.array(limits.box_low), np.array(limits.box_high)
    for _ in range(2000):
        prev = pose_at(rng.uniform(low, high), quat_normalize(rng.normal(size=4)))
        target = pose_at(
            rng.uniform(low - 2, high + 2) * rng.choice([1, 100]),
            quat_normalize(rng.normal(size=4)),
        )
        out, clipped = clamp_pose(target, prev, limits)
        assert pose_violation(out, prev, limits) == ""
        assert clipped
    # a target within the limits passes unchanged
    prev = pose_at((0.5, 0.0, 0.2))
    target = pose_at((0.53, -0.04, 0.25), quat_normalize(quat_from_rotvec([0.0, 0.0, 0.2]) * 1.0))
    target[3:] = quat_normalize(target[3:])
    from latentnn.robot.safety import quat_mul

    target[3:] = quat_mul(quat_from_rotvec([0, 0, 0.2]), prev[3:])
    out, clipped = clamp_pose(target, prev, limits)
    assert not clipped
    np.testing.assert_allclose(out, np.concatenate([target[:3], quat_normalize(target[3:])]))


def test_safety_limits_and_bind_address_refuse_bad_values():
    with pytest.raises(LatentnnError, match="workspace box"):
        SafetyLimits(box_low=(1, 0, 0), box_high=(0, 1, 1))
    with pytest.raises(LatentnnError, match="per-step limits"):
        SafetyLimits(max_step_m=1.0)
    with pytest.raises(LatentnnError, match="--allow-remote"):
        check_bind_address("tcp://0.0.0.0:5555", allow_remote=False)
    assert check_bind_address("tcp://127.0.0.1:5555", False) == "tcp://127.0.0.1:5555"
    with pytest.raises(LatentnnError, match="6 numbers"):
        robot_limits(RobotConfig(box="1,2,3"))


def test_gripper_debounce_holds_between_changes():
    g = GripperDebounce(min_interval_s=0.5)
    assert g(1.0, now=0.0) == 1.0  # close
    assert g(-1.0, now=0.1) == 1.0  # too soon: stays closed
    assert g(0.2, now=1.0) == 1.0  # inside the hysteresis band: no change
    assert g(-0.9, now=1.0) == -1.0
    assert g.suppressed == 1
    assert GripperDebounce()(0.3) == pytest.approx(0.3)  # 0 s: continuous pass-through


# ---- server sessions ---------------------------------------------------------------------
def test_hello_refuses_version_config_and_a_second_client():
    with serving() as server:
        a = client_for(server)
        state = a.connect()
        assert state["boot"] == server.boot
        raw = RobotClient(server.address, {}, timeout_s=1.0)
        raw._open()
        reply = raw.request("hello", version=99, config_hash="x", client="old")
        assert reply["status"] == "error" and reply["code"] == "version"
        # another config: refused with the difference spelled out
        env = RobotEnv(SIZE, robot=robot_cfg(server, box="0.2,-0.5,-0.15,0.9,0.5,0.6"))
        with pytest.raises(LatentnnError, match=r"limits.box_high: ours \[0.9, 0.5, 0.6\]"):
            env.reset()
        b = client_for(server, name="second")
        with pytest.raises(LatentnnError, match="another client holds the robot"):
            b.connect(timeout_s=0.3)
        a.close()
        assert b.connect(timeout_s=1.0)["boot"] == server.boot
        b.close()
        raw.close()
        assert server.stats["refused_busy"] >= 1


def test_a_silent_client_loses_the_robot_and_the_arm_holds():
    arm = RecordingArm()
    with serving(arm, session_timeout_s=0.3) as server:
        a = client_for(server)
        a.connect()
        holds = arm.holds
        b = client_for(server, name="next")
        t0 = time.monotonic()
        b.connect(timeout_s=3.0)
        assert 0.2 < time.monotonic() - t0 < 2.0
        assert arm.holds > holds
        with pytest.raises(RobotError, match="say hello"):
            a.call("state")
        a.close()
        b.close()


def test_expired_requests_are_not_executed_and_the_watchdog_holds():
    arm = RecordingArm()
    with serving(arm) as server:
        c = client_for(server)
        c.connect()
        start = c.call("state")["pose"]
        # a move whose deadline has passed when it arrives: refused, not executed
        late = protocol.make_request(
            999, "move", deadline=time.time() - 1.0, pose=start, gripper=-1.0, ttl_s=1.0
        )
        c._sock.send(protocol.encode(late))
        assert c._sock.poll(2000)
        reply = protocol.decode(c._sock.recv())
        assert reply["status"] == "error" and reply["code"] == "expired"
        assert arm.received == []
        target = start.copy()
        target[0] += 0.01
        reply = c.request("move", pose=target, gripper=-1.0, ttl_s=0.2)
        assert reply["status"] == "ok" and reply["state"]["held"] is False
        holds = arm.holds
        time.sleep(0.5)
        assert arm.holds == holds + 1 and server.stats["watchdog_holds"] == 1
        assert c.call("state")["held"] is True
        c.close()


def test_server_clips_what_the_client_did_not_and_blocks_after_a_reflex():
    arm = RecordingArm()
    with serving(arm) as server:
        c = client_for(server)
        c.connect()
        far = pose_at((5.0, -5.0, 5.0))
        reply = c.request("move", pose=far, gripper=1.0, ttl_s=1.0)
        assert reply["status"] == "clipped"
        assert arm.violations == [] and len(arm.received) == 1
        arm.reflex_once = True
        assert c.request("move", pose=far, gripper=1.0, ttl_s=1.0)["status"] == "reflex"
        assert c.request("move", pose=far, gripper=1.0, ttl_s=1.0)["status"] == "reflex"
        assert len(arm.received) == 1  # refused until recover
        assert c.request("recover")["status"] == "ok"
        assert c.request("move", pose=far, gripper=1.0, ttl_s=1.0)["status"] == "clipped"
        assert len(arm.received) == 2 and arm.violations == []
        with pytest.raises(RobotError, match="ttl_s"):
            c.call("move", pose=far, gripper=1.0, ttl_s=60.0)
        c.call("stop")
        assert c.request("move", pose=far, gripper=1.0, ttl_s=1.0)["status"] == "error"
        c.close()


# ---- RobotEnv ---------------------------------------------------------------------------
def test_robot_env_moves_by_the_gain_and_reaches_the_goal():
    with serving() as server:
        env = RobotEnv(SIZE, max_steps=60, robot=robot_cfg(server))
        obs, info = env.reset(seed=3)
        assert obs.shape == (6, SIZE, SIZE) and obs.dtype == np.uint8
        x0 = info["gt"]["eef_pos"].copy()
        obs, r, term, trunc, info = env.step(np.array([1, -0.5, 0, 0, 0, 0, -1], np.float32))
        np.testing.assert_allclose(info["gt"]["eef_pos"] - x0, [0.05, -0.025, 0.0], atol=1e-9)
        assert info["metrics"]["robot/status_ok"] == 1.0 and info["metrics"]["robot/latency_ms"] > 0
        for _ in range(59):  # a proportional controller to the goal
            a = np.zeros(7, np.float32)
            a[:3] = np.clip((GOAL - info["gt"]["eef_pos"]) / 0.05, -1, 1)
            obs, r, term, trunc, info = env.step(a)
            if term or trunc:
                break
        assert term and r == 100.0 and info["success"]
        env.close()


def test_robot_env_survives_faults_and_the_arm_only_sees_safe_poses(rng):
    """Random actions against drops, reflexes and restarts: never a pose outside the
    limits at the arm (one that lags its commands), never a hang, every fault reported."""
    arm = LaggingArm()
    faults = FaultConfig(drop_rate=0.1, reflex_rate=0.05, restart_every=29, jitter_s=0.005, seed=1)
    with serving(arm, faults=faults, session_timeout_s=1.0) as server:
        env = RobotEnv(
            SIZE, max_steps=25, robot=robot_cfg(server, timeout_s=0.2, recover_timeout_s=3.0)
        )
        t0 = time.monotonic()
        seen = set()
        for ep in range(4):
            env.reset(seed=ep)
            for _ in range(25):
                a = rng.uniform(-1, 1, 7) * rng.choice([1.0, 50.0])  # out-of-range too
                _, _, term, trunc, info = env.step(a)
                seen.add(info["robot"]["fault"])
                if term or trunc:
                    break
        elapsed = time.monotonic() - t0
        env.close()
    assert arm.violations == [] and len(arm.received) > 60
    assert {"timeout", "reflex"} <= seen
    assert env.counts["reflex"] >= 1 and env.counts["timeouts"] >= 1
    assert server.stats["restarts"] >= 1 and env.counts["restarts"] >= 1
    assert elapsed < 60


def test_robot_env_truncates_when_the_server_is_gone():
    server_cm = serving()
    server = server_cm.__enter__()
    env = RobotEnv(
        SIZE, max_steps=30, robot=robot_cfg(server, timeout_s=0.2, recover_timeout_s=1.0)
    )
    env.reset(seed=0)
    env.step(np.zeros(7))
    server_cm.__exit__(None, None, None)  # the server stops (as if killed)
    t0 = time.monotonic()
    _, reward, term, trunc, info = env.step(np.zeros(7))
    assert trunc and not term and reward == -1.0
    assert info["robot"]["fault"] == "timeout" and info["metrics"]["robot/status_error"] == 1.0
    assert time.monotonic() - t0 < 3.0
    with pytest.raises(LatentnnError, match="did not reset"):
        env.robot_cfg_short = None
        env.cfg.reset_timeout_s = env.cfg.connect_timeout_s = 0.3
        env.reset()
    env.close()


def test_timeouts_are_bounded_without_a_server():
    c = RobotClient("tcp://127.0.0.1:9", {"x": 1}, timeout_s=0.1, connect_timeout_s=0.4)
    t0 = time.monotonic()
    with pytest.raises(RobotTimeout, match="no robot server answered"):
        c.connect()
    assert time.monotonic() - t0 < 1.5
    c.close()


def test_robot_env_success_from_a_pixel_detector_or_a_clear_error():
    class NoSuccessArm(RecordingArm):
        def state(self):
            return {**super().state(), "success": None}

    with serving(NoSuccessArm()) as server:
        env = RobotEnv(SIZE, robot=robot_cfg(server))
        with pytest.raises(LatentnnError, match="reports no success"):
            env.reset(seed=0)
        env.close()
        env = RobotEnv(SIZE, robot=robot_cfg(server, success="blue_patch"))
        _, info = env.reset(seed=0)
        # the point arm's goal patch covers ~1% of the wrist image: below the 25% preset
        assert info["success"] is False
        env.close()
    with pytest.raises(LatentnnError, match="unknown robot.success"):
        RobotEnv(SIZE, robot=RobotConfig(success="green_thing"))


def test_teleop_records_demos_from_a_robot_server(tmp_path):
    """Tele-operation of task robot: a pose-tracking source drives the point arm through
    the server; only successful episodes are written, and they load back."""
    from latentnn.demos.io import load_demos
    from latentnn.demos.teleop import TeleopConfig, teleop
    from latentnn.demos.teleop_input import Reading

    class TowardGoal:
        def __init__(self, env, episodes):
            self.env, self.left, self.closed = env, episodes, False

        def read(self, timeout):
            state = self.env._state
            if state.get("success"):
                self.left -= 1
            if self.left < 0:
                return Reading(None, quit=True)
            a = np.zeros(7, np.float32)
            a[:3] = np.clip((GOAL - state["pose"][:3]) / 0.05, -1, 1)
            return Reading(a)

        def close(self):
            self.closed = True

    with serving() as server:
        cfg = TeleopConfig(
            task="robot",
            out=str(tmp_path / "demos.hdf5"),
            num_demos=2,
            image_size=SIZE,
            rate_hz=200.0,
            max_steps=30,
            robot=robot_cfg(server),
        )
        env = RobotEnv(SIZE, max_steps=30, robot=cfg.robot)
        env.reset(seed=0)
        stats = teleop(cfg, env=env, source=TowardGoal(env, 2), log=lambda s: None)
    assert stats["successes"] == 2
    demos, meta = load_demos(tmp_path / "demos.hdf5", task="robot", image_size=SIZE)
    assert len(demos) == 2 and meta["num_demos"] == 2
    assert all(d.obs.shape[1:] == (6, SIZE, SIZE) and 0 < len(d.obs) - 1 <= 30 for d in demos)


def test_detect_cli_reports_fractions_of_saved_frames(tmp_path, capsys):
    import imageio.v3 as iio

    from latentnn.cli import main

    blue = np.zeros((32, 64, 3), np.uint8)
    blue[:16, 32:] = (20, 40, 230)  # half of the wrist camera (right half of the pair)
    iio.imwrite(tmp_path / "blue.png", blue)
    iio.imwrite(tmp_path / "dark.png", np.zeros((32, 64, 3), np.uint8))
    assert (
        main(
            [
                "detect",
                "--preset",
                "blue_patch",
                str(tmp_path / "blue.png"),
                str(tmp_path / "dark.png"),
            ]
        )
        == 0
    )
    out = capsys.readouterr().out.splitlines()
    assert "fraction 0.500 -> success" in out[0] and "fraction 0.000 -> no" in out[1]
    assert (
        main(["detect", "--preset", "blue_patch", "--threshold", "0.6", str(tmp_path / "blue.png")])
        == 0
    )
    assert "-> no (threshold 0.6)" in capsys.readouterr().out
    assert main(["detect", "--preset", "blue_patch", str(tmp_path / "missing.png")]) == 2


def test_badly_typed_requests_get_an_error_and_the_server_keeps_serving():
    arm = RecordingArm()
    with serving(arm) as server:
        c = client_for(server)
        c.connect()
        pose = c.call("state")["pose"]
        bad = [
            ("move", {"pose": pose, "gripper": "x", "ttl_s": 1.0}),
            ("move", {"pose": pose, "gripper": [1, 2], "ttl_s": 1.0}),
            ("move", {"pose": [1, 2, 3], "ttl_s": 1.0}),
            ("move", {"pose": "abcdefg", "ttl_s": 1.0}),
            ("move", {"pose": np.full(7, np.nan), "ttl_s": 1.0}),
            ("move", {"pose": pose, "ttl_s": float("inf")}),
            ("reset", {"seed": "x"}),
            ("reset", {"seed": -1}),
            ("set_gains", {}),
            ("set_gains", {"translational": "a", "rotational": 1.0}),
        ]
        for cmd, args in bad:
            reply = c.request(cmd, **args)
            assert reply["status"] == "error" and reply["code"] == "bad_args", (cmd, args)
        raw = RobotClient(server.address, {}, timeout_s=1.0)
        raw._open()
        reply = raw.request("hello", version=np.array([1, 1]), config_hash="x", client="odd")
        assert reply["status"] == "error" and reply["code"] == "version"
        forged = protocol.encode({"v": 1, "id": float("inf"), "cmd": "state", "deadline": 0.0})
        raw._sock.send(forged)
        assert raw._sock.poll(2000)
        assert protocol.decode(raw._sock.recv())["code"] == "bad_message"
        # a deadline that is not a time (NaN) is never executed
        nan = protocol.make_request(7, "move", deadline=float("nan"), pose=pose, ttl_s=1.0)
        c._sock.send(protocol.encode(nan))
        assert c._sock.poll(2000)
        assert protocol.decode(c._sock.recv())["code"] == "expired"
        assert arm.received == []
        assert c.request("state")["status"] == "ok"  # still serving
        raw.close()
        c.close()


def test_reset_needs_recover_after_stop_and_reopens_the_gripper():
    arm = RecordingArm()
    with serving(arm, gripper_debounce_s=5.0) as server:
        c = client_for(server)
        c.connect()
        pose = c.call("state")["pose"]
        c.call("move", pose=pose, gripper=1.0, ttl_s=1.0)  # close
        assert arm.gripper_cmd == 1.0
        c.call("stop")
        reply = c.request("reset", seed=0)
        assert reply["status"] == "error" and reply["code"] == "stop"
        c.call("recover")
        c.call("reset", seed=0)
        pose = c.call("state")["pose"]
        c.call("move", pose=pose, gripper=1.0, ttl_s=1.0)  # at once: debounce state reset
        assert arm.gripper_cmd == 1.0
        c.close()


def test_a_long_reset_keeps_the_session():
    class SlowResetArm(RecordingArm):
        def reset(self, seed):
            time.sleep(0.5)
            super().reset(seed)

    with serving(SlowResetArm(), session_timeout_s=0.3) as server:
        c = client_for(server)
        c.connect()
        c.call("reset", seed=1, timeout_s=2.0)
        assert c.request("state")["status"] == "ok"
        c.close()


def test_client_sends_deadlines_in_the_servers_clock():
    with serving() as server:
        c = client_for(server)
        c.connect()
        assert abs(c.clock_offset_s) < 0.1  # same machine
        c.clock_offset_s = 30.0  # as if the server's clock ran 30 s ahead: still accepted
        assert c.request("state")["status"] == "ok"
        c.clock_offset_s = -30.0  # behind: every deadline has passed on arrival
        assert c.request("state")["code"] == "expired"
        c.close()
