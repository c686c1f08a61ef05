"""Tele-operation inputs: a keyboard over any terminal, or a phone's 6-DoF pose over UDP.

Every input is an :class:`ActionSource`: ``read(timeout)`` collects input for at
most ``timeout`` seconds and returns a :class:`Reading` with the 7-D action
accumulated since the previous read (position delta 3, roll/pitch/yaw delta 3,
gripper -1 open .. +1 close, all in [-1, 1]) and the operator's requests to
end the episode or quit. The teleop loop calls it once per control step.
"""

from __future__ import annotations

import json
import math
import os
import select
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from latentnn.envs.base import ACTION_DIM
from latentnn.errors import LatentnnError
from latentnn.robot.safety import quat_conj, quat_mul, quat_normalize, quat_to_rotvec

OPEN, CLOSE = -1.0, 1.0
#: seconds the UDP receiver thread blocks in recv before checking for close()
RECV_POLL_S = 0.05
IDENTITY_QUAT = np.array([0.0, 0.0, 0.0, 1.0])


@dataclass(frozen=True)
class Reading:
    """What an input said over one control step."""

    action: np.ndarray | None
    """float32 [7] in [-1, 1], or None for no input (the loop then sends zeros)."""
    discard: bool = False
    """The operator ended the episode: drop it and start the next one."""
    quit: bool = False
    """The operator is done: drop the episode in progress and stop."""


class ActionSource(Protocol):
    def read(self, timeout: float) -> Reading:
        """Input of the next ``timeout`` seconds at most (less on discard/quit)."""
        ...

    def close(self) -> None:
        """Release the device (terminal mode, socket); safe to call twice."""
        ...


# ---- keyboard --------------------------------------------------------------------------


@dataclass
class KeyboardConfig:
    """Keyboard tele-operation."""

    key_step: float = 0.5
    """Action units per key press on the pressed axis (robosuite: 0.5 is 2.5 cm or
    0.25 rad); presses within one control step add up, clipped to [-1, 1]."""

    def validate(self) -> KeyboardConfig:
        if not 0.0 < self.key_step <= 1.0:
            raise LatentnnError(f"--key-step must be in (0, 1], got {self.key_step!r}")
        return self


#: key -> (action dimension, sign); lower-case only, so arrow-key escape codes do nothing
MOTION_KEYS: dict[str, tuple[int, float]] = {
    "w": (0, +1.0),
    "s": (0, -1.0),
    "a": (1, +1.0),
    "d": (1, -1.0),
    "r": (2, +1.0),
    "f": (2, -1.0),
    "i": (3, +1.0),
    "k": (3, -1.0),
    "j": (4, +1.0),
    "l": (4, -1.0),
    "u": (5, +1.0),
    "o": (5, -1.0),
}
GRIPPER_KEY = " "
DISCARD_KEYS = ("e",)
#: q, and Ctrl-C / Ctrl-D should the terminal deliver them as bytes
QUIT_KEYS = ("q", "\x03", "\x04")
KEY_HELP = (
    "keys: w/s +x/-x  a/d +y/-y  r/f up/down  i/k roll  j/l pitch  u/o yaw  "
    "space gripper open/close  e end episode (discard)  q quit"
)


