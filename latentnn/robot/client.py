"""The client end of the robot protocol: requests with ids and deadlines over ZeroMQ.

A DEALER socket talks to the server's ROUTER. Every wait is bounded: a reply
that misses its deadline raises :class:`RobotTimeout` (late replies to old
requests are recognised by id and dropped); :meth:`RobotClient.reconnect`
opens a fresh socket and session with exponential backoff, within a total
time limit. The client knows nothing of poses or safety (see ``env.py``).
"""

from __future__ import annotations

import time
import uuid
from typing import Any

import zmq

from latentnn.errors import LatentnnError
from latentnn.robot import protocol


class RobotTimeout(LatentnnError):
    """No reply within the deadline (the server may be slow, gone, or restarting)."""


class RobotRefused(LatentnnError):
    """The server refused the session (protocol version, config hash, or busy)."""


class RobotError(LatentnnError):
    """The server answered with status ``error``; ``code`` says why."""

    def __init__(self, message: str, code: str = "", reply: dict | None = None) -> None:
        super().__init__(message)
        self.code = code
        self.reply = reply


class RobotClient:
    """Requests to one robot server.

    Args:
        address: e.g. ``tcp://127.0.0.1:5555``.
        config: the settings the server must share (their hash is sent in ``hello``).
        timeout_s: default deadline of a request.
        connect_timeout_s: total time :meth:`connect` / :meth:`reconnect` may take.
        name: sent in ``hello``, shown in the server's log and in "busy" refusals.
    """

    def __init__(
        self,
        address: str,
        config: dict[str, Any],
        timeout_s: float = 2.0,
        connect_timeout_s: float = 10.0,
        name: str = "latentnn",
        context: zmq.Context | None = None,
    ) -> None:
        self.address = address
        self.config = config
        self.config_hash = protocol.config_hash(config)
        self.timeout_s = float(timeout_s)
        self.connect_timeout_s = float(connect_timeout_s)
        self.name = name
        self._ctx = context or zmq.Context.instance()
        self._sock: zmq.Socket | None = None
        self._next_id = 1
        # one identity for the client's life: after a reconnect the server sees the same
        # client again (its session continues) instead of a second one it must refuse
        self.identity = f"{name}-{uuid.uuid4().hex[:8]}".encode()
        self.boot: str | None = None  # the server's boot id from the last hello
        self.clock_offset_s = 0.0
        self.restarts_seen = 0

    # ---- connection --------------------------------------------------------------
    def _open(self) -> None:
        self._close_socket()
        sock = self._ctx.socket(zmq.DEALER)
        sock.setsockopt(zmq.LINGER, 0)
        sock.setsockopt(zmq.IDENTITY, self.identity)
        sock.setsockopt(zmq.MAXMSGSIZE, protocol.MAX_MESSAGE_BYTES)
        sock.connect(self.address)
        self._sock = sock

    def _close_socket(self) -> None:
        if self._sock is not None:
            self._sock.close(linger=0)
            self._sock = None

    def connect(self, timeout_s: float | None = None) -> dict[str, Any]:
        """Open a session (``hello``); retries with backoff until ``timeout_s``.

        Raises RobotRefused at once on a version or config mismatch, or when the
        robot is busy after the whole timeout; RobotTimeout if no server answers.
        """
        limit = time.monotonic() + (self.connect_timeout_s if timeout_s is None else timeout_s)
        delay, last = 0.05, None
        while True:
            self._open()
            try:
                t0 = time.time()
                reply = self.request(
                    "hello",
                    timeout_s=min(self.timeout_s, max(0.05, limit - time.monotonic())),
                    version=protocol.PROTOCOL_VERSION,
                    config_hash=self.config_hash,
                    client=self.name,
                )
                t1 = time.time()
                if reply["status"] == "error":
                    raise RobotError(f"hello: {reply.get('error')}", reply.get("code", ""), reply)
            except RobotError as exc:
                if exc.code != "busy":
                    self._close_socket()
                    raise RobotRefused(f"robot server at {self.address} refused: {exc}") from exc
                last = exc
            except RobotTimeout as exc:
                last = exc
            else:
                state = reply["state"] or {}
                # the server's clock minus ours (NTP's estimate): deadlines are sent in the
                # server's time, so two machines' clocks need not agree
                self.clock_offset_s = ((reply["t_recv"] - t0) + (reply["t_send"] - t1)) / 2.0
                boot = state.get("boot")
                if self.boot is not None and boot != self.boot:
                    self.restarts_seen += 1
                self.boot = boot
                return state
            if time.monotonic() + delay >= limit:
                self._close_socket()
                if isinstance(last, RobotError):
                    raise RobotRefused(f"robot server at {self.address}: {last}") from last
                raise RobotTimeout(
                    f"no robot server answered at {self.address} within "
                    f"{self.connect_timeout_s if timeout_s is None else timeout_s:.1f} s"
                ) from last
            time.sleep(delay)
            delay = min(1.0, delay * 2)

    def close(self, timeout_s: float = 0.2) -> None:
        """End the session politely if the server answers quickly; always close."""
        if self._sock is not None:
            try:
                self.call("bye", timeout_s=timeout_s)
            except LatentnnError:
                pass
        self._close_socket()

    # ---- requests ----------------------------------------------------------------
    def request(self, cmd: str, timeout_s: float | None = None, **args: Any) -> dict[str, Any]:
        """Send one request and return the whole reply (any status)."""
        if self._sock is None:
            raise RobotTimeout("not connected to the robot server")
        timeout = self.timeout_s if timeout_s is None else float(timeout_s)
        req_id = self._next_id
        self._next_id += 1
        t0 = time.time()
        msg = protocol.make_request(
            req_id, cmd, deadline=t0 + self.clock_offset_s + timeout, **args
        )
        try:
            self._sock.send(protocol.encode(msg), zmq.NOBLOCK)
        except zmq.Again as exc:
            raise RobotTimeout(f"{cmd}: send queue full (server unreachable)") from exc
        end = time.monotonic() + timeout
        while True:
            left = end - time.monotonic()
            if left <= 0 or not self._sock.poll(int(left * 1000) + 1, zmq.POLLIN):
                if time.monotonic() >= end:
                    raise RobotTimeout(f"{cmd}: no reply within {timeout:.2f} s")
                continue
            try:
                reply = protocol.decode(self._sock.recv())
            except protocol.ProtocolError:
                continue  # not an answer: keep waiting, within the deadline
            if reply.get("id") != req_id:
                continue  # a late reply to a request we gave up on
            if reply.get("v") != protocol.PROTOCOL_VERSION:
                raise RobotRefused(
                    f"server speaks protocol {reply.get('v')}, "
                    f"this client {protocol.PROTOCOL_VERSION}"
                )
            reply["latency_s"] = time.time() - t0
            return reply

    def call(self, cmd: str, timeout_s: float | None = None, **args: Any) -> dict[str, Any]:
        """Send one request; return its state, or raise RobotError for status error."""
        reply = self.request(cmd, timeout_s, **args)
        if reply["status"] == "error":
            raise RobotError(
                f"{cmd}: {reply.get('error') or reply.get('code')}", reply.get("code", ""), reply
            )
        return reply["state"] or {}
