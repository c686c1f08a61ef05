"""``RobotEnv``: the task contract of every latentnn env, served by a robot over the network.

Action: float32 [7] in [-1, 1] -> position delta (``pos_gain`` m per unit and
axis), rotation delta (``rot_gain`` rad per unit and axis, a rotation vector in
the base frame, as robosuite's OSC_POSE reads it) and gripper (-1 open, +1
closed). The delta is applied to the *commanded* pose (the impedance
controller's equilibrium, not the measured pose, which sags under contact and
gravity), then clipped to the workspace box and the per-step limit here; the
server clips again on its side. Observation: uint8 [6, H, W] from the two
frames in each reply. Reward: ``r_done`` on success (the simulator's check or
a pixel detector), ``r_live`` otherwise; at most ``max_steps`` steps.

Faults never hang a step: a reply past its deadline, a dropped connection, a
restarted server or a reflex is reported in ``info["robot"]["fault"]`` and
recovered from (reconnect with backoff, ``recover``, roll back to the last
good pose) within ``robot.recover_timeout_s``; when that fails the episode
ends as truncated. Per-step figures go to ``info["metrics"]`` (``robot/``
keys, logged by the training loop).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from latentnn.config import RobotConfig
from latentnn.envs.base import PixelTaskEnv, enlarge
from latentnn.errors import LatentnnError
from latentnn.robot import protocol
from latentnn.robot.client import RobotClient, RobotError, RobotRefused, RobotTimeout
from latentnn.robot.safety import (
    SIM_LIMITS,
    SafetyLimits,
    check_pose,
    clamp_pose,
    quat_from_rotvec,
    quat_mul,
)

STATUS_KEYS = ("ok", "clipped", "reflex", "error")
#: error codes after which ``recover`` makes the arm usable again
RECOVERABLE_CODES = ("reflex", "stop", "arm", "recover_failed")


def robot_limits(cfg: RobotConfig) -> SafetyLimits:
    """The safety limits ``cfg`` asks for (both ends hash them)."""
    base = SIM_LIMITS if cfg.sim_task else SafetyLimits()
    low, high = base.box_low, base.box_high
    if cfg.box:
        try:
            v = [float(x) for x in cfg.box.split(",")]
        except ValueError:
            v = []
        if len(v) != 6:
            raise LatentnnError(f"robot.box needs 6 numbers 'x0,y0,z0,x1,y1,z1', got {cfg.box!r}")
        low, high = tuple(v[:3]), tuple(v[3:])
    return SafetyLimits(
        box_low=low,
        box_high=high,
        max_step_m=cfg.max_step_m or base.max_step_m,
        max_step_rad=cfg.max_step_rad or base.max_step_rad,
    )


def robot_config_dict(cfg: RobotConfig, image_size: int) -> dict[str, Any]:
    """What this client and the server must agree on (``protocol.shared_config``)."""
    return protocol.shared_config(robot_limits(cfg).as_dict(), image_size, cfg.sim_task)


def config_diff(ours: dict[str, Any], theirs: dict[str, Any]) -> str:
    def flat(d: dict, prefix: str = "") -> dict[str, Any]:
        out: dict[str, Any] = {}
        for k, v in d.items():
            if isinstance(v, dict):
                out.update(flat(v, f"{prefix}{k}."))
            else:
                out[f"{prefix}{k}"] = list(v) if isinstance(v, (list, tuple)) else v
        return out

    a, b = flat(ours), flat(theirs)
    keys = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
    return "; ".join(f"{k}: ours {a.get(k)!r}, server {b.get(k)!r}" for k in keys)


class RobotEnv(PixelTaskEnv):
    task = "robot"
    camera_names = ("camera0", "camera1")

    def __init__(
        self,
        image_size: int = 64,
        max_steps: int = 30,
        r_done: float = 100.0,
        r_live: float = -1.0,
        seed: int | None = None,
        robot: RobotConfig | None = None,
    ) -> None:
        super().__init__(image_size, max_steps, r_done, r_live, seed)
        self.cfg = robot or RobotConfig()
        self.limits = robot_limits(self.cfg)
        self.pos_gain = float(self.cfg.pos_gain)
        self.rot_gain = float(self.cfg.rot_gain or (0.5 if self.cfg.sim_task else 0.1))
        if not 0 < self.pos_gain <= self.limits.max_step_m:
            raise LatentnnError(
                f"robot.pos_gain {self.pos_gain} must be in "
                f"(0, max_step_m={self.limits.max_step_m}]"
            )
        self._detector = _make_detector(self.cfg.success)
        self.config = robot_config_dict(self.cfg, image_size)
        self.client = RobotClient(
            self.cfg.address,
            self.config,
            timeout_s=self.cfg.timeout_s,
            connect_timeout_s=self.cfg.connect_timeout_s,
        )
        self._connected = False
        self._cmd: np.ndarray | None = None  # commanded (equilibrium) pose
        self._last_good: np.ndarray | None = None
        self._state: dict[str, Any] = {}
        self._obs: np.ndarray | None = None
        self._gripper = -1.0
        self.counts = dict.fromkeys(
            (*STATUS_KEYS, "timeouts", "reconnects", "restarts", "recoveries", "truncated_faults"),
            0,
        )

    # ---- connection ----------------------------------------------------------------
    def _connect(self, timeout_s: float | None = None) -> None:
        try:
            self.client.connect(timeout_s)
        except RobotRefused as exc:
            reply = getattr(exc.__cause__, "reply", None) or {}
            theirs = (reply.get("state") or {}).get("config")
            detail = f" ({config_diff(self.config, theirs)})" if theirs else ""
            raise LatentnnError(f"{exc}{detail}") from exc
        self._connected = True
        if self.cfg.stiffness:
            t, r = (float(x) for x in self.cfg.stiffness.split(","))
            self.client.call("set_gains", translational=t, rotational=r)

    def _reconnect(self, timeout_s: float) -> None:
        self.counts["reconnects"] += 1
        restarts = self.client.restarts_seen
        self._connected = False
        self._connect(timeout_s)
        self.counts["restarts"] += self.client.restarts_seen - restarts

    # ---- gymnasium API -------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        self._begin_episode(seed, options)
        end = time.monotonic() + self.cfg.reset_timeout_s + self.cfg.connect_timeout_s
        last: Exception | None = None
        while time.monotonic() < end:
            try:
                if not self._connected:
                    self._connect(max(0.1, min(self.cfg.connect_timeout_s, end - time.monotonic())))
                reply = self.client.request(
                    "reset",
                    timeout_s=self.cfg.reset_timeout_s,
                    seed=None if seed is None else int(seed),
                )
                if reply["status"] == "error":
                    code = reply.get("code")
                    if code == "no_session":
                        self._connected = False
                        continue
                    if code in RECOVERABLE_CODES:  # a reflex, a stop, an arm fault
                        self.client.call("recover", timeout_s=self.cfg.reset_timeout_s)
                        continue
                    raise RobotError(f"reset: {reply.get('error')}", code or "")
                self._take(reply["state"])
                # step from the server's commanded pose (an equilibrium, where the
                # arm has one), not the measured one that lags it
                ref = self._state.get("commanded", self._state["pose"])
                self._cmd = self._last_good = check_pose(ref)
                self._gripper = -1.0
                success = self._success()
                self._episode_success = success
                return self._obs, self._info(success, "")
            except RobotTimeout as exc:
                last, self._connected = exc, False
                self.counts["timeouts"] += 1
        raise LatentnnError(f"robot server at {self.cfg.address} did not reset: {last}")

    def step(self, action):
        if self._cmd is None:
            raise LatentnnError("call reset() before step()")
        a = np.clip(np.asarray(action, dtype=np.float32).reshape(7), -1.0, 1.0)
        target = np.concatenate(
            [
                self._cmd[:3] + a[:3] * self.pos_gain,
                quat_mul(quat_from_rotvec(a[3:6] * self.rot_gain), self._cmd[3:]),
            ]
        )
        target, _ = clamp_pose(target, self._cmd, self.limits)
        t0 = time.perf_counter()
        self._gripper = float(a[6])
        status, fault = self._move(target, self._gripper)
        latency_ms = 1000 * (time.perf_counter() - t0)
        self._t += 1
        truncated_fault = status is None
        if truncated_fault:
            self.counts["truncated_faults"] += 1
            success = False
        else:
            success = self._success()
        reward, terminated, truncated = self._outcome(success, cut=truncated_fault)
        info = self._info(success, fault)
        info["robot"].update({"status": status or "error", "latency_ms": latency_ms})
        info["metrics"] = {"robot/latency_ms": latency_ms, "robot/fault": float(bool(fault))}
        for k in STATUS_KEYS:
            info["metrics"][f"robot/status_{k}"] = float(
                status == k or (k == "error" and not status)
            )
        return self._obs, reward, terminated, truncated, info

    def close(self) -> None:
        self.client.close()
        self._connected = False

    # ---- one move, with recovery -----------------------------------------------------
    def _move(self, target: np.ndarray, gripper: float) -> tuple[str | None, str]:
        """(status, fault) of one move; status None when recovery failed."""
        try:
            reply = self.client.request("move", pose=target, gripper=gripper, ttl_s=self.cfg.ttl_s)
        except RobotTimeout:
            self.counts["timeouts"] += 1
            return self._recover("timeout")
        status = reply["status"]
        if status == "error":
            self.counts["error"] += 1
            code = reply.get("code")
            if code == "no_session":
                return self._recover("restart")
            return self._recover("error" if code in RECOVERABLE_CODES else "resync")
        self.counts[status] += 1
        self._take(reply["state"])
        if status == "reflex":
            return self._recover("reflex")
        self._cmd = self._last_good = self._commanded(target)
        return status, ""

    def _commanded(self, fallback: np.ndarray) -> np.ndarray:
        """The pose the server actually sent to the arm (after its own clamp)."""
        ref = self._state.get("commanded")
        return fallback if ref is None else check_pose(ref)

    def _recover(self, fault: str) -> tuple[str | None, str]:
        """Make the next step safe again, within ``recover_timeout_s``.

        timeout / restart: reconnect (the same session if the server is still there)
        and resynchronise with the server's commanded pose; the move may or may not
        have run. reflex / error: ``recover``, then roll back towards the last good
        pose. Only a reflex or an arm fault sends ``recover``: for a plain timeout the
        controller's equilibrium is unchanged and must stay the reference.
        """
        end = time.monotonic() + self.cfg.recover_timeout_s
        reconnect = fault in ("timeout", "restart")
        while time.monotonic() < end:
            try:
                if reconnect or not self._connected:
                    self._reconnect(max(0.1, end - time.monotonic()))
                    reconnect = False
                if fault in ("reflex", "error"):
                    self.client.call("recover", timeout_s=self.cfg.timeout_s)
                state = self.client.call("state")
                ref = check_pose(state.get("commanded", state["pose"]))
                if fault not in ("reflex", "error"):
                    self._take(state)
                    self._cmd = ref
                    self.counts["recoveries"] += 1
                    return "error", fault
                back, _ = clamp_pose(self._last_good, ref, self.limits)
                reply = self.client.request(
                    "move", pose=back, gripper=self._gripper, ttl_s=self.cfg.ttl_s
                )
                if reply["status"] in ("ok", "clipped"):
                    self._take(reply["state"])
                    self._cmd = self._commanded(back)
                    self.counts["recoveries"] += 1
                    return "reflex" if fault == "reflex" else "error", fault
            except RobotRefused:
                return None, fault  # another client took the robot: not ours to fight for
            except (RobotTimeout, RobotError):
                self._connected = False
                reconnect = True
                time.sleep(0.05)
        return None, fault

    # ---- helpers ----------------------------------------------------------------------
    def _take(self, state: dict[str, Any]) -> None:
        frames = state.get("frames")
        size = (2, self.image_size, self.image_size, 3)
        if not isinstance(frames, np.ndarray) or frames.shape != size or frames.dtype != np.uint8:
            got = getattr(frames, "shape", None)
            raise LatentnnError(
                f"robot server sent frames {got}, expected uint8 {list(size)} "
                f"(set the same image size on both ends)"
            )
        self._state = state
        self._last_frames = [frames[0], frames[1]]
        self._obs = np.ascontiguousarray(np.concatenate(list(frames), axis=2).transpose(2, 0, 1))

    def _success(self) -> bool:
        if self._detector is None:
            s = self._state.get("success")
            if s is None:
                raise LatentnnError(
                    "robot.success=server, but this server reports no success "
                    "(a real robot): choose a pixel detector preset"
                )
            return bool(s)
        return bool(self._detector(self._obs)[0])

    def _info(self, success: bool, fault: str) -> dict[str, Any]:
        pose = np.asarray(self._state.get("pose", np.zeros(7)), dtype=np.float64)
        gripper = float(self._state.get("gripper", 0.0))
        return {
            "success": success,
            "episode_success": self._episode_success,
            "state": np.concatenate([pose, [gripper]]),
            "gt": {
                "eef_pos": pose[:3].copy(),
                "eef_quat": pose[3:].copy(),
                "gripper": np.array([gripper]),
            },
            "robot": {"fault": fault},
        }

    def render(self, size: int | None = None) -> np.ndarray:
        """The server's last two frames side by side; with ``size``, enlarged to about that
        many pixels (the server renders at the observation size only)."""
        if self._last_frames is None:
            raise LatentnnError("call reset() before render()")
        frames = enlarge(self._last_frames, size) if size else self._last_frames
        return np.concatenate(frames, axis=1)


def _make_detector(name: str):
    if name == "server":
        return None
    from latentnn.robot import detectors

    if name not in detectors.PRESETS:
        raise LatentnnError(
            f"unknown robot.success {name!r}: 'server' or one of {', '.join(detectors.PRESETS)}"
        )
    return detectors.PixelSuccessDetector(name)
