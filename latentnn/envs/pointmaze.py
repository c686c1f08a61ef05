"""PointMaze U-maze as a two-camera pixel task (DESIGN.md "PointMaze check").

Physics is gymnasium-robotics' ``PointMaze_UMaze-v3`` point mass (its
``PointMazeEnv`` builds the MuJoCo model; we step its inner ``PointEnv``).
Rendering is our own MuJoCo offscreen ``Renderer`` with two orthographic
top-down free cameras:

* camera 0 ``top``: the whole 5 x 5 maze (walls brown, ball green, goal red);
* camera 1 ``follow``: a closer view centred on the ball (like a wrist camera).

Image orientation (both cameras): world +x points right (increasing column),
world +y points up (decreasing row). ``world_to_pixel`` gives the exact
mapping for camera 0.

Coordinates. gymnasium-robotics centres the maze at the origin with unit cells:
cell (row i, col j) has centre ``x = j - 2, y = 2 - i`` (``Maze.cell_rowcol_to_xy``).
D4RL ``maze2d`` positions are the ball's qpos in a model whose ball body sits at
(1.2, 1.2) and whose wall for cell (i, j) sits at (i + 1, j + 1); so a D4RL
position ``(p, q)`` lies at row ``p + 0.2``, column ``q + 0.2`` (cell centres at
integers). Hence ``x = q - 1.8, y = 1.8 - p`` (a rotation, so distances are
preserved). The paper's a = (0.8, 0.8) and c = (2.8, 0.8) are the centres of
the two end cells of the U, (1, 1) and (3, 1); b = (0.8, 1.3) is half a cell
from a towards the bend.

Task: start at the bottom-left end of the U (cell (3, 1), i.e. D4RL c), goal at
the top-left end (cell (1, 1), D4RL a, where D4RL's U-maze has its ``G``). The
two are 2 cells apart in a straight line but 6 cells apart along the corridor,
so a policy must go round the bend.

Long-horizon variants (same physics, rendering, reward and termination; only
the map, start/goal cells, top-camera extent and episode length differ):

* ``pointmaze_medium`` (:class:`PointMazeMediumEnv`): gymnasium-robotics'
  ``MEDIUM_MAZE`` (8 x 8);
* ``pointmaze_large`` (:class:`PointMazeLargeEnv`): ``LARGE_MAZE`` (9 rows x 12
  columns).

Their start and goal are the two free cells farthest apart along the maze: the
pair with the largest BFS shortest-path distance over free cells (4-connected),
ties broken by the larger straight-line distance (:func:`farthest_cells`; the
tests check the class constants against it). The start is the left cell of
the pair. Medium: start (1, 1) (top left), goal (6, 5) (bottom right), 11 cells
apart; large: start (7, 1) (bottom left), goal (3, 10) (right), 19 cells apart.
Gymnasium-robotics centres every map at the origin with unit cells, so for a
map of ``R`` rows and ``C`` columns cell (i, j) has centre
``x = j + 0.5 - C / 2, y = R / 2 - i - 0.5``. Camera 0 covers the larger side
of the map plus the U-maze's margin ratio (5.2 / 5), so images stay square and
the whole maze is visible (the shorter side gets extra floor). The D4RL
mapping (``d4rl_to_xy``, ``place``) is for the U-maze only.
"""

from __future__ import annotations

import atexit
import contextlib
import io
import os
import weakref
from collections import deque
from functools import lru_cache
from typing import Any

import numpy as np

from latentnn.envs.base import PixelTaskEnv
from latentnn.errors import LatentnnError

# Render headless by default; a user's own MUJOCO_GL (osmesa, glfw) wins.
os.environ.setdefault("MUJOCO_GL", "egl")

try:
    import mujoco

    # gymnasium_robotics prints an unrelated Adroit notice on import; keep stderr clean.
    with contextlib.redirect_stderr(io.StringIO()):
        from gymnasium_robotics.envs.maze.maps import LARGE_MAZE, MEDIUM_MAZE, U_MAZE
        from gymnasium_robotics.envs.maze.point_maze import PointMazeEnv as _GRPointMazeEnv
except ImportError as exc:  # pragma: no cover - depends on the install
    raise LatentnnError(
        f"the pointmaze task needs mujoco and gymnasium-robotics ({exc}): "
        "pip install 'latentnn[sim]' (or: pip install mujoco gymnasium-robotics)"
    ) from exc

