"""The server end of the robot protocol, shared by the simulated robot and the ROS bridge.

One thread, one ROUTER socket, one client at a time. Before anything reaches
the :class:`~latentnn.robot.arm.Arm` this layer enforces, independently of
the client:

- the workspace box and the per-step delta limit (``safety.clamp_pose``,
  relative to the last pose it sent to the arm);
- deadlines: a request that arrives after its deadline is not executed;
- a watchdog: when no ``move`` arrives within the last one's time-to-live the
  arm holds its pose;
- one session: a second client is refused (``busy``) while the first is
  alive; a client silent for ``session_timeout_s`` loses the robot;
- gripper debouncing (``safety.GripperDebounce``);
- after a reflex or ``stop``, moves are refused until ``recover``.

Faults for testing (``FaultConfig``): added latency (e.g. the paper's ~0.5 s
real-robot step), dropped replies, injected reflexes and restarts (socket
closed and re-bound, session lost, new boot id).
"""

from __future__ import annotations

import random
import threading
import time
import uuid
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import zmq

from latentnn.errors import LatentnnError
from latentnn.robot import protocol
from latentnn.robot.arm import Arm
from latentnn.robot.safety import GripperDebounce, SafetyLimits, check_pose, clamp_pose

#: a move may not ask to be kept for longer than this
MAX_TTL_S = 5.0
#: a request may not claim to stay valid for longer than this after it arrives
MAX_DEADLINE_S = 120.0


