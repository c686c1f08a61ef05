"""Safety limits on commanded end-effector poses, applied on both ends.

The client clips what it asks for; the server (sim or ROS bridge) clips again,
independently, before anything reaches the arm. A pose is float64 [7]:
position (m, base frame) then a unit quaternion (x, y, z, w).

Defaults follow the authors' gym-franka workspace: x in [0.3, 0.8],
y in [-0.5, 0.5], z in [0, 0.5] m, at most 0.05 m per axis and pi/10 rad per
step. ``SIM_LIMITS`` fit the robosuite tasks (base frame: the table is at
z = -0.11 m) and the controller's own per-step range (0.05 m per axis,
0.5 rad per rotation axis), so a simulated robot moves as the in-process env.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from latentnn.errors import LatentnnError


@dataclass
class SafetyLimits:
    box_low: tuple[float, float, float] = (0.3, -0.5, 0.0)
    """Lower corner of the workspace box for the end effector, metres (base frame)."""
    box_high: tuple[float, float, float] = (0.8, 0.5, 0.5)
    """Upper corner of the workspace box, metres."""
    max_step_m: float = 0.05
    """Largest change of each position coordinate between two consecutive commanded
    poses, metres (per axis, as the simulator's controller limits it)."""
    max_step_rad: float = math.pi / 10
    """Largest orientation change between two consecutive commanded poses, radians."""

    def __post_init__(self) -> None:
        low, high = np.asarray(self.box_low, float), np.asarray(self.box_high, float)
        if low.shape != (3,) or high.shape != (3,) or not np.all(low < high):
            raise LatentnnError(
                f"workspace box must be 3 lows below 3 highs, got {self.box_low} / {self.box_high}"
            )
        if not 0 < self.max_step_m <= 0.2 or not 0 < self.max_step_rad <= math.pi / 2:
            raise LatentnnError(
                f"per-step limits out of range: max_step_m={self.max_step_m} (0, 0.2], "
                f"max_step_rad={self.max_step_rad} (0, pi/2]"
            )
        self.box_low = tuple(float(v) for v in low)
        self.box_high = tuple(float(v) for v in high)

    def as_dict(self) -> dict:
        return asdict(self)


#: the robosuite tasks' workspace in the Panda base frame, and its controller's step
SIM_LIMITS = SafetyLimits(
    box_low=(0.2, -0.5, -0.15), box_high=(0.9, 0.5, 0.5), max_step_m=0.05, max_step_rad=0.9
)


# ---- quaternions (x, y, z, w) ------------------------------------------------
def quat_normalize(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    n = np.linalg.norm(q)
    if not np.isfinite(n) or n < 1e-9:
        raise LatentnnError(f"not a rotation quaternion: {q}")
    q = q / n
    return q if q[3] >= 0 else -q  # one of the two equal rotations, w >= 0


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b (apply b, then a)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def quat_conj(q: np.ndarray) -> np.ndarray:
    return np.array([-q[0], -q[1], -q[2], q[3]])


def quat_from_rotvec(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    angle = float(np.linalg.norm(v))
    if angle < 1e-12:
        return np.array([0.0, 0.0, 0.0, 1.0])
    axis = v / angle
    return np.concatenate([axis * math.sin(angle / 2), [math.cos(angle / 2)]])


def quat_to_rotvec(q: np.ndarray) -> np.ndarray:
    q = quat_normalize(q)
    s = float(np.linalg.norm(q[:3]))
    if s < 1e-12:
        return np.zeros(3)
    return q[:3] / s * 2.0 * math.atan2(s, q[3])


def quat_angle(a: np.ndarray, b: np.ndarray) -> float:
    """Rotation angle between two orientations, radians in [0, pi]."""
    d = abs(float(np.dot(quat_normalize(a), quat_normalize(b))))
    return 2.0 * math.acos(min(1.0, d))


def quat_slerp(a: np.ndarray, b: np.ndarray, t: float) -> np.ndarray:
    a, b = quat_normalize(a), quat_normalize(b)
    if np.dot(a, b) < 0:
        b = -b
    rel = quat_mul(b, quat_conj(a))
    return quat_normalize(quat_mul(quat_from_rotvec(quat_to_rotvec(rel) * t), a))


# ---- the limits ----------------------------------------------------------------
def check_pose(pose: np.ndarray) -> np.ndarray:
    pose = np.asarray(pose, dtype=np.float64).reshape(-1)
    if pose.shape != (7,) or not np.all(np.isfinite(pose)):
        raise LatentnnError(f"a pose is 7 finite numbers (x, y, z, qx, qy, qz, qw), got {pose}")
    return np.concatenate([pose[:3], quat_normalize(pose[3:])])


def clamp_pose(
    target: np.ndarray, previous: np.ndarray, limits: SafetyLimits
) -> tuple[np.ndarray, bool]:
    """The pose closest to ``target`` that is inside the box and one step from ``previous``.

    Returns (pose, clipped). ``previous`` is the last pose sent to the arm; if
    it is outside the box (e.g. the arm was moved by hand), the result still
    moves at most one step towards the box, never jumps into it.
    """
    target, previous = check_pose(target), check_pose(previous)
    low, high = np.asarray(limits.box_low), np.asarray(limits.box_high)
    pos = np.clip(target[:3], low, high)
    # per axis: with ``previous`` in the box the result stays in it (the box is
    # axis-aligned), and each coordinate lies between previous and target
    pos = previous[:3] + np.clip(pos - previous[:3], -limits.max_step_m, limits.max_step_m)
    quat = target[3:]
    angle = quat_angle(previous[3:], quat)
    if angle > limits.max_step_rad:
        quat = quat_slerp(previous[3:], quat, limits.max_step_rad / angle)
    out = np.concatenate([pos, quat_normalize(quat)])
    clipped = bool(
        np.max(np.abs(out[:3] - target[:3])) > 1e-9 or quat_angle(out[3:], target[3:]) > 1e-7
    )
    return out, clipped


def pose_violation(
    pose: np.ndarray, previous: np.ndarray | None, limits: SafetyLimits, tol: float = 1e-9
) -> str:
    """'' if ``pose`` obeys the limits (relative to ``previous``), else what it breaks."""
    pose = check_pose(pose)
    low, high = np.asarray(limits.box_low), np.asarray(limits.box_high)
    if np.any(pose[:3] < low - tol) or np.any(pose[:3] > high + tol):
        return f"position {pose[:3]} outside the box {limits.box_low}..{limits.box_high}"
    if previous is not None:
        previous = check_pose(previous)
        d = float(np.max(np.abs(pose[:3] - previous[:3])))
        if d > limits.max_step_m + tol:
            return f"position step {d:.4f} m > {limits.max_step_m}"
        a = quat_angle(previous[3:], pose[3:])
        if a > limits.max_step_rad + 1e-5:
            return f"orientation step {a:.4f} rad > {limits.max_step_rad:.4f}"
    return ""


@dataclass
class GripperDebounce:
    """Turns gripper commands into open/close with hysteresis and a minimum hold time.

    ``min_interval_s`` = 0 passes the command through unchanged (the simulator's
    continuous gripper, as in-process). Otherwise the output is -1 (open) or +1
    (closed); it changes only when the command crosses +-``threshold`` and the
    last change is at least ``min_interval_s`` old, so a noisy policy cannot
    chatter the fingers.
    """

    min_interval_s: float = 0.0
    threshold: float = 0.5
    state: float = -1.0
    _changed_at: float = field(default=-math.inf, repr=False)
    suppressed: int = 0

    def reset(self) -> None:
        """The arm opened its gripper (a reset): open, and free to change at once."""
        self.state, self._changed_at = -1.0, -math.inf

    def __call__(self, command: float, now: float | None = None) -> float:
        command = float(np.clip(command, -1.0, 1.0))
        if not np.isfinite(command):
            return self.state
        if self.min_interval_s <= 0:
            self.state = command
            return command
        now = time.monotonic() if now is None else now
        wanted = 1.0 if command > self.threshold else -1.0 if command < -self.threshold else None
        if wanted is None or wanted == self.state:
            return self.state
        if now - self._changed_at < self.min_interval_s:
            self.suppressed += 1
            return self.state
        self.state, self._changed_at = wanted, now
        return self.state