#: D4RL maze2d -> world offset: world = (q - D4RL_OFFSET, D4RL_OFFSET - p)
D4RL_OFFSET = 1.8
#: the paper's states (Table "point_maze"), in D4RL maze2d coordinates
PAPER_STATES: dict[str, tuple[float, float]] = {
    "a": (0.8, 0.8),
    "b": (0.8, 1.3),
    "c": (2.8, 0.8),
}
START_CELL = (3, 1)
GOAL_CELL = (1, 1)
#: success radius in world units (cells); same as gymnasium-robotics' 0.45
GOAL_RADIUS = 0.45
#: collision radius of the point mass (``particle_geom`` in point.xml)
BALL_RADIUS = 0.1
#: physics steps (0.01 s each) per env step: 0.05 s, so the ball (speed capped
#: at 5 by gymnasium-robotics) moves at most 0.25 cells per step; the scripted
#: policy then needs ~35 steps round the U, well inside the 100-step limit
FRAME_SKIP = 5
#: width of the views in world units: the 5-cell maze plus a thin margin, and
#: two cells around the ball
TOP_EXTENT = 5.2
FOLLOW_EXTENT = 2.0
#: camera-0 extent per cell of the maze's larger side (the U-maze's margin ratio)
TOP_MARGIN_RATIO = TOP_EXTENT / len(U_MAZE)
#: maps by name, for the helpers' ``maze`` argument
MAZES: dict[str, list[list[int]]] = {"umaze": U_MAZE, "medium": MEDIUM_MAZE, "large": LARGE_MAZE}
#: long-horizon tasks: start/goal = the farthest free-cell pair (module docstring)
MEDIUM_START_CELL, MEDIUM_GOAL_CELL = (1, 1), (6, 5)
LARGE_START_CELL, LARGE_GOAL_CELL = (7, 1), (3, 10)
#: episode limits = ceil(1.2 x the scripted policy's median length), measured
#: with benchmarks/scripted_success.py over env seeds 0-49 (policy noise seeds
#: 1000-1049; benchmarks/results/scripted_success_mazes.md):
#: medium: median 60 steps (min 57, max 61), success 50/50 (1.00)
MEDIUM_MAX_STEPS = 72
#: large: median 101 steps (min 98, max 103), success 50/50 (1.00)
LARGE_MAX_STEPS = 122
#: 4-connected moves (row, col) in BFS order
_MOVES = ((1, 0), (-1, 0), (0, 1), (0, -1))
#: height of the floor plane in point.xml
GROUND_Z = -0.1


# Renderers left to the garbage collector at interpreter exit try to free their
# EGL context after mujoco.egl has terminated the display, and print tracebacks.
# The hook is registered after the first renderer exists, so that (atexit being
# last-in first-out) it runs before mujoco.egl's own exit handler.
_LIVE_ENVS: weakref.WeakSet = weakref.WeakSet()
_EXIT_HOOK_REGISTERED = False


def _close_live_envs() -> None:
    for env in list(_LIVE_ENVS):
        env.close()


def d4rl_to_xy(d4rl_xy) -> np.ndarray:
    """D4RL maze2d ``(p, q)`` -> gymnasium-robotics world ``(x, y)``; float64 [..., 2]."""
    d = np.asarray(d4rl_xy, dtype=np.float64)
    return np.stack([d[..., 1] - D4RL_OFFSET, D4RL_OFFSET - d[..., 0]], axis=-1)


def xy_to_d4rl(xy) -> np.ndarray:
    """Inverse of :func:`d4rl_to_xy`; float64 [..., 2]."""
    w = np.asarray(xy, dtype=np.float64)
    return np.stack([D4RL_OFFSET - w[..., 1], w[..., 0] + D4RL_OFFSET], axis=-1)


def get_maze(maze=None) -> list[list[int]]:
    """The map for ``maze``: None (the U-maze), a name in :data:`MAZES`, or a map itself."""
    if maze is None:
        return U_MAZE
    if isinstance(maze, str):
        if maze not in MAZES:
            raise LatentnnError(f"unknown maze {maze!r}: choose one of {', '.join(MAZES)}")
        return MAZES[maze]
    return maze


