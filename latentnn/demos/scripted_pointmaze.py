"""Scripted PointMaze policy: follow the BFS shortest path of cells to the goal.

Works for every PointMaze task (U-maze, medium, large). At reset it plans a
shortest path of cells (BFS over free cells, 4-connected, going straight where
a choice exists; :func:`latentnn.envs.pointmaze.shortest_path`) from the ball's
cell to the goal cell, and steers through the centres of the cells where that
path turns, then to the goal. If the ball ever ends up in a cell off the plan
(e.g. after cutting a corner of an open area), it replans from that cell. In
the U-maze the turns are the corridor's two corners (3, 3) and (1, 3), so the
policy there is the original corner-waypoint follower.

Reads only ``info["gt"]`` (ball position/velocity, goal, in world coordinates)
plus the env's static map. The ball is force-driven, so the policy tracks a
desired velocity toward the current waypoint (fast far away, slowing near the
waypoints so it does not slam into the walls) with a proportional velocity
controller.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from latentnn.envs.pointmaze import (
    GOAL_CELL,
    U_MAZE,
    bfs_distances,
    cell_to_xy,
    shortest_path,
    turn_cells,
    xy_to_cell,
)

#: a waypoint counts as reached within this distance (cells)
SWITCH_RADIUS = 0.35
MAX_SPEED = 4.0
#: distance over which the desired speed ramps down toward a waypoint
SLOW_RADIUS = 0.6
#: action per unit of velocity error (force gear 100, mass ~4.2: ~0.24 s^-1 per unit)
VEL_GAIN = 0.5
ACTION_NOISE = 0.1


class PointMazePolicy:
    """Shortest-path waypoint follower for ``PointMazeEnv`` and its larger mazes."""

    def __init__(self, env: Any, rng: np.random.Generator) -> None:
        self.rng = rng
        base = getattr(env, "unwrapped", env)
        self.maze = getattr(base, "maze_map", U_MAZE)
        self.goal_cell = tuple(getattr(base, "goal_cell", GOAL_CELL))
        # cells from which the goal is reachable (every free cell of these maps)
        self._reachable = set(bfs_distances(self.goal_cell, self.maze))
        self._path_cells: set[tuple[int, int]] = set()
        self._waypoints: list[np.ndarray] = []
        self._k = 0

    def reset(self, info: dict[str, Any]) -> None:
        pos = info["gt"]["pos"]
        self._plan(xy_to_cell(pos, self.maze))
        self._skip_reached(pos)

    def _plan(self, cell: tuple[int, int]) -> None:
        path = shortest_path(cell, self.goal_cell, self.maze)
        self._path_cells = set(path)
        self._waypoints = [cell_to_xy(*c, maze=self.maze) for c in turn_cells(path)]
        self._k = 0

    def _skip_reached(self, pos: np.ndarray) -> None:
        while self._k < len(self._waypoints) and (
            np.linalg.norm(self._waypoints[self._k] - pos) < SWITCH_RADIUS
        ):
            self._k += 1

    def __call__(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        gt = info["gt"]
        pos, vel = gt["pos"], gt["vel"]
        cell = xy_to_cell(pos, self.maze)
        if cell not in self._path_cells and cell in self._reachable:
            self._plan(cell)
        self._skip_reached(pos)
        target = self._waypoints[self._k] if self._k < len(self._waypoints) else gt["goal"]
        delta = target - pos
        dist = float(np.linalg.norm(delta))
        speed = MAX_SPEED * min(1.0, dist / SLOW_RADIUS)
        desired = delta / max(dist, 1e-8) * speed
        action = np.zeros(7, dtype=np.float32)
        action[:2] = np.clip(
            VEL_GAIN * (desired - vel) + self.rng.normal(0.0, ACTION_NOISE, 2), -1.0, 1.0
        )
        return action
