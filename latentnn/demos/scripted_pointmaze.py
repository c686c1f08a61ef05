"""Scripted U-maze policy: follow the corridor's corner waypoints to the goal.

Reads only ``info["gt"]`` (ball position/velocity, goal, in world coordinates).
The ball is force-driven, so the policy tracks a desired velocity toward the
current waypoint (fast far away, slowing near the corners so it does not slam
into the walls) with a proportional velocity controller.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from latentnn.envs.pointmaze import cell_to_xy

#: cells the corridor bends through, start end to goal end (row, col)
CORNER_CELLS = ((3, 3), (1, 3))
#: a waypoint counts as reached within this distance (cells)
SWITCH_RADIUS = 0.35
MAX_SPEED = 4.0
#: distance over which the desired speed ramps down toward a waypoint
SLOW_RADIUS = 0.6
#: action per unit of velocity error (force gear 100, mass ~4.2: ~0.24 s^-1 per unit)
VEL_GAIN = 0.5
ACTION_NOISE = 0.1


class PointMazePolicy:
    """Waypoint follower for ``PointMazeEnv`` (start (3, 1) -> goal (1, 1))."""

    def __init__(self, env: Any, rng: np.random.Generator) -> None:
        self.rng = rng
        self._corners = [cell_to_xy(*c) for c in CORNER_CELLS]
        self._k = 0

    def reset(self, info: dict[str, Any]) -> None:
        self._k = 0
        self._skip_reached(info["gt"]["pos"])

    def _skip_reached(self, pos: np.ndarray) -> None:
        while self._k < len(self._corners) and (
            np.linalg.norm(self._corners[self._k] - pos) < SWITCH_RADIUS
        ):
            self._k += 1

    def __call__(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        gt = info["gt"]
        pos, vel = gt["pos"], gt["vel"]
        self._skip_reached(pos)
        target = self._corners[self._k] if self._k < len(self._corners) else gt["goal"]
        delta = target - pos
        dist = float(np.linalg.norm(delta))
        speed = MAX_SPEED * min(1.0, dist / SLOW_RADIUS)
        desired = delta / max(dist, 1e-8) * speed
        action = np.zeros(7, dtype=np.float32)
        action[:2] = np.clip(
            VEL_GAIN * (desired - vel) + self.rng.normal(0.0, ACTION_NOISE, 2), -1.0, 1.0
        )
        return action
