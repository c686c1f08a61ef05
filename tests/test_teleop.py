"""Tele-operation: UDP pose and keyboard inputs, the paced loop and the demo file it writes."""

from __future__ import annotations

import json
import os
import pty
import signal
import socket
import subprocess
import sys
import termios
import time

import imageio.v3 as iio
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from latentnn.cli import main
from latentnn.demos.io import load_demos
from latentnn.demos.teleop import PacedPolicy, TeleopConfig, teleop
from latentnn.demos.teleop_input import (
    KEY_HELP,
    KeyboardConfig,
    KeyboardSource,
    Reading,
    UdpConfig,
    UdpPoseSource,
)
from latentnn.envs import make_env
from latentnn.errors import LatentnnError

READ_S = 0.05  # long enough for datagrams sent on 127.0.0.1 just before to arrive


# ---- UDP pose stream ---------------------------------------------------------------------


@pytest.fixture
def udp():
    """(source on a free 127.0.0.1 port, send(**pose) -> None, raw(bytes) -> None)."""
    source = UdpPoseSource(UdpConfig(port=0, stale_after_s=0.2))
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def raw(payload: bytes) -> None:
        tx.sendto(payload, source.address)

    def send(t, pos, rotvec=(0.0, 0.0, 0.0), gripper=0.0, clutch=True) -> None:
        quat = Rotation.from_rotvec(rotvec).as_quat().tolist()
        msg = {"t": t, "pos": list(pos), "quat": quat, "gripper": gripper, "clutch": clutch}
        raw(json.dumps(msg).encode())

    yield source, send, raw
    tx.close()
    source.close()


def settle(source: UdpPoseSource, num_datagrams: int) -> None:
    """Wait (at most 5 s) until the receiver thread has taken ``num_datagrams`` in all."""
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        if source.num_received + source.num_malformed + source.num_reordered >= num_datagrams:
            return
        time.sleep(0.005)
    raise AssertionError(f"only {source.num_received} datagrams arrived")


def test_udp_pose_changes_become_scaled_actions(udp):
    source, send, _ = udp
    assert source.address[0] == "127.0.0.1" and source.address[1] > 0
    send(0.0, (0.1, 0.2, 0.3), gripper=0.25)
    settle(source, 1)
    first = source.read(READ_S).action
    # the first pose only sets the reference; gripper 0.25 -> action -0.5
    np.testing.assert_allclose(first, [0, 0, 0, 0, 0, 0, -0.5], atol=1e-6)
    # two datagrams in one control step add up: 2 cm x, -4 cm y, 1 cm z, 0.2 rad about z
    send(0.1, (0.11, 0.18, 0.305), rotvec=(0, 0, 0.1), gripper=0.75)
    send(0.2, (0.12, 0.16, 0.31), rotvec=(0, 0, 0.2), gripper=0.75)
    settle(source, 3)
    action = source.read(READ_S).action
    assert action.dtype == np.float32 and action.shape == (7,)
    # 0.05 m and 0.5 rad per action unit
    np.testing.assert_allclose(action, [0.4, -0.8, 0.2, 0, 0, 0.4, 0.5], atol=1e-5)
    # nothing new: no motion, the gripper stays where the phone put it
    np.testing.assert_allclose(source.read(READ_S).action, [0, 0, 0, 0, 0, 0, 0.5], atol=1e-6)
    assert source.num_received == 3 and source.num_malformed == 0


def test_udp_rotation_delta_is_relative_and_in_the_world_frame(udp):
    source, send, _ = udp
    tilted = Rotation.from_rotvec([0.3, 0.0, 0.0])
    turned = Rotation.from_rotvec([0.0, 0.0, 0.1]) * tilted  # 0.1 rad about world z
    send(0.0, (0, 0, 0), rotvec=tilted.as_rotvec())
    send(0.1, (0, 0, 0), rotvec=turned.as_rotvec())
    settle(source, 2)
    np.testing.assert_allclose(source.read(READ_S).action[3:6], [0, 0, 0.2], atol=1e-6)