@dataclass
class FaultConfig:
    latency_s: float = 0.0
    """Added before every reply to move/reset/state (an arm that takes this long per step)."""
    jitter_s: float = 0.0
    """Uniform random extra latency in [0, jitter_s]."""
    drop_rate: float = 0.0
    """Fraction of replies never sent (the command itself still runs)."""
    reflex_rate: float = 0.0
    """Fraction of moves that end in a reflex instead of moving."""
    restart_every: int = 0
    """Every N requests, close and re-bind the socket: a server restart (0 = never)."""
    seed: int = 0
    """Seed of the fault draws."""

    def __post_init__(self) -> None:
        for name in ("drop_rate", "reflex_rate"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise LatentnnError(f"--fault-{name.replace('_', '-')} must be in [0, 1]")
        if self.latency_s < 0 or self.jitter_s < 0 or self.restart_every < 0:
            raise LatentnnError("fault latency, jitter and restart interval must be >= 0")


class BadRequest(LatentnnError):
    """A request whose arguments this server refuses (reply code ``bad_args``)."""


def _number(args: dict, key: str, default: float | None = None) -> float:
    """A finite real argument (not a bool, string or array), else BadRequest."""
    value = args.get(key, default)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        raise BadRequest(f"{key} must be a finite number, got {value!r}")
    return float(value)


def _seed(args: dict) -> int | None:
    seed = args.get("seed")
    if seed is None:
        return None
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**63:
        raise BadRequest(f"seed must be None or an integer in [0, 2**63), got {seed!r}")
    return seed


def check_bind_address(address: str, allow_remote: bool) -> str:
    """Refuse to listen beyond this machine unless asked to."""
    if not address.startswith("tcp://"):
        raise LatentnnError(f"robot server address must be tcp://HOST:PORT, got {address!r}")
    host = address[len("tcp://") :].rsplit(":", 1)[0]
    if host not in ("127.0.0.1", "localhost") and not allow_remote:
        raise LatentnnError(
            f"refusing to listen on {host}: the robot server binds to 127.0.0.1 unless "
            "--allow-remote is given (then firewall the port: anyone who reaches it moves the arm)"
        )
    return address


class RobotServer:
    def __init__(
        self,
        arm: Arm,
        limits: SafetyLimits,
        address: str = "tcp://127.0.0.1:5555",
        session_timeout_s: float = 5.0,
        gripper_debounce_s: float = 0.0,
        faults: FaultConfig | None = None,
        log: Callable[[str], None] | None = None,
    ) -> None:
        self.arm = arm
        self.limits = limits
        self.address = address
        self.session_timeout_s = float(session_timeout_s)
        self.faults = faults or FaultConfig()
        self.log = log or (lambda line: None)
        self.config = protocol.shared_config(limits.as_dict(), **arm.config)
        self.config_hash = protocol.config_hash(self.config)
        self.gripper = GripperDebounce(min_interval_s=gripper_debounce_s)
        self.stats: Counter[str] = Counter()
        self._rng = random.Random(self.faults.seed)
        self._ctx = zmq.Context()
        self._sock: zmq.Socket | None = None
        self.boot = uuid.uuid4().hex[:12]
        self._owner: bytes | None = None
        self._owner_seen = 0.0
        self._last_sent: np.ndarray | None = None  # last pose given to the arm
        self._hold_at: float | None = None  # monotonic time the watchdog holds the arm
        self._blocked = ""  # "reflex" or "stop": moves refused until recover

    # ---- socket ------------------------------------------------------------------
    def _bind(self, timeout_s: float = 5.0) -> None:
        """Bind the ROUTER socket; a port just released (a restart) may take a moment."""
        end = time.monotonic() + timeout_s
        while True:
            sock = self._ctx.socket(zmq.ROUTER)
            sock.setsockopt(zmq.LINGER, 0)
            sock.setsockopt(zmq.MAXMSGSIZE, protocol.MAX_MESSAGE_BYTES)
            # a client that reconnects (same identity, new connection) takes its place
            sock.setsockopt(zmq.ROUTER_HANDOVER, 1)
            try:
                if self.address.endswith(":0"):
                    host = self.address.rsplit(":", 1)[0]
                    self.address = f"{host}:{sock.bind_to_random_port(host)}"
                else:
                    sock.bind(self.address)
            except zmq.ZMQError as exc:
                sock.close(linger=0)
                if time.monotonic() >= end:
                    raise LatentnnError(
                        f"robot server cannot listen on {self.address}: {exc}"
                    ) from exc
                time.sleep(0.05)
                continue
            self._sock = sock
            return

    def _restart(self) -> None:
        """A simulated server restart: socket, session and boot id are new."""
        self.stats["restarts"] += 1
        self.log("robot-server: restart (fault injection)")
        if self._sock is not None:
            self._sock.close(linger=0)
            self._sock = None
        self._owner, self._hold_at = None, None
        self.arm.hold()
        self.boot = uuid.uuid4().hex[:12]
        self._bind()

    # ---- main loop ---------------------------------------------------------------
    def serve(
        self,
        stop: threading.Event | None = None,
        duration_s: float | None = None,
        ready: threading.Event | None = None,
    ) -> None:
        """Answer requests until ``stop`` is set (or ``duration_s`` passes)."""
        end = None if duration_s is None else time.monotonic() + duration_s
        try:
            self._bind()
            self.log(f"robot-server: listening on {self.address} (config {self.config_hash})")
            if ready is not None:
                ready.set()
            while not (stop is not None and stop.is_set()):
                if end is not None and time.monotonic() >= end:
                    break
                self._watchdog()
                if not self._sock.poll(50, zmq.POLLIN):
                    continue
                frames = self._sock.recv_multipart()
                if len(frames) != 2:
                    self.stats["malformed"] += 1
                    continue
                self._handle(frames[0], frames[1])
        finally:
            self.arm.hold()
            self._ctx.destroy(linger=0)  # closes every socket, never blocks

    def _watchdog(self) -> None:
        now = time.monotonic()
        if self._hold_at is not None and now >= self._hold_at:
            self._hold_at = None
            self.arm.hold()
            self.stats["watchdog_holds"] += 1
            n = self.stats["watchdog_holds"]
            if n & (n - 1) == 0:  # 1, 2, 4, 8, ...: a slow client does not flood the log
                self.log(
                    f"robot-server: no command within its time-to-live; holding the pose "
                    f"({n} time{'s' if n > 1 else ''})"
                )
        if self._owner is not None and now - self._owner_seen > self.session_timeout_s:
            self.log(
                f"robot-server: client {self._owner.decode(errors='replace')} silent for "
                f"{self.session_timeout_s:.1f} s; session released, arm holds"
            )
            self._owner = None
            self.arm.hold()

    def _send(self, identity: bytes, reply: dict[str, Any]) -> None:
        if self.faults.drop_rate and self._rng.random() < self.faults.drop_rate:
            self.stats["dropped"] += 1
            return
        reply["t_send"] = time.time()
        self._sock.send_multipart([identity, protocol.encode(reply)])

    def _handle(self, identity: bytes, data: bytes) -> None:
        t_recv = time.time()
        self.stats["requests"] += 1
        try:
            req_id, cmd, deadline, args = protocol.check_request(protocol.decode(data))
        except protocol.ProtocolError as exc:
            self.stats["malformed"] += 1
            self._send(
                identity,
                protocol.make_reply(0, "error", code="bad_message", error=str(exc), t_recv=t_recv),
            )
            return

        def answer(status: str, state=None, code: str = "", error: str = "") -> None:
            self._send(
                identity,
                protocol.make_reply(req_id, status, state, code=code, error=error, t_recv=t_recv),
            )

        # hello moves nothing and is how a client learns the server's clock: no deadline
        if cmd != "hello" and not t_recv <= deadline <= t_recv + MAX_DEADLINE_S:
            # never act on a command its sender has already given up on (NaN included),
            # nor on one that claims to stay valid for minutes (clocks far apart)
            self.stats["expired"] += 1
            answer(
                "error",
                code="expired",
                error=f"deadline {deadline - t_recv:+.3f} s from arrival: not in "
                f"[0, {MAX_DEADLINE_S:g}] s (late, or the clocks disagree)",
            )
            return
        if cmd == "hello":
            self._hello(identity, args, answer)
        elif identity != self._owner:
            answer(
                "error",
                code="no_session",
                error="say hello first (no session, or the server restarted)",
            )
        else:
            try:
                self._command(cmd, args, answer)
            except BadRequest as exc:
                self.stats["bad_args"] += 1
                answer("error", code="bad_args", error=str(exc))
            except LatentnnError as exc:  # the arm's own fault: stale state, lost camera, ...
                self.stats["arm_errors"] += 1
                answer("error", code="arm", error=str(exc))
            except Exception as exc:  # noqa: BLE001 - one bad request must not end serving
                # (a ROS exception from the arm, a bug): hold the arm, report, go on
                self.stats["internal_errors"] += 1
                self.arm.hold()
                self._hold_at = None
                self.log(f"robot-server: {cmd} failed ({type(exc).__name__}: {exc}); arm holds")
                answer("error", code="internal", error=f"{type(exc).__name__}: {exc}")
            # seen when its command is done: a long one (a reset drives home for seconds)
            # is not silence
            self._owner_seen = time.monotonic()
        if self.faults.restart_every and self.stats["requests"] % self.faults.restart_every == 0:
            self._restart()

    def _hello(self, identity: bytes, args: dict, answer) -> None:
        name = str(args.get("client", "?"))
        version = args.get("version")
        if not isinstance(version, int) or version != protocol.PROTOCOL_VERSION:
            answer(
                "error",
                code="version",
                error=f"protocol version {version!r} "
                f"refused: this server speaks {protocol.PROTOCOL_VERSION}",
            )
            return
        if not isinstance(args.get("config_hash"), str) or args["config_hash"] != self.config_hash:
            answer(
                "error",
                {"config": self.config},
                code="config",
                error=f"config hash {args.get('config_hash')} != server's "
                f"{self.config_hash}: client and server settings differ",
            )
            return
        now = time.monotonic()
        if self._owner not in (None, identity) and now - self._owner_seen <= self.session_timeout_s:
            self.stats["refused_busy"] += 1
            answer(
                "error",
                code="busy",
                error="another client holds the robot "
                f"({self._owner.decode(errors='replace')}); one client at a time",
            )
            return
        if self._owner != identity:
            self.log(f"robot-server: session opened by {name}")
        self._owner, self._owner_seen = identity, now
        answer("ok", {"boot": self.boot, "config": self.config, "config_hash": self.config_hash})

    def _command(self, cmd: str, args: dict, answer) -> None:
        if cmd == "bye":
            self._owner, self._hold_at = None, None
            self.arm.hold()
            answer("ok")
        elif cmd == "state":
            self._delay()
            answer("ok", self._state())
        elif cmd == "move":
            self._move(args, answer)
        elif cmd == "reset":
            seed = _seed(args)
            if self._blocked:
                answer(
                    "error",
                    self._state(),
                    code=self._blocked,
                    error=f"arm is in {self._blocked}: send recover before reset",
                )
                return
            # before the arm moves: a reset that fails half way leaves the reference at
            # the arm's last commanded step, not at the pose before the reset
            self._last_sent, self._hold_at = None, None
            self.arm.reset(seed)
            self.gripper.reset()  # the arm opened its gripper
            self._delay()
            answer("ok", self._state())
        elif cmd == "recover":
            was_reflex = self._blocked == "reflex"
            ok = self.arm.recover()
            if was_reflex:
                # the arm stopped itself: the next step is limited from its own reference
                self._last_sent = None
            self._blocked = "" if ok else "reflex"
            answer("ok" if ok else "error", self._state(), code="" if ok else "recover_failed")
        elif cmd == "set_gains":
            t, r = _number(args, "translational"), _number(args, "rotational")
            if not (0 <= t <= 3000 and 0 <= r <= 300):
                raise BadRequest(f"gains {t} N/m, {r} Nm/rad outside [0, 3000] / [0, 300]")
            self.arm.set_gains(t, r)
            answer("ok", self._state())
        elif cmd == "stop":
            self.arm.hold()
            self._blocked, self._hold_at = "stop", None
            answer("ok", self._state())

    def _move(self, args: dict, answer) -> None:
        self.stats["moves"] += 1
        if self._blocked:
            answer(
                "reflex" if self._blocked == "reflex" else "error",
                self._state(),
                code=self._blocked,
                error=f"arm is in {self._blocked}: send recover",
            )
            return
        pose_arg = args.get("pose")
        if not isinstance(pose_arg, np.ndarray | list) or np.size(pose_arg) != 7:
            raise BadRequest("move needs pose: 7 numbers (x, y, z, qx, qy, qz, qw)")
        try:
            target = check_pose(np.asarray(pose_arg, dtype=np.float64))
        except (TypeError, ValueError, LatentnnError) as exc:
            raise BadRequest(f"move needs pose [7] of finite numbers: {exc}") from exc
        ttl = _number(args, "ttl_s", 1.0)
        if not 0 < ttl <= MAX_TTL_S:
            raise BadRequest(f"ttl_s {ttl} outside (0, {MAX_TTL_S}]")
        previous = self._reference()
        pose, clipped = clamp_pose(target, previous, self.limits)
        gripper = self.gripper(_number(args, "gripper", -1.0))
        if self.faults.reflex_rate and self._rng.random() < self.faults.reflex_rate:
            status = "reflex"
        else:
            status = self.arm.move(pose, gripper)
            self._last_sent = pose
        if status == "reflex":
            self.stats["reflexes"] += 1
            self._blocked, self._hold_at = "reflex", None
            self.log("robot-server: reflex; moves refused until recover")
        else:
            self.stats["clipped" if clipped else "ok"] += 1
            self._hold_at = time.monotonic() + ttl
        self._delay()
        answer(status if status == "reflex" else ("clipped" if clipped else "ok"), self._state())

    def _delay(self) -> None:
        f = self.faults
        if f.latency_s or f.jitter_s:
            time.sleep(f.latency_s + (self._rng.random() * f.jitter_s if f.jitter_s else 0.0))

    def _reference(self) -> np.ndarray:
        """Where the next step is limited from: the last pose this server sent to the arm,
        or (after start, reset or recover, and always for an arm that ``tracks_measured``)
        the arm's own reference."""
        if self._last_sent is not None and not self.arm.tracks_measured:
            return self._last_sent
        return check_pose(self.arm.reference_pose())

    def _state(self) -> dict[str, Any]:
        state = dict(self.arm.state())
        state["commanded"] = self._reference()
        state["held"] = self._hold_at is None
        state["blocked"] = self._blocked
        state["time"] = time.time()
        return state