class KeyboardSource:
    """Key presses read from ``fd`` (stdin by default) with ``select``, no X needed.

    A terminal is put in cbreak mode (keys arrive one by one, unechoed; output and
    Ctrl-C behave as usual, so log lines print and Ctrl-C still interrupts) and
    restored by :meth:`close`, on SIGTERM/SIGHUP too. Any other file descriptor (a
    pipe, in tests) is read as it is. The gripper toggles and stays where it is put.
    """

    def __init__(
        self,
        cfg: KeyboardConfig | None = None,
        fd: int | None = None,
        log: Callable[[str], None] = print,
    ) -> None:
        import termios
        import tty

        self.cfg = (cfg or KeyboardConfig()).validate()
        self.fd = sys.stdin.fileno() if fd is None else fd
        self._termios = termios
        self._saved_mode: list[Any] | None = None
        self._saved_handlers: dict[int, Any] = {}
        self._buffer = ""
        self.gripper = OPEN
        if os.isatty(self.fd):
            self._saved_mode = termios.tcgetattr(self.fd)
            self._restore_on_signals()
            tty.setcbreak(self.fd)
        log(KEY_HELP)

    def _restore_on_signals(self) -> None:
        """SIGTERM/SIGHUP raise SystemExit, so ``finally`` blocks restore the terminal."""
        if threading.current_thread() is not threading.main_thread():
            return  # signal handlers can only be set from the main thread

        def exit_cleanly(signum: int, frame: Any) -> None:
            raise SystemExit(128 + signum)

        for sig in (signal.SIGTERM, signal.SIGHUP):
            self._saved_handlers[sig] = signal.signal(sig, exit_cleanly)

    def read(self, timeout: float) -> Reading:
        deadline = time.monotonic() + max(timeout, 0.0)
        motion = np.zeros(6)
        while True:
            while self._buffer:
                key, self._buffer = self._buffer[0], self._buffer[1:]
                if key in QUIT_KEYS:
                    return Reading(self._action(motion), quit=True)
                if key in DISCARD_KEYS:
                    return Reading(self._action(motion), discard=True)
                if key == GRIPPER_KEY:
                    self.gripper = CLOSE if self.gripper == OPEN else OPEN
                elif key in MOTION_KEYS:
                    dim, sign = MOTION_KEYS[key]
                    motion[dim] += sign * self.cfg.key_step
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return Reading(self._action(motion))
            ready, _, _ = select.select([self.fd], [], [], remaining)
            if not ready:
                return Reading(self._action(motion))
            data = os.read(self.fd, 256)
            if not data:  # end of input (closed pipe or terminal): nothing more will come
                return Reading(self._action(motion), quit=True)
            self._buffer += data.decode("latin-1")

    def _action(self, motion: np.ndarray) -> np.ndarray:
        return np.append(np.clip(motion, -1.0, 1.0), self.gripper).astype(np.float32)

    def close(self) -> None:
        if self._saved_mode is not None:
            # TCSAFLUSH also drops keys typed but not read, so they don't reach the shell
            self._termios.tcsetattr(self.fd, self._termios.TCSAFLUSH, self._saved_mode)
            self._saved_mode = None
        for sig, handler in self._saved_handlers.items():
            signal.signal(sig, handler)
        self._saved_handlers = {}


# ---- UDP pose stream -------------------------------------------------------------------


@dataclass
class UdpConfig:
    """6-DoF pose stream from a phone app, as JSON datagrams (see :class:`UdpPoseSource`)."""

    host: str = "127.0.0.1"
    """Address to bind; 0.0.0.0 accepts a phone on the local network."""
    port: int = 5555
    """UDP port to bind (0: any free port, see ``UdpPoseSource.address``)."""
    metres_per_unit: float = 0.05
    """Phone motion, metres, that makes one action unit (robosuite OSC_POSE: 0.05)."""
    radians_per_unit: float = 0.5
    """Phone rotation, radians, that makes one action unit (robosuite OSC_POSE: 0.5)."""
    stale_after_s: float = 0.5
    """With no datagram for this long the stream is stale and the action is zero."""

    def validate(self) -> UdpConfig:
        if not 0 <= self.port <= 65535:
            raise LatentnnError(f"--udp-port must be in 0..65535, got {self.port}")
        for value, flag in (
            (self.metres_per_unit, "--metres-per-unit"),
            (self.radians_per_unit, "--radians-per-unit"),
            (self.stale_after_s, "--stale-after"),
        ):
            if not value > 0:
                raise LatentnnError(f"{flag} must be > 0, got {value!r}")
        return self