def maze_top_extent(maze=None) -> float:
    """Camera-0 view width (world units) that shows the whole maze: larger side + margin."""
    m = get_maze(maze)
    if m is U_MAZE:
        return TOP_EXTENT
    return max(len(m), len(m[0])) * TOP_MARGIN_RATIO


def cell_to_xy(row: int, col: int, maze=None) -> np.ndarray:
    """Centre of maze cell (row, col) in world coordinates (gymnasium-robotics)."""
    m = get_maze(maze)
    rows, cols = len(m), len(m[0])
    return np.array([col + 0.5 - cols / 2, rows / 2 - row - 0.5], dtype=np.float64)


def xy_to_cell(xy, maze=None) -> tuple[int, int]:
    """The (row, col) of the cell containing world point ``xy``."""
    m = get_maze(maze)
    rows, cols = len(m), len(m[0])
    return int(np.floor(rows / 2 - xy[1])), int(np.floor(xy[0] + cols / 2))


def is_free(xy, radius: float = BALL_RADIUS, maze=None) -> bool:
    """True if a ball of ``radius`` at world ``xy`` overlaps no wall and is inside the maze."""
    m = get_maze(maze)
    xy = np.asarray(xy, dtype=np.float64)
    half = np.array([len(m[0]) / 2, len(m) / 2])
    if np.any(np.abs(xy) >= half):  # outside the outer wall ring
        return False
    for i, row in enumerate(m):
        for j, cell in enumerate(row):
            if cell != 1:
                continue
            c = cell_to_xy(i, j, m)
            # distance from the point to the axis-aligned unit box of this wall
            gap = np.maximum(np.abs(xy - c) - 0.5, 0.0)
            if np.hypot(*gap) < radius:
                return False
    return True


def _grid(maze) -> tuple[tuple[int, ...], ...]:
    return tuple(tuple(int(c == 1) for c in row) for row in get_maze(maze))


def free_cells(maze=None) -> list[tuple[int, int]]:
    """All non-wall cells (row, col), row-major."""
    g = _grid(maze)
    return [(i, j) for i, row in enumerate(g) for j, wall in enumerate(row) if not wall]


def ball_pixel(rgb: np.ndarray) -> np.ndarray:
    """float [..., 2] (row, col) centroid of the green ball in uint8 images [..., 3, H, W]:
    the pixels whose green clearly dominates (the ball is the only green thing in either
    camera); NaN where none is found."""
    img = np.asarray(rgb).astype(np.int16)
    r, g, b = img[..., 0, :, :], img[..., 1, :, :], img[..., 2, :, :]
    mask = (g > 80) & (g > r + 40) & (g > b + 40)
    count = mask.sum((-2, -1))
    rows, cols = np.indices(mask.shape[-2:])
    with np.errstate(invalid="ignore", divide="ignore"):
        row = (mask * rows).sum((-2, -1)) / count
        col = (mask * cols).sum((-2, -1)) / count
    return np.stack([row, col], axis=-1)


@lru_cache(maxsize=64)
def _bfs(grid: tuple[tuple[int, ...], ...], source: tuple[int, int]) -> dict:
    dist = {source: 0}
    queue = deque([source])
    while queue:
        r, c = queue.popleft()
        for dr, dc in _MOVES:
            n = (r + dr, c + dc)
            if 0 <= n[0] < len(grid) and 0 <= n[1] < len(grid[0]) and not grid[n[0]][n[1]]:
                if n not in dist:
                    dist[n] = dist[(r, c)] + 1
                    queue.append(n)
    return dist


def bfs_distances(source, maze=None) -> dict[tuple[int, int], int]:
    """Shortest-path length (in cells, 4-connected) from ``source`` to every reachable free cell."""
    g = _grid(maze)
    source = (int(source[0]), int(source[1]))
    if not (0 <= source[0] < len(g) and 0 <= source[1] < len(g[0])) or g[source[0]][source[1]]:
        raise LatentnnError(f"cell {source} is not a free cell of the maze")
    return dict(_bfs(g, source))


