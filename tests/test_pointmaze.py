"""PointMaze pixel task: coordinates, rendering, reward semantics, scripted demos."""

from __future__ import annotations

import os

import numpy as np
import pytest

from latentnn.errors import LatentnnError

# mujoco fixes its GL backend on first import: headless EGL unless the user chose
os.environ.setdefault("MUJOCO_GL", "egl")
pytest.importorskip("mujoco", reason="pointmaze needs mujoco (pip install 'latentnn[sim]')")
pytest.importorskip(
    "gymnasium_robotics", reason="pointmaze needs gymnasium-robotics (pip install 'latentnn[sim]')"
)

from latentnn.demos.collect import rollout  # noqa: E402
from latentnn.demos.scripted import make_scripted_policy  # noqa: E402
from latentnn.envs import make_env  # noqa: E402
from latentnn.envs import pointmaze as pm  # noqa: E402

SIZE = 64


def _make(**kwargs):
    try:
        return make_env("pointmaze", image_size=SIZE, **kwargs)
    except LatentnnError as exc:  # no offscreen GL in this environment
        pytest.skip(f"pointmaze cannot render here: {exc}")


@pytest.fixture(scope="module")
def env():
    e = _make(seed=0)
    yield e
    e.close()


def _ball_centroid(rgb: np.ndarray) -> np.ndarray:
    """(row, col) centroid of the green ball in a uint8 [3, H, W] image."""
    rowcol = pm.ball_pixel(rgb)
    assert np.isfinite(rowcol).all(), "ball not visible"
    return rowcol


def test_observation_contract(env):
    obs, info = env.reset(seed=1)
    assert obs.shape == (6, SIZE, SIZE) and obs.dtype == np.uint8
    assert env.observation_space.contains(obs)
    assert env.camera_names == ("top", "follow")
    assert set(info["gt"]) == {"pos", "vel", "goal"}
    assert all(v.shape == (2,) for v in info["gt"].values())
    assert info["state"].shape == (6,) and info["state"].dtype == np.float64
    # start: bottom-left end of the U with small noise; goal: top-left end
    np.testing.assert_allclose(info["gt"]["goal"], [-1.0, 1.0])
    assert np.all(np.abs(info["gt"]["pos"] - [-1.0, -1.0]) <= 0.1)
    assert not info["success"]
    # the two cameras differ (follow view is zoomed in)
    assert not np.array_equal(obs[:3], obs[3:])


def test_video_frames_render_larger_without_touching_the_observations(env):
    obs, _ = env.reset(seed=2)
    frame = env.render(256)
    assert frame.shape == (256, 512, 3)
    assert env.render().shape == (SIZE, 2 * SIZE, 3)
    again, _ = env.reset(seed=2)
    assert np.array_equal(again, obs)


def test_reset_is_deterministic_per_seed(env):
    o1, i1 = env.reset(seed=7)
    o2, i2 = env.reset(seed=7)
    o3, i3 = env.reset(seed=8)
    assert np.array_equal(o1, o2)
    np.testing.assert_array_equal(i1["gt"]["pos"], i2["gt"]["pos"])
    assert not np.array_equal(i1["gt"]["pos"], i3["gt"]["pos"])