class UdpPoseSource:
    """Actions from a stream of absolute poses: the pose change while the clutch is held.

    Datagram (UTF-8 JSON): ``{"t": s, "pos": [x, y, z] m, "quat": [x, y, z, w],
    "gripper": 0 open .. 1 closed (clipped), "clutch": bool}``. Between two datagrams that
    both hold the clutch, the position change and the relative rotation (world
    frame, as a rotation vector) add to the action, scaled by metres / radians per
    unit and clipped to [-1, 1]; releasing the clutch lets the phone be moved back
    without moving the robot. The phone's reference axes are taken as the robot
    base's; remap them in the app. Datagrams older than the last one (by ``t``) are
    dropped as reordered; malformed ones are counted in ``num_malformed`` and ignored.
    """

    def __init__(
        self, cfg: UdpConfig | None = None, clock: Callable[[], float] = time.monotonic
    ) -> None:
        self.cfg = (cfg or UdpConfig()).validate()
        self._clock = clock
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind((self.cfg.host, self.cfg.port))
        except OSError as exc:
            self._sock.close()
            raise LatentnnError(
                f"cannot listen for poses on udp {self.cfg.host}:{self.cfg.port} ({exc}): "
                "choose another --udp-port or --udp-host"
            ) from exc
        # the receiver thread wakes this often to see whether close() was called
        self._sock.settimeout(RECV_POLL_S)
        self.address: tuple[str, int] = self._sock.getsockname()
        self.num_received = self.num_malformed = self.num_reordered = 0
        self._prev: dict[str, Any] | None = None
        self._last_arrival: float | None = None
        self._gripper = 0.0
        self._reset_motion()
        # One receiver thread owns the socket and stamps each datagram as it arrives,
        # so a datagram that waited while the loop was busy is not taken as fresh;
        # the pose state below is shared with read() under the lock.
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._receive, name="udp-pose", daemon=True)
        self._thread.start()

    def _reset_motion(self) -> None:
        self._dpos = np.zeros(3)
        self._drot = IDENTITY_QUAT

    def read(self, timeout: float) -> Reading:
        self._stop.wait(max(timeout, 0.0))  # datagrams are taken in meanwhile
        with self._lock:
            if self._stale():
                # a resumed stream starts from its next pose, not from where it stopped
                self._prev = None
                self._reset_motion()
                return Reading(np.zeros(ACTION_DIM, np.float32))
            motion = np.concatenate(
                [
                    self._dpos / self.cfg.metres_per_unit,
                    quat_to_rotvec(self._drot) / self.cfg.radians_per_unit,
                ]
            )
            self._reset_motion()
            gripper = self._gripper
        return Reading(np.append(np.clip(motion, -1.0, 1.0), gripper).astype(np.float32))

    def _stale(self) -> bool:
        last = self._last_arrival
        return last is None or self._clock() - last > self.cfg.stale_after_s

    def _receive(self) -> None:
        while not self._stop.is_set():
            try:
                payload = self._sock.recv(65536)
            except TimeoutError:
                continue
            except OSError:  # the socket was closed under us: nothing more to read
                return
            arrival = self._clock()
            with self._lock:
                try:
                    self._handle(payload, arrival)
                except Exception:  # noqa: BLE001 - one bad datagram must not end the stream
                    self.num_malformed += 1

    def _handle(self, payload: bytes, arrival: float) -> None:
        pose = self._parse(payload)
        if pose is None:
            self.num_malformed += 1
            return
        prev = self._prev
        if prev is not None and pose["t"] <= prev["t"]:
            self.num_reordered += 1
            return
        self.num_received += 1
        self._last_arrival = arrival
        if prev is not None and prev["clutch"] and pose["clutch"]:
            self._dpos = self._dpos + (pose["pos"] - prev["pos"])
            # relative rotation in the reference (world) frame: R_new R_prev^-1
            self._drot = quat_mul(quat_mul(pose["rot"], quat_conj(prev["rot"])), self._drot)
        self._gripper = 2.0 * pose["gripper"] - 1.0
        self._prev = pose

    def _parse(self, payload: bytes) -> dict[str, Any] | None:
        """The datagram as a pose dict, or None when it is malformed."""
        try:
            msg = json.loads(payload.decode("utf-8"))
            t, gripper, clutch = msg["t"], msg["gripper"], msg["clutch"]
            pos = np.asarray(msg["pos"], dtype=np.float64)
            quat = np.asarray(msg["quat"], dtype=np.float64)
        except (ValueError, TypeError, KeyError, UnicodeDecodeError):
            return None
        try:
            numbers_ok = all(
                isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
                for x in (t, gripper)
            )
        except OverflowError:  # an integer too large for a float
            return None
        if not numbers_ok or not isinstance(clutch, bool) or pos.shape != (3,):
            return None
        if quat.shape != (4,) or not np.all(np.isfinite(pos)) or not np.all(np.isfinite(quat)):
            return None
        norm = np.linalg.norm(quat)
        if not np.isfinite(norm) or norm < 1e-6:
            return None
        return {
            "t": float(t),
            "pos": pos,
            "rot": quat_normalize(quat),  # scalar-last (x, y, z, w)
            "gripper": float(np.clip(gripper, 0.0, 1.0)),
            "clutch": clutch,
        }

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5 * RECV_POLL_S + 1.0)
        self._sock.close()