def test_udp_clutch_release_and_clipping(udp):
    source, send, _ = udp
    send(0.0, (0.0, 0.0, 0.0))
    send(0.1, (0.5, 0.5, 0.5), clutch=False)  # moved back with the clutch released
    send(0.2, (0.5, 0.5, 0.5))  # clutch held again: the reference restarts here
    settle(source, 3)
    np.testing.assert_allclose(source.read(READ_S).action, [0, 0, 0, 0, 0, 0, -1], atol=1e-6)
    send(0.3, (0.6, 0.49, 0.5), rotvec=(-2.0, 0, 0))  # 10 cm = 2 units, -2 rad = -4 units
    settle(source, 4)
    np.testing.assert_allclose(source.read(READ_S).action, [1, -0.2, 0, -1, 0, 0, -1], atol=1e-5)
    send(0.25, (0.9, 0.9, 0.9))  # older than the last datagram: reordered, dropped
    settle(source, 5)
    np.testing.assert_allclose(source.read(READ_S).action[:6], 0, atol=1e-6)
    assert source.num_reordered == 1


def test_udp_malformed_datagrams_are_counted_and_ignored(udp):
    source, send, raw = udp
    good = {"t": 0.0, "pos": [0, 0, 0], "quat": [0, 0, 0, 1], "gripper": 0.0, "clutch": True}
    send(0.0, (0.0, 0.0, 0.0))
    bad = [
        b"\xff\xfe not utf-8",
        b"not json",
        json.dumps([1, 2, 3]).encode(),
        json.dumps({k: v for k, v in good.items() if k != "quat"}).encode(),
        json.dumps({**good, "t": 1.0, "quat": [0, 0, 0, 0]}).encode(),
        json.dumps({**good, "t": 1.0, "pos": [1.0, 2.0]}).encode(),
        json.dumps({**good, "t": 1.0, "pos": [float("nan"), 0, 0]}).encode(),
        json.dumps({**good, "t": 1.0, "clutch": "yes"}).encode(),
        json.dumps({**good, "t": "later"}).encode(),
        b'{"t": 1' + b"0" * 400 + b', "pos": [0, 0, 0], "quat": [0, 0, 0, 1], "gripper": 0, '
        b'"clutch": true}',  # an integer too large for a float
        json.dumps({**good, "t": 1.0, "quat": [1e200] * 4}).encode(),  # infinite norm
    ]
    for payload in bad:
        raw(payload)
    send(0.1, (0.01, 0.0, 0.0))
    settle(source, len(bad) + 2)
    action = source.read(READ_S).action
    np.testing.assert_allclose(action, [0.2, 0, 0, 0, 0, 0, -1], atol=1e-6)
    assert source.num_malformed == len(bad) and source.num_received == 2


def test_udp_stale_stream_gives_zero_action(udp):
    source, send, _ = udp
    # nothing received yet: stale
    t0 = time.monotonic()
    np.testing.assert_array_equal(source.read(READ_S).action, np.zeros(7))
    assert time.monotonic() - t0 < 1.0
    send(0.0, (0.0, 0.0, 0.0), gripper=1.0)
    send(0.1, (0.02, 0.0, 0.0), gripper=1.0)
    settle(source, 2)
    time.sleep(0.25)  # > stale_after_s = 0.2
    np.testing.assert_array_equal(source.read(0.0).action, np.zeros(7))
    # a resumed stream starts from its next pose: no jump from the old reference
    send(5.0, (0.9, 0.9, 0.9), gripper=1.0)
    settle(source, 3)
    np.testing.assert_allclose(source.read(READ_S).action, [0, 0, 0, 0, 0, 0, 1], atol=1e-6)


def test_udp_bad_settings_and_busy_port():
    with pytest.raises(LatentnnError, match="--metres-per-unit must be > 0"):
        UdpPoseSource(UdpConfig(port=0, metres_per_unit=0.0))
    first = UdpPoseSource(UdpConfig(port=0))
    try:
        with pytest.raises(LatentnnError, match=r"cannot listen .* choose another --udp-port"):
            UdpPoseSource(UdpConfig(port=first.address[1]))
    finally:
        first.close()


# ---- keyboard ----------------------------------------------------------------------------


@pytest.fixture
def keys():
    """(source reading a pipe, write(bytes) -> None, lines it logged)."""
    r, w = os.pipe()
    lines: list[str] = []
    source = KeyboardSource(KeyboardConfig(key_step=0.5), fd=r, log=lines.append)
    yield source, lambda data: os.write(w, data), lines
    source.close()
    for fd in (r, w):
        try:
            os.close(fd)
        except OSError:
            pass