def test_d4rl_mapping_and_paper_states():
    a, b, c = (pm.PAPER_STATES[k] for k in "abc")
    np.testing.assert_allclose(pm.d4rl_to_xy(a), [-1.0, 1.0])  # centre of cell (1, 1)
    np.testing.assert_allclose(pm.d4rl_to_xy(b), [-0.5, 1.0])
    np.testing.assert_allclose(pm.d4rl_to_xy(c), [-1.0, -1.0])  # centre of cell (3, 1)
    assert pm.xy_to_cell(pm.d4rl_to_xy(a)) == (1, 1)
    assert pm.xy_to_cell(pm.d4rl_to_xy(c)) == (3, 1)
    pts = np.array([a, b, c, (1.7, 2.9)])
    np.testing.assert_allclose(pm.xy_to_d4rl(pm.d4rl_to_xy(pts)), pts)
    # the mapping is rigid: the ground-truth ratio d(a,b)/d(a,c) = 0.25 survives
    w = pm.d4rl_to_xy(np.array([a, b, c]))
    ratio = np.linalg.norm(w[0] - w[1]) / np.linalg.norm(w[0] - w[2])
    assert ratio == pytest.approx(0.25)
    for p in (a, b, c):
        assert pm.is_free(pm.d4rl_to_xy(p)), p
    # between a and c lies the U's inner wall (cell (2, 1)); outer wall cells too
    assert not pm.is_free(pm.d4rl_to_xy((1.8, 0.8)))
    assert not pm.is_free(pm.cell_to_xy(0, 2))
    assert not pm.is_free(pm.cell_to_xy(1, 1) + [0.0, 0.45])  # ball would touch row-0 wall
    assert not pm.is_free((4.0, 0.0))  # outside the maze
    free = [(i, j) for i in range(5) for j in range(5) if pm.is_free(pm.cell_to_xy(i, j))]
    assert free == [(1, 1), (1, 2), (1, 3), (2, 3), (3, 1), (3, 2), (3, 3)]  # the U


def test_place_sets_state_and_ball_pixels(env):
    env.reset(seed=0)
    centroids = {}
    for name, d4rl in pm.PAPER_STATES.items():
        obs = env.place(d4rl)
        np.testing.assert_allclose(env.data.qpos[:2], pm.d4rl_to_xy(d4rl))
        np.testing.assert_array_equal(env.data.qvel[:2], [0.0, 0.0])
        top = _ball_centroid(obs[:3])
        # orthographic camera: the ball is drawn where world_to_pixel says
        np.testing.assert_allclose(top, env.world_to_pixel(pm.d4rl_to_xy(d4rl)), atol=1.0)
        xy = pm.d4rl_to_xy(d4rl)  # and back: pixel_to_world inverts it
        np.testing.assert_allclose(env.pixel_to_world(env.world_to_pixel(xy)), xy, atol=1e-12)
        # the follow camera keeps the ball in the middle of its view
        np.testing.assert_allclose(_ball_centroid(obs[3:]), [SIZE / 2 - 0.5] * 2, atol=1.0)
        centroids[name] = top
    # a -> b is +0.5 in world x: the ball moves right by 0.5 / 5.2 of the width
    d_ab = centroids["b"] - centroids["a"]
    assert d_ab[1] == pytest.approx(0.5 / pm.TOP_EXTENT * SIZE, abs=1.0) and abs(d_ab[0]) < 1
    # a -> c is -2 in world y: the ball moves down (larger row)
    d_ac = centroids["c"] - centroids["a"]
    assert d_ac[0] == pytest.approx(2.0 / pm.TOP_EXTENT * SIZE, abs=1.0) and abs(d_ac[1]) < 1
    with pytest.raises(LatentnnError, match="wall"):
        env.place((1.8, 0.8))


def test_reaching_goal_terminates_with_r_done(env):
    # start 0.65 right of the goal (outside the 0.45 radius) and push left
    obs, info = env.reset(options={"pos": (-0.35, 1.0)})
    np.testing.assert_allclose(info["gt"]["pos"], [-0.35, 1.0])
    assert not info["success"]
    push = np.zeros(7, dtype=np.float32)
    push[0] = -1.0
    rewards, terminated = [], False
    for _ in range(10):
        obs, r, terminated, truncated, info = env.step(push)
        rewards.append(r)
        assert not truncated
        if terminated:
            break
    assert terminated and info["success"]
    assert rewards[-1] == 100.0 and all(r == -1.0 for r in rewards[:-1])
    assert len(rewards) >= 2
    assert np.linalg.norm(info["gt"]["pos"] - info["gt"]["goal"]) <= pm.GOAL_RADIUS


def test_truncation_without_termination():
    env = _make(seed=0, max_steps=3)
    try:
        env.reset(seed=0)
        outs = [env.step(np.zeros(7, dtype=np.float32)) for _ in range(3)]
    finally:
        env.close()
    assert [o[1] for o in outs] == [-1.0, -1.0, -1.0]
    assert [o[2] for o in outs] == [False, False, False]
    assert [o[3] for o in outs] == [False, False, True]


