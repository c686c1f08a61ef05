"""A MuJoCo-free image task with the same contract, for fast tests.

A point moves in the unit square ``[-1, 1]^2`` (action dims 0-1 move it by
``0.25 * a``); the goal is a disc. Camera 0 is a top-down view of the square
(point white, goal green); camera 1 is a point-centred view (like a wrist
camera), in which the goal shows up as it gets near.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from latentnn.envs.base import PixelTaskEnv

STEP_SCALE = 0.25
GOAL_RADIUS = 0.2


class FakeImageEnv(PixelTaskEnv):
    camera_names = ("top", "local")
    task = "fake"
    used_action_dims = 2
    restores_state = True

    def __init__(
        self,
        image_size: int = 32,
        max_steps: int = 20,
        r_done: float = 100.0,
        r_live: float = -1.0,
        seed: int | None = None,
        goal: tuple[float, float] = (0.6, 0.6),
        start_noise: float = 0.15,
    ) -> None:
        super().__init__(image_size, max_steps, r_done, r_live, seed)
        self.goal = np.asarray(goal, dtype=np.float64)
        self.start_noise = float(start_noise)
        self.pos = np.zeros(2)

    def _reset_sim(self, rng: np.random.Generator, options: dict[str, Any]) -> None:
        if "state" in options:  # a recorded _sim_state: pos, goal
            self.pos = np.asarray(options["state"], dtype=np.float64)[:2].copy()
        elif "pos" in options:
            self.pos = np.asarray(options["pos"], dtype=np.float64).copy()
        else:
            self.pos = np.array([-0.6, -0.6]) + rng.uniform(-1, 1, 2) * self.start_noise

    def _apply_action(self, action: np.ndarray) -> None:
        self.pos = np.clip(self.pos + STEP_SCALE * action[:2].astype(np.float64), -1.0, 1.0)

    def _is_success(self) -> bool:
        return bool(np.linalg.norm(self.pos - self.goal) <= GOAL_RADIUS)

    def _ground_truth(self) -> dict[str, np.ndarray]:
        return {"pos": self.pos.copy(), "goal": self.goal.copy()}

    def _pixel(self, xy: np.ndarray, centre: np.ndarray, half_width: float, s: int) -> np.ndarray:
        """Map world ``xy`` to (row, col) in an ``s``-pixel image; row 0 is the top."""
        col = (xy[0] - centre[0] + half_width) / (2 * half_width) * (s - 1)
        row = (centre[1] + half_width - xy[1]) / (2 * half_width) * (s - 1)
        return np.array([row, col])

    def _draw(self, centre: np.ndarray, half_width: float, s: int) -> np.ndarray:
        img = np.full((s, s, 3), 40, dtype=np.uint8)
        rows, cols = np.mgrid[0:s, 0:s]
        g = self._pixel(self.goal, centre, half_width, s)
        r_goal = GOAL_RADIUS / (2 * half_width) * s
        img[(rows - g[0]) ** 2 + (cols - g[1]) ** 2 <= r_goal**2] = (40, 200, 40)
        p = self._pixel(self.pos, centre, half_width, s)
        r_pt = max(1.5, 0.06 / (2 * half_width) * s)
        img[(rows - p[0]) ** 2 + (cols - p[1]) ** 2 <= r_pt**2] = (255, 255, 255)
        return img

    def _render_cameras(self) -> list[np.ndarray]:
        return self._render_cameras_at(self.image_size)

    def _render_cameras_at(self, size: int) -> list[np.ndarray]:
        return [self._draw(np.zeros(2), 1.1, size), self._draw(self.pos, 0.5, size)]