def shortest_path(start, goal, maze=None) -> list[tuple[int, int]]:
    """A shortest path of cells from ``start`` to ``goal`` (both included).

    Among the shortest paths it takes one with the fewest turns (ties: keep
    going straight, then the order down, up, right, left), so corridors and open
    areas give few waypoints.
    """
    g = _grid(maze)
    goal = (int(goal[0]), int(goal[1]))
    dist = _bfs(g, goal) if not g[goal[0]][goal[1]] else {}
    start = (int(start[0]), int(start[1]))
    if goal not in dist or start not in dist:
        raise LatentnnError(f"no path from cell {start} to cell {goal} in the maze")

    def moves(cell):  # moves one cell closer to the goal
        return [m for m in _MOVES if dist.get((cell[0] + m[0], cell[1] + m[1])) == dist[cell] - 1]

    turns: dict = {}  # (cell, incoming move) -> fewest turns from there to the goal

    def cost(cell, move, incoming) -> int:
        nxt = (cell[0] + move[0], cell[1] + move[1])
        return int(incoming is not None and move != incoming) + fewest(nxt, move)

    def fewest(cell, incoming) -> int:
        if cell == goal:
            return 0
        if (cell, incoming) not in turns:
            turns[(cell, incoming)] = min(cost(cell, m, incoming) for m in moves(cell))
        return turns[(cell, incoming)]

    path, cell, move = [start], start, None
    while cell != goal:
        move = min(moves(cell), key=lambda m, c=cell, i=move: (cost(c, m, i), m != i))
        cell = (cell[0] + move[0], cell[1] + move[1])
        path.append(cell)
    return path


def turn_cells(path) -> list[tuple[int, int]]:
    """The cells of ``path`` (not its ends) where its direction changes."""
    return [
        tuple(path[k])
        for k in range(1, len(path) - 1)
        if (path[k][0] - path[k - 1][0], path[k][1] - path[k - 1][1])
        != (path[k + 1][0] - path[k][0], path[k + 1][1] - path[k][1])
    ]


def farthest_cells(maze=None) -> tuple[tuple[int, int], tuple[int, int]]:
    """The free-cell pair with the largest BFS distance (ties: larger straight-line
    distance, then the first found); the cell with the smaller column first."""
    g = _grid(maze)
    best, pair = (-1, -1.0), None
    for a in free_cells(g):
        for b, d in _bfs(g, a).items():
            key = (d, float(np.hypot(a[0] - b[0], a[1] - b[1])))
            if a < b and key > best:
                best, pair = key, (a, b)
    a, b = pair
    return (a, b) if (a[1], a[0]) <= (b[1], b[0]) else (b, a)