def test_action_moves_ball_and_extra_dims_ignored(env):
    env.reset(options={"d4rl_pos": pm.PAPER_STATES["c"]})
    a = np.zeros(7, dtype=np.float32)
    a[0] = 1.0
    a[2:] = 0.7  # ignored dims
    _, _, _, _, info = env.step(a)
    x1 = info["gt"]["pos"]
    assert x1[0] > -1.0 + 0.02 and abs(x1[1] + 1.0) < 1e-9
    env.reset(options={"d4rl_pos": pm.PAPER_STATES["c"]})
    a[2:] = -0.7
    _, _, _, _, info = env.step(a)
    np.testing.assert_allclose(info["gt"]["pos"], x1)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_scripted_policy_reaches_goal(env, seed):
    policy = make_scripted_policy("pointmaze", env, np.random.default_rng(seed))
    ep = rollout(env, policy, seed)
    assert ep.success
    assert 20 <= ep.length <= 60
    assert ep.rewards[-1] == 100.0 and np.all(ep.rewards[:-1] == -1.0)
    ep.validate()


def test_missing_dependency_is_one_clear_error():
    import subprocess
    import sys

    code = (
        "import sys; sys.modules['gymnasium_robotics'] = None\n"
        "from latentnn.envs import make_env\n"
        "from latentnn.errors import LatentnnError\n"
        "try:\n    make_env('pointmaze')\n"
        "except LatentnnError as e:\n    print(e)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert "pip install 'latentnn[sim]'" in out.stdout
    assert len(out.stdout.strip().splitlines()) == 1


# ---- long-horizon mazes: pointmaze_medium, pointmaze_large ---------------------
MAZE_SIZE = 32
#: task -> (class, map, start cell, goal cell, BFS path length in cells)
MAZE_TASKS = {
    "pointmaze_medium": (pm.PointMazeMediumEnv, pm.MEDIUM_MAZE, (1, 1), (6, 5), 11),
    "pointmaze_large": (pm.PointMazeLargeEnv, pm.LARGE_MAZE, (7, 1), (3, 10), 19),
}


def _make_maze(task, **kwargs):
    try:
        return make_env(task, image_size=MAZE_SIZE, **kwargs)
    except LatentnnError as exc:  # no offscreen GL in this environment
        pytest.skip(f"{task} cannot render here: {exc}")


@pytest.fixture(scope="module", params=sorted(MAZE_TASKS))
def maze_env(request):
    e = _make_maze(request.param, seed=0)
    yield e
    e.close()


def test_maze_task_contract_start_and_goal(maze_env):
    cls, maze, start, goal, path_len = MAZE_TASKS[maze_env.task]
    assert type(maze_env) is cls and maze_env.maze_map is maze
    assert (maze_env.start_cell, maze_env.goal_cell) == (start, goal)
    obs, info = maze_env.reset(seed=3)
    assert obs.shape == (6, MAZE_SIZE, MAZE_SIZE) and obs.dtype == np.uint8
    assert maze_env.observation_space.contains(obs)
    assert not np.array_equal(obs[:3], obs[3:])
    assert not info["success"]
    # start/goal: free cells at the two ends of the maze's longest shortest path
    for cell in (start, goal):
        assert maze[cell[0]][cell[1]] == 0
        assert pm.is_free(pm.cell_to_xy(*cell, maze=maze), maze=maze)
    assert pm.bfs_distances(start, maze)[goal] == path_len >= 10
    assert pm.farthest_cells(maze) == (start, goal)
    diameter = max(max(pm.bfs_distances(c, maze).values()) for c in pm.free_cells(maze))
    assert diameter == path_len
    np.testing.assert_allclose(info["gt"]["goal"], pm.cell_to_xy(*goal, maze=maze))
    assert np.all(np.abs(info["gt"]["pos"] - pm.cell_to_xy(*start, maze=maze)) <= 0.1)
    # episode limit: the class default, the factory's default and the constant agree
    from latentnn.envs import TASKS, default_max_steps

    limit = {"pointmaze_medium": pm.MEDIUM_MAX_STEPS, "pointmaze_large": pm.LARGE_MAX_STEPS}
    assert maze_env.max_steps == default_max_steps(maze_env.task) == limit[maze_env.task]
    assert TASKS[maze_env.task][:2] == ("latentnn.envs.pointmaze", cls.__name__)
    assert cls.default_max_steps == limit[maze_env.task]


def test_maze_coordinates_match_gymnasium_robotics(maze_env):
    maze = maze_env.maze_map
    rows, cols = len(maze), len(maze[0])
    gr = maze_env._sim.maze  # gymnasium-robotics' own cell <-> xy mapping
    for i in range(rows):
        for j in range(cols):
            xy = pm.cell_to_xy(i, j, maze=maze)
            np.testing.assert_allclose(xy, gr.cell_rowcol_to_xy(np.array([i, j])))
            assert pm.xy_to_cell(xy, maze=maze) == (i, j)
            assert pm.is_free(xy, maze=maze) == (maze[i][j] == 0)
    assert len(pm.free_cells(maze)) == sum(c == 0 for row in maze for c in row)


def test_maze_top_camera_shows_whole_maze(maze_env):
    maze = maze_env.maze_map
    rows, cols = len(maze), len(maze[0])
    # the larger side plus the U-maze's margin ratio 5.2 / 5
    assert maze_env.top_extent == pytest.approx(max(rows, cols) * 1.04)
    obs, _ = maze_env.reset(seed=0)
    top = obs[:3].astype(int)
    s = MAZE_SIZE
    for i in range(rows):
        for j in range(cols):
            if (i, j) in (maze_env.start_cell, maze_env.goal_cell):
                continue  # ball / goal marker drawn there
            r, c = np.round(maze_env.world_to_pixel(pm.cell_to_xy(i, j, maze=maze))).astype(int)
            assert 0 <= r < s and 0 <= c < s
            red, green, blue = top[:, r, c]
            brown = red > blue + 60 and green > blue + 20
            assert brown == (maze[i][j] == 1), ((i, j), (red, green, blue))


def test_maze_is_free_with_maze_arg():
    med, large = pm.MEDIUM_MAZE, pm.LARGE_MAZE
    assert med[1][3] == 1  # a wall inside the medium maze
    assert not pm.is_free(pm.cell_to_xy(1, 3, maze=med), maze=med)
    assert not pm.is_free(pm.cell_to_xy(1, 3, maze=med), maze="medium")
    assert pm.is_free(pm.cell_to_xy(1, 2, maze=med), maze=med)
    # the large maze's top-left free cell lies outside the 5 x 5 U-maze
    xy = pm.cell_to_xy(1, 1, maze=large)
    np.testing.assert_allclose(xy, [-4.5, 3.0])
    assert pm.is_free(xy, maze=large) and not pm.is_free(xy)
    assert not pm.is_free(xy + [0.0, 0.45], maze=large)  # ball would touch the row-0 wall
    # non-square bounds: 12 wide (|x| < 6), 9 high (|y| < 4.5)
    assert not pm.is_free((0.5, 4.6), maze=large) and not pm.is_free((6.1, 0.0), maze=large)
    # the default is still the U-maze, by map or by name
    assert pm.cell_to_xy(1, 1, maze="umaze").tolist() == pm.cell_to_xy(1, 1).tolist() == [-1, 1]
    with pytest.raises(LatentnnError, match="unknown maze 'huge'") as err:
        pm.is_free((0.0, 0.0), maze="huge")
    assert len(str(err.value).splitlines()) == 1 and "medium" in str(err.value)


def test_shortest_path_is_a_shortest_cell_path():
    for maze in (pm.U_MAZE, pm.MEDIUM_MAZE, pm.LARGE_MAZE):
        cells = pm.free_cells(maze)
        for a in cells[::3]:
            dist = pm.bfs_distances(a, maze)
            for b in cells:
                path = pm.shortest_path(a, b, maze)
                assert path[0] == a and path[-1] == b and len(path) - 1 == dist[b]
                assert all(abs(p[0] - q[0]) + abs(p[1] - q[1]) == 1 for p, q in zip(path, path[1:]))
                assert all(maze[r][c] == 0 for r, c in path)
    # the U's only path turns at the two corners (the old waypoints)
    path = pm.shortest_path(pm.START_CELL, pm.GOAL_CELL)
    assert pm.turn_cells(path) == [(3, 3), (1, 3)]
    with pytest.raises(LatentnnError, match="no path"):
        pm.shortest_path((0, 0), (1, 1), pm.MEDIUM_MAZE)  # (0, 0) is a wall


@pytest.mark.parametrize("task", sorted(MAZE_TASKS))
@pytest.mark.parametrize("seed", [0, 1])
def test_maze_scripted_policy_reaches_goal(task, seed):
    from latentnn.demos.scripted_pointmaze import PointMazePolicy

    env = _make_maze(task, seed=seed)
    try:
        policy = make_scripted_policy(task, env, np.random.default_rng(1000 + seed))
        assert isinstance(policy, PointMazePolicy)
        ep = rollout(env, policy, seed)
    finally:
        env.close()
    path_len = MAZE_TASKS[task][4]
    assert ep.success and ep.terminated[-1] and not ep.terminated[:-1].any()
    # at most 0.25 cells per step: at least 4 steps per cell, within the limit
    assert 4 * path_len <= ep.length <= env.max_steps
    assert ep.rewards[-1] == 100.0 and np.all(ep.rewards[:-1] == -1.0)
    ep.validate()


def test_maze_scripted_policy_plans_from_the_balls_cell():
    env = _make_maze("pointmaze_medium", seed=0)
    off_path = (4, 1)  # not on the start -> goal path, 10 cells from the goal
    maze = env.maze_map
    assert off_path not in pm.shortest_path(env.start_cell, env.goal_cell, maze)
    assert pm.bfs_distances(off_path, maze)[env.goal_cell] == 10
    try:
        policy = make_scripted_policy("pointmaze_medium", env, np.random.default_rng(5))
        # planned at reset from the ball's cell
        ep = rollout(env, policy, 0, options={"pos": pm.cell_to_xy(*off_path, maze=maze)})
        assert ep.success and ep.rewards[-1] == 100.0 and ep.length <= env.max_steps
        # replanned when the ball turns up off the plan (policy not reset)
        _, info = env.reset(seed=0)
        policy.reset(info)
        obs, info = env.reset(options={"pos": pm.cell_to_xy(*off_path, maze=maze)})
        for _ in range(env.max_steps):
            obs, r, terminated, truncated, info = env.step(policy(obs, info))
            if terminated or truncated:
                break
    finally:
        env.close()
    assert terminated and not truncated and r == 100.0


def test_maze_truncation_at_max_length():
    env = _make_maze("pointmaze_medium", seed=0)
    try:
        env.reset(seed=0)
        outs = [env.step(np.zeros(7, dtype=np.float32)) for _ in range(env.max_steps)]
    finally:
        env.close()
    assert len(outs) == pm.MEDIUM_MAX_STEPS
    assert all(o[1] == -1.0 for o in outs)
    assert not any(o[2] for o in outs)
    assert [o[3] for o in outs] == [False] * (len(outs) - 1) + [True]


def test_maze_d4rl_coordinates_refused():
    env = _make_maze("pointmaze_large", seed=0)
    try:
        with pytest.raises(LatentnnError, match="U-maze only"):
            env.place(pm.PAPER_STATES["a"])
        with pytest.raises(LatentnnError, match="wall of the large maze"):
            env.reset(options={"pos": pm.cell_to_xy(0, 0, maze=env.maze_map)})
    finally:
        env.close()


def test_unknown_task_names_the_mazes():
    from latentnn.config import DEMO_FRACTION

    with pytest.raises(LatentnnError) as err:
        make_env("pointmaze_huge")
    msg = str(err.value)
    assert len(msg.splitlines()) == 1 and "'pointmaze_huge'" in msg
    assert "pointmaze_medium" in msg and "pointmaze_large" in msg
    assert DEMO_FRACTION["pointmaze_medium"] == DEMO_FRACTION["pointmaze_large"] == 0.15