def test_keyboard_keys_map_to_actions(keys):
    source, write, lines = keys
    assert lines == [KEY_HELP]  # the key map, printed once
    write(b"wwar")
    np.testing.assert_array_equal(source.read(READ_S).action, [1.0, 0.5, 0.5, 0, 0, 0, -1])
    write(b"sdf")
    np.testing.assert_array_equal(source.read(READ_S).action, [-0.5, -0.5, -0.5, 0, 0, 0, -1])
    write(b"ijoik")  # i then k cancel on roll
    np.testing.assert_array_equal(source.read(READ_S).action, [0, 0, 0, 0.5, 0.5, -0.5, -1])
    write(b"wwwwl")  # clipped to 1
    np.testing.assert_array_equal(source.read(READ_S).action, [1, 0, 0, 0, -0.5, 0, -1])
    write(b" ")  # gripper toggles closed and stays closed
    np.testing.assert_array_equal(source.read(READ_S).action, [0, 0, 0, 0, 0, 0, 1])
    np.testing.assert_array_equal(source.read(0.0).action, [0, 0, 0, 0, 0, 0, 1])
    write(b"\x1b[A\x1b[Bxyz")  # arrow keys and unmapped keys do nothing
    np.testing.assert_array_equal(source.read(READ_S).action, [0, 0, 0, 0, 0, 0, 1])


def test_keyboard_discard_and_quit_return_at_once(keys):
    source, write, _ = keys
    write(b"wer")
    t0 = time.monotonic()
    first = source.read(5.0)
    assert time.monotonic() - t0 < 1.0
    assert first.discard and not first.quit
    np.testing.assert_array_equal(first.action, [0.5, 0, 0, 0, 0, 0, -1])
    # the key after the discard is kept for the next step
    np.testing.assert_array_equal(source.read(READ_S).action, [0, 0, 0.5, 0, 0, 0, -1])
    write(b"q")
    assert source.read(5.0).quit


def test_keyboard_end_of_input_quits():
    r, w = os.pipe()
    source = KeyboardSource(fd=r, log=lambda s: None)
    os.close(w)
    try:
        assert source.read(5.0).quit
    finally:
        source.close()
        os.close(r)


def test_keyboard_terminal_mode_is_restored():
    master, slave = pty.openpty()
    try:
        before = termios.tcgetattr(slave)
        previous_term = signal.getsignal(signal.SIGTERM)
        source = KeyboardSource(fd=slave, log=lambda s: None)
        lflag = termios.tcgetattr(slave)[3]
        assert not lflag & termios.ECHO and not lflag & termios.ICANON  # keys arrive at once
        os.write(master, b"r")
        np.testing.assert_array_equal(source.read(READ_S).action, [0, 0, 0.5, 0, 0, 0, -1])
        # SIGTERM becomes SystemExit, so finally blocks get to restore the terminal
        with pytest.raises(SystemExit):
            signal.raise_signal(signal.SIGTERM)
        source.close()
        assert termios.tcgetattr(slave) == before
        assert signal.getsignal(signal.SIGTERM) == previous_term
        source.close()  # twice is fine
    finally:
        os.close(master)
        os.close(slave)


def test_teleop_restores_the_terminal_when_the_env_fails(tmp_path):
    class Broken:
        task, image_size, camera_names = "fake", 32, ("top", "local")

        def reset(self, **kwargs):
            raise RuntimeError("simulator crashed")

        def close(self):
            pass

    master, slave = pty.openpty()
    try:
        before = termios.tcgetattr(slave)
        source = KeyboardSource(fd=slave, log=lambda s: None)
        cfg = TeleopConfig(task="fake", out=str(tmp_path / "t.hdf5"), image_size=32)
        with pytest.raises(RuntimeError, match="simulator crashed"):
            teleop(cfg, env=Broken(), source=source, log=lambda s: None)
        assert termios.tcgetattr(slave) == before
    finally:
        os.close(master)
        os.close(slave)
    assert not (tmp_path / "t.hdf5").exists()


# ---- the teleop loop on the fake env -----------------------------------------------------