class PointMazeEnv(PixelTaskEnv):
    """Sparse-reward U-maze navigation from two top-down cameras.

    Subclasses change the maze through the class attributes below
    (:class:`PointMazeMediumEnv`, :class:`PointMazeLargeEnv`).

    Action: float32 [7] in [-1, 1]; dims 0-1 are the point mass's x/y force
    (the underlying env's [-1, 1] action, gear 100), dims 2-6 are ignored.
    ``info["gt"]``: ``pos`` [2], ``vel`` [2], ``goal`` [2] in world coordinates.
    Reset options: ``{"d4rl_pos": (p, q)}`` or ``{"pos": (x, y)}`` start exactly
    there at rest (no noise); otherwise the start is the start cell centre plus
    uniform noise of ``start_noise`` per axis.
    """

    camera_names = ("top", "follow")
    task = "pointmaze"
    used_action_dims = 2
    restores_state = True
    #: the maze for error messages
    maze_name = "U-maze"
    #: gymnasium-robotics map (1 = wall), start and goal cells (row, col)
    maze_map: list[list[int]] = U_MAZE
    start_cell: tuple[int, int] = START_CELL
    goal_cell: tuple[int, int] = GOAL_CELL
    #: camera-0 view width in world units
    top_extent: float = TOP_EXTENT
    #: episode limit when ``max_steps`` is not given (``TASKS`` has the same)
    default_max_steps: int = 100

    def __init__(
        self,
        image_size: int = 64,
        max_steps: int | None = None,
        r_done: float = 100.0,
        r_live: float = -1.0,
        seed: int | None = None,
        start_noise: float = 0.1,
        frame_skip: int = FRAME_SKIP,
    ) -> None:
        if max_steps is None:
            max_steps = self.default_max_steps
        super().__init__(image_size, max_steps, r_done, r_live, seed)
        self.start_noise = float(start_noise)
        self.frame_skip = int(frame_skip)
        self.goal = cell_to_xy(*self.goal_cell, maze=self.maze_map)
        self._sim = _GRPointMazeEnv(maze_map=self.maze_map, continuing_task=False)
        # the model is loaded; the generated XML in /tmp is no longer needed
        with contextlib.suppress(OSError):
            os.remove(self._sim.tmp_xml_file_path)
        self._point = self._sim.point_env
        self.model = self._point.model
        self.data = self._point.data
        # goal marker: an opaque red disc on the floor (a sphere centred at ground
        # level), drawn under the ball so the ball stays visible on the goal
        target = self._sim.target_site_id
        self.model.site_pos[target] = (*self.goal, GROUND_Z)
        self.model.site_rgba[target] = (0.85, 0.1, 0.1, 1.0)
        # MuJoCo takes a free camera's projection from the model: orthographic,
        # with fovy read as the view height in world units (set per camera)
        self.model.vis.global_.orthographic = 1
        try:
            self._renderer = mujoco.Renderer(self.model, self.image_size, self.image_size)
        except Exception as exc:  # mujoco raises a bare Exception / FatalError on GL failure
            # the backend is fixed when mujoco is first imported, maybe before us
            backend = getattr(mujoco.gl_context, "_MUJOCO_GL", "") or "glfw (default)"
            raise LatentnnError(
                f"could not create a MuJoCo offscreen renderer with the {backend} backend "
                f"({str(exc).splitlines()[0] if str(exc) else type(exc).__name__}): install "
                "EGL (apt-get install libegl1 libgl1) or OSMesa and set MUJOCO_GL=egl or "
                "osmesa before anything imports mujoco"
            ) from exc
        _LIVE_ENVS.add(self)
        global _EXIT_HOOK_REGISTERED
        if not _EXIT_HOOK_REGISTERED:
            atexit.register(_close_live_envs)
            _EXIT_HOOK_REGISTERED = True
        self._cameras = [self._make_camera(), self._make_camera()]
        self._set_ball(cell_to_xy(*self.start_cell, maze=self.maze_map))

    # ---- placement --------------------------------------------------------
    @staticmethod
    def _make_camera() -> mujoco.MjvCamera:
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        # looking straight down; azimuth 90 puts world +y at the image top
        cam.elevation = -90.0
        cam.azimuth = 90.0
        cam.distance = 5.0  # above the 0.4-high walls; scale comes from the extent
        return cam

    def _set_ball(self, xy) -> None:
        xy = np.asarray(xy, dtype=np.float64).reshape(2)
        if not is_free(xy, maze=self.maze_map):
            d4rl = (
                f" / {tuple(np.round(xy_to_d4rl(xy), 3))} (D4RL)" if self.maze_map is U_MAZE else ""
            )
            raise LatentnnError(
                f"position {tuple(np.round(xy, 3))} (world){d4rl} is inside or touching a "
                f"wall of the {self.maze_name}: pick a free cell"
            )
        self._point.set_state(xy, np.zeros(2))

    def place(self, d4rl_xy) -> np.ndarray:
        """Put the ball at rest at D4RL maze2d ``(p, q)``; return uint8 [6, H, W].

        Does not change the step counter (for distance analyses, not rollouts).
        """
        self._set_ball(self._d4rl_to_xy(d4rl_xy))
        return self._observe()

    def _d4rl_to_xy(self, d4rl_xy) -> np.ndarray:
        if self.maze_map is not U_MAZE:
            raise LatentnnError(
                f"D4RL maze2d coordinates are defined for the U-maze only, not the "
                f"{self.maze_name}: give a world position (reset option 'pos')"
            )
        return d4rl_to_xy(d4rl_xy)

    def world_to_pixel(self, xy) -> np.ndarray:
        """Camera-0 (row, col) pixel coordinates (float) of world ``xy``."""
        s = self.image_size
        xy = np.asarray(xy, dtype=np.float64)
        col = (xy[..., 0] / self.top_extent + 0.5) * s - 0.5
        row = (0.5 - xy[..., 1] / self.top_extent) * s - 0.5
        return np.stack([row, col], axis=-1)

    def pixel_to_world(self, rowcol) -> np.ndarray:
        """World ``xy`` of camera-0 (row, col) pixel coordinates: ``world_to_pixel``'s inverse."""
        s, e = self.image_size, self.top_extent
        rowcol = np.asarray(rowcol, dtype=np.float64)
        x = ((rowcol[..., 1] + 0.5) / s - 0.5) * e
        y = (0.5 - (rowcol[..., 0] + 0.5) / s) * e
        return np.stack([x, y], axis=-1)

    # ---- PixelTaskEnv hooks -------------------------------------------------
    def _reset_sim(self, rng: np.random.Generator, options: dict[str, Any]) -> None:
        self._point.data.time = 0.0
        if "state" in options:
            # a recorded _sim_state (pos, vel, goal); no wall check: the sim recorded it
            state = np.asarray(options["state"], dtype=np.float64)
            self._point.set_state(state[:2], state[2:4])
            return
        if "d4rl_pos" in options:
            xy = self._d4rl_to_xy(options["d4rl_pos"])
        elif "pos" in options:
            xy = np.asarray(options["pos"], dtype=np.float64)
        else:
            xy = cell_to_xy(*self.start_cell, maze=self.maze_map) + (
                rng.uniform(-1, 1, 2) * self.start_noise
            )
        self._set_ball(xy)

    def _apply_action(self, action: np.ndarray) -> None:
        ctrl = action[:2].astype(np.float64)
        # step the inner env one physics step at a time: it clips the ball's
        # speed before every step, as gymnasium-robotics does
        for _ in range(self.frame_skip):
            self._point.step(ctrl)

    def _is_success(self) -> bool:
        return bool(np.linalg.norm(self.data.qpos[:2] - self.goal) <= GOAL_RADIUS)

    def _ground_truth(self) -> dict[str, np.ndarray]:
        return {
            "pos": self.data.qpos[:2].copy(),
            "vel": self.data.qvel[:2].copy(),
            "goal": self.goal.copy(),
        }

    def _render_cameras(self) -> list[np.ndarray]:
        return self._render_with(self._renderer)

    def _render_cameras_at(self, size: int) -> list[np.ndarray]:
        """Video frames from a second renderer of ``size`` pixels (made on first use)."""
        size = min(size, self.model.vis.global_.offwidth, self.model.vis.global_.offheight)
        video = getattr(self, "_video_renderer", None)
        if video is None or video.width != size:
            if video is not None:
                video.close()
            video = self._video_renderer = mujoco.Renderer(self.model, size, size)
        return self._render_with(video)

    def _render_with(self, renderer) -> list[np.ndarray]:
        frames = []
        ball = np.array([*self.data.qpos[:2], 0.0])
        for cam, lookat, extent in (
            (self._cameras[0], np.zeros(3), self.top_extent),
            (self._cameras[1], ball, FOLLOW_EXTENT),
        ):
            cam.lookat[:] = lookat
            # for an orthographic free camera, fovy is the view height in metres
            self.model.vis.global_.fovy = extent
            renderer.update_scene(self.data, camera=cam)
            frames.append(renderer.render())
        return frames

    def close(self) -> None:
        for name in ("_renderer", "_video_renderer"):
            renderer = getattr(self, name, None)
            if renderer is not None:
                renderer.close()
            setattr(self, name, None)
        sim = getattr(self, "_sim", None)
        if sim is not None:
            sim.close()
            self._sim = None
        super().close()


class PointMazeMediumEnv(PointMazeEnv):
    """gymnasium-robotics' 8 x 8 ``MEDIUM_MAZE``, start (1, 1) -> goal (6, 5), 11 cells."""

    task = "pointmaze_medium"
    maze_name = "medium maze"
    maze_map = MEDIUM_MAZE
    start_cell = MEDIUM_START_CELL
    goal_cell = MEDIUM_GOAL_CELL
    top_extent = maze_top_extent(MEDIUM_MAZE)
    default_max_steps = MEDIUM_MAX_STEPS


class PointMazeLargeEnv(PointMazeEnv):
    """gymnasium-robotics' 9 x 12 ``LARGE_MAZE``, start (7, 1) -> goal (3, 10), 19 cells."""

    task = "pointmaze_large"
    maze_name = "large maze"
    maze_map = LARGE_MAZE
    start_cell = LARGE_START_CELL
    goal_cell = LARGE_GOAL_CELL
    top_extent = maze_top_extent(LARGE_MAZE)
    default_max_steps = LARGE_MAX_STEPS
