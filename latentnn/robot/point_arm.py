"""A kinematic end effector behind the robot protocol: dry runs and tests without MuJoCo.

``latentnn robot-server --sim point`` serves it. The end effector moves to
each commanded position at once (no physics), the gripper is a number, and
the two frames are synthetic: camera 0 looks down (x, y), camera 1 from the
side (x, z); the end effector is a white dot, the goal a blue square. Success:
the end effector within ``GOAL_RADIUS`` of the goal. Every pose the server
hands it is kept in ``received``, so tests can check what reached "the arm".
"""

from __future__ import annotations

from typing import Any

import numpy as np

from latentnn.robot.arm import Arm
from latentnn.robot.safety import SIM_LIMITS, SafetyLimits

GOAL = np.array([0.65, 0.15, 0.1])
GOAL_RADIUS = 0.06
START = np.array([0.45, 0.0, 0.3])
_DOWN = np.array([1.0, 0.0, 0.0, 0.0])  # gripper pointing down (x, y, z, w)


class PointArm(Arm):
    def __init__(
        self, image_size: int = 32, seed: int | None = 0, limits: SafetyLimits = SIM_LIMITS
    ) -> None:
        self.image_size = int(image_size)
        self.limits = limits
        self.config = {"image_size": self.image_size, "sim": "point"}
        self._rng = np.random.default_rng(seed)
        self.received: list[np.ndarray] = []
        self.holds = 0
        self.gains: tuple[float, float] | None = None
        self.reset(seed)

    def reset(self, seed: int | None) -> None:
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self.pos = START + self._rng.uniform(-0.05, 0.05, 3)
        self.quat = _DOWN.copy()
        self.gripper_cmd = -1.0

    def state(self) -> dict[str, Any]:
        return {
            "pose": np.concatenate([self.pos, self.quat]),
            "gripper": 0.04 * (1 - self.gripper_cmd) / 2,
            "frames": self._frames(),
            "success": bool(np.linalg.norm(self.pos - GOAL) < GOAL_RADIUS),
        }

    def reference_pose(self) -> np.ndarray:
        return np.concatenate([self.pos, self.quat])

    def move(self, pose: np.ndarray, gripper: float) -> str:
        pose = np.asarray(pose, dtype=np.float64)
        self.received.append(pose.copy())
        self.pos, self.quat = pose[:3].copy(), pose[3:].copy()
        self.gripper_cmd = float(gripper)
        return "ok"

    def recover(self) -> bool:
        return True

    def hold(self) -> None:
        self.holds += 1

    def set_gains(self, translational: float, rotational: float) -> None:
        self.gains = (translational, rotational)

    # ---- synthetic cameras ----------------------------------------------------------
    def _pixel(self, value: float, axis: int) -> int:
        low, high = self.limits.box_low[axis], self.limits.box_high[axis]
        frac = (value - low) / (high - low)
        return int(np.clip(round(frac * (self.image_size - 1)), 0, self.image_size - 1))

    def _frames(self) -> np.ndarray:
        s = self.image_size
        frames = np.zeros((2, s, s, 3), dtype=np.uint8)
        frames[:] = (40, 40, 40)
        r = max(1, s // 16)
        for cam, (a, b) in enumerate(((0, 1), (0, 2))):
            gu, gv = self._pixel(GOAL[a], a), self._pixel(GOAL[b], b)
            frames[cam, max(0, gv - r) : gv + r + 1, max(0, gu - r) : gu + r + 1] = (30, 60, 220)
            u, v = self._pixel(self.pos[a], a), self._pixel(self.pos[b], b)
            frames[cam, max(0, v - r) : v + r + 1, max(0, u - r) : u + r + 1] = (255, 255, 255)
        return frames