TOWARD_GOAL = Reading(np.array([1, 1, 0, 0, 0, 0, -1], np.float32))
IDLE = Reading(None)


class ScriptedSource:
    """Readings from a list; quits when it runs out."""

    def __init__(self, readings):
        self.readings, self.reads, self.closed = list(readings), 0, False

    def read(self, timeout):
        assert timeout <= 1.0
        self.reads += 1
        return self.readings.pop(0) if self.readings else Reading(None, quit=True)

    def close(self):
        self.closed = True


def fake_env(max_steps=8):
    # no start noise: from (-0.6, -0.6), 5 steps of (1, 1) reach the goal disc at (0.6, 0.6)
    return make_env("fake", image_size=32, seed=0, start_noise=0.0, max_steps=max_steps)


def config(tmp_path, **kw):
    defaults = dict(task="fake", out=str(tmp_path / "teleop.hdf5"), image_size=32)
    return TeleopConfig(**{**defaults, "rate_hz": 500.0, "max_steps": 8, **kw})


def test_teleop_keeps_only_successful_episodes(tmp_path):
    script = (
        [TOWARD_GOAL] * 5  # episode 0: success in 5 steps
        + [TOWARD_GOAL] * 2
        + [Reading(None, discard=True)]  # episode 1: ended by the operator
        + [IDLE] * 8  # episode 2: hits the 8-step limit
        + [IDLE] * 2
        + [TOWARD_GOAL] * 5  # episode 3: success in 7 steps
    )
    source = ScriptedSource(script)
    cfg = config(tmp_path, num_demos=2)
    lines: list[str] = []
    t0 = time.monotonic()
    stats = teleop(cfg, env=fake_env(), source=source, log=lines.append)
    elapsed = time.monotonic() - t0
    assert stats["attempts"] == 4 and stats["successes"] == 2
    assert stats["discarded"] == 1 and stats["timed_out"] == 1 and not stats["quit"]
    assert stats["lengths"] == [5, 7] and stats["total_steps"] == 12
    assert source.closed and not source.readings
    # paced at 500 Hz: 23 steps take at least 46 ms
    assert elapsed >= 23 / 500
    assert any("episode 1 ended by the operator" in ln for ln in lines)

    episodes, meta = load_demos(cfg.out, image_size=32, task="fake")
    assert [ep.length for ep in episodes] == [5, 7]
    assert meta["num_demos"] == 2 and meta["env_kwargs"] == {"max_steps": 8}
    assert meta["camera_names"] == ("top", "local")
    assert all(ep.success and ep.rewards[-1] == 100.0 for ep in episodes)
    np.testing.assert_array_equal(episodes[1].actions[:2], 0)  # idle steps are zero actions
    np.testing.assert_array_equal(episodes[1].actions[2:], np.tile(TOWARD_GOAL.action, (5, 1)))
    np.testing.assert_allclose(episodes[1].states[-1][:2], [0.65, 0.65])


def test_quit_writes_the_demos_so_far(tmp_path):
    source = ScriptedSource([TOWARD_GOAL] * 5 + [TOWARD_GOAL, Reading(None, quit=True)])
    cfg = config(tmp_path, num_demos=3, preview=str(tmp_path / "view.png"))
    stats = teleop(cfg, env=fake_env(), source=source, log=lambda s: None)
    assert stats["quit"] and stats["successes"] == 1 and stats["attempts"] == 1
    episodes, meta = load_demos(cfg.out)
    assert meta["num_demos"] == 1 and episodes[0].length == 5
    # the preview holds the last frame shown, both cameras side by side: the quit came one
    # step into episode 1, which (no start noise) looks like episode 0 after one step
    view = iio.imread(tmp_path / "view.png")
    assert view.shape == (32, 64, 3)
    frame = episodes[0].obs[1]  # uint8 [6, 32, 32]
    expected = np.concatenate([frame[:3], frame[3:]], axis=2).transpose(1, 2, 0)
    np.testing.assert_array_equal(view, expected)


def test_quit_before_any_success_writes_nothing(tmp_path):
    cfg = config(tmp_path)
    with pytest.raises(LatentnnError, match="no successful episode .* nothing written"):
        teleop(cfg, env=fake_env(), source=ScriptedSource([IDLE] * 3), log=lambda s: None)
    assert not os.path.exists(cfg.out)


