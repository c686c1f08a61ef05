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
    img = rgb.astype(int)
    mask = (img[1] > img[0] + 20) & (img[1] > img[2] + 20)
    assert mask.sum() > 3, "ball not visible"
    rows, cols = np.nonzero(mask)
    return np.array([rows.mean(), cols.mean()])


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