def test_existing_file_is_refused_and_overwrite_replaces_it(tmp_path):
    cfg = config(tmp_path)
    old = b"yesterday's demos"
    with open(cfg.out, "wb") as f:
        f.write(old)
    source = ScriptedSource([TOWARD_GOAL] * 5)
    with pytest.raises(LatentnnError, match=r"teleop\.hdf5 already exists: pass --overwrite"):
        teleop(cfg, env=fake_env(), source=source, log=lambda s: None)
    assert source.reads == 0  # refused before any work
    with open(cfg.out, "rb") as f:
        assert f.read() == old
    cfg.overwrite = True
    teleop(cfg, env=fake_env(), source=source, log=lambda s: None)
    assert load_demos(cfg.out)[1]["num_demos"] == 1


def test_cli_refuses_an_existing_file(tmp_path, capsys):
    out = tmp_path / "demos.hdf5"
    out.write_bytes(b"keep me")
    argv = ["teleop", "--task", "fake", "--out", str(out), "--input", "udp", "--udp-port", "0"]
    assert main(argv) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and str(out) in err[0] and "--overwrite" in err[0]
    assert out.read_bytes() == b"keep me"


def test_bad_settings_are_rejected(tmp_path):
    for kw, message in (
        ({"num_demos": 0}, "--num-demos must be >= 1"),
        ({"input": "joystick"}, "unknown input 'joystick'"),
        ({"rate_hz": 0.0}, r"--rate must be in \(0, 1000\]"),
        ({"keyboard": KeyboardConfig(key_step=2.0)}, r"--key-step must be in \(0, 1\]"),
        ({"udp": UdpConfig(port=70000)}, "--udp-port must be in 0..65535"),
    ):
        with pytest.raises(LatentnnError, match=message):
            teleop(config(tmp_path, **kw), source=ScriptedSource([]), log=lambda s: None)


def test_paced_policy_keeps_the_rate():
    source = ScriptedSource([TOWARD_GOAL] * 5)
    policy = PacedPolicy(source, rate_hz=50.0)
    policy.reset({})
    t0 = time.monotonic()
    actions = [policy(None, {}) for _ in range(5)]
    assert time.monotonic() - t0 >= 5 / 50 - 1e-3
    assert all(np.array_equal(a, TOWARD_GOAL.action) for a in actions)
    assert policy.late_steps == 0


def test_cli_records_a_demo_from_a_udp_pose_stream(tmp_path):
    """The real command in a subprocess, driven by a phone-like stream on 127.0.0.1."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    out = tmp_path / "udp.hdf5"
    argv = [
        *(sys.executable, "-m", "latentnn.cli", "teleop", "--task", "fake"),
        *("--image-size", "32", "--input", "udp", "--udp-port", str(port)),
        *("--out", str(out), "--num-demos", "1", "--rate", "50", "--max-steps", "30"),
    ]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        # 100 Hz poses, 1.25 cm along x and y each: ~0.5 action units per 20 ms step
        # the subprocess must import torch first: seconds on an idle machine, more when loaded
        deadline, k = time.monotonic() + 60.0, 0
        while proc.poll() is None and time.monotonic() < deadline:
            msg = {
                "t": k * 0.01,
                "pos": [0.0125 * k, 0.0125 * k, 0.0],
                "quat": [0.0, 0.0, 0.0, 1.0],
                "gripper": 0.0,
                "clutch": True,
            }
            tx.sendto(json.dumps(msg).encode(), ("127.0.0.1", port))
            k += 1
            time.sleep(0.01)
    finally:
        tx.close()
        if proc.poll() is None:
            proc.kill()
        stdout, stderr = proc.communicate(timeout=10)
    assert proc.returncode == 0, stderr
    assert "teleop fake: 1/" in stdout and str(out) in stdout
    episodes, meta = load_demos(out, image_size=32, task="fake")
    ep = episodes[0]
    assert meta["num_demos"] == 1 and ep.success
    assert np.all(ep.actions[:, :2] >= 0) and ep.actions[:, :2].mean() > 0.2
    np.testing.assert_allclose(ep.actions[:, 2:6], 0, atol=1e-6)
    np.testing.assert_array_equal(ep.actions[:, 6], -1.0)  # gripper 0: open
