"""The four robosuite tasks and their scripted demonstrators (robosuite marker).

Small images (32-64 px) and short episodes keep the file around a minute.
"""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from latentnn.errors import LatentnnError

pytestmark = pytest.mark.robosuite

try:
    from latentnn.envs import robosuite_tasks  # noqa: F401
except LatentnnError as exc:  # robosuite / mujoco missing or unusable
    pytest.skip(f"robosuite tasks unavailable: {exc}", allow_module_level=True)

from robosuite.utils import camera_utils  # noqa: E402

from latentnn.demos.scripted import make_scripted_policy  # noqa: E402
from latentnn.envs import default_max_steps, make_env  # noqa: E402
from latentnn.envs.robosuite_tasks import CAMERAS  # noqa: E402

TASKS = ("lift", "door", "stack", "move_can")


@pytest.fixture(scope="module")
def lift64():
    env = make_env("lift", image_size=64, seed=0)
    yield env
    env.close()


def _is_red(pixel: np.ndarray) -> bool:
    r, g, b = (int(c) for c in pixel)
    return r > 100 and r > g + 50 and r > b + 50


def test_observation_shape_dtype_and_spaces(lift64):
    obs, info = lift64.reset(seed=0)
    assert obs.shape == (6, 64, 64) and obs.dtype == np.uint8
    assert lift64.observation_space.contains(obs)
    space = lift64.action_space
    assert space.shape == (7,)
    assert np.all(space.low == -1.0) and np.all(space.high == 1.0)
    assert lift64.camera_names == ("frontview", "robot0_eye_in_hand")
    # both cameras show something (not a blank frame)
    assert obs[:3].std() > 10 and obs[3:].std() > 10


def test_observation_is_exactly_the_two_upright_camera_images(lift64):
    """Pixels only (no ground truth leaks in), row 0 = top of the image.

    robosuite's raw ``sim.render`` is bottom-up (OpenGL); our frames must equal
    it flipped vertically.
    """
    obs, _ = lift64.reset(seed=3)
    sim = lift64.robosuite_env.sim
    for i, cam in enumerate(CAMERAS):
        raw = sim.render(camera_name=cam, width=64, height=64)
        frame = obs[3 * i : 3 * i + 3].transpose(1, 2, 0)
        assert np.array_equal(frame, raw[::-1]), cam
        assert not np.array_equal(frame, raw), cam


def test_images_upright_red_cube_where_camera_projects_it(lift64):
    """The red cube is at the pixel the camera model projects its centre to,
    and not at the vertically mirrored pixel."""
    obs, info = lift64.reset(seed=1)
    sim = lift64.robosuite_env.sim
    cube = info["gt"]["cube_pos"]
    for i, cam in enumerate(CAMERAS):
        frame = obs[3 * i : 3 * i + 3].transpose(1, 2, 0)
        world_to_pixel = camera_utils.get_camera_transform_matrix(sim, cam, 64, 64)
        row, col = camera_utils.project_points_from_world_to_camera(
            cube[None], world_to_pixel, 64, 64
        )[0]
        assert abs(row - 32) > 4, f"{cam}: cube too near the middle row for this check"
        patch = frame[max(row - 1, 0) : row + 2, max(col - 1, 0) : col + 2].reshape(-1, 3)
        assert any(_is_red(p) for p in patch), f"{cam}: no red at projected cube {row, col}"
        mirrored = frame[63 - row, col]
        assert not _is_red(mirrored), f"{cam}: red at the mirrored row too"
    # the frontview looks slightly down at the table: the cube is in the bottom half
    world_to_pixel = camera_utils.get_camera_transform_matrix(sim, "frontview", 64, 64)
    row, _ = camera_utils.project_points_from_world_to_camera(cube[None], world_to_pixel, 64, 64)[0]
    assert row > 32


def test_video_frames_render_larger_without_touching_the_observations(lift64):
    obs, _ = lift64.reset(seed=5)
    zero = np.zeros(7, np.float32)
    before, *_ = lift64.step(zero)
    frame = lift64.render(256)
    assert frame.shape == (256, 512, 3) and frame.dtype == np.uint8
    assert lift64.render().shape == (64, 128, 3)  # the observation's size, as before
    # the cube shows at video size (a few hundred red pixels in the front view)
    red = (frame[..., 0] > 100) & (frame[..., 0] > frame[..., 1] + 50)
    assert red[:, :256].sum() > 50
    after, *_ = lift64.step(zero)
    # a near-still scene renders as before: the video render left the observations alone
    # (a second GL context spoiled them: mean |diff| ~100)
    assert np.abs(after.astype(int) - before).mean() < 3


@pytest.mark.parametrize(
    "task, robosuite_name", [("lift", "Lift"), ("move_can", "CentredCanPickPlace")]
)
def test_demo_files_carry_robomimics_env_args(tmp_path, task, robosuite_name):
    """A robomimic user rebuilds the env from env_args (robosuite type 1, env name, kwargs);
    latentnn reads its own latentnn_env_args."""
    import json

    import h5py
    import robosuite

    from latentnn.demos.collect import collect_demos
    from latentnn.demos.io import load_demos, save_demos

    episodes, _ = collect_demos("fake", 1, image_size=32, seed=0)  # only the metadata matters
    path = tmp_path / "demos.hdf5"
    save_demos(path, episodes, task=task, image_size=32, camera_names=CAMERAS)
    with h5py.File(path, "r") as f:
        args = json.loads(f["data"].attrs["env_args"])
        ours = json.loads(f["data"].attrs["latentnn_env_args"])
    assert (args["env_name"], args["type"]) == (robosuite_name, 1) and ours["env_name"] == task
    kw = args["env_kwargs"]
    assert kw["camera_names"] == list(CAMERAS) and kw["camera_heights"] == 32
    assert kw["controller_configs"]["body_parts"]["right"]["type"] == "OSC_POSE"
    # the name is one robosuite knows (move_can: registered by importing our task module)
    assert robosuite_name in robosuite.environments.base.REGISTERED_ENVS
    assert load_demos(path, task=task)[1]["task"] == task


def test_sparse_reward_and_truncation():
    env = make_env("lift", image_size=32, seed=0, max_steps=5)
    obs, info = env.reset(seed=0)
    assert obs.shape == (6, 32, 32)
    results = [env.step(np.zeros(7, dtype=np.float32)) for _ in range(5)]
    assert [r[1] for r in results] == [-1.0] * 5
    assert [r[2] for r in results] == [False] * 5  # never terminated
    assert [r[3] for r in results] == [False] * 4 + [True]  # truncated at max_steps
    env.close()


def test_info_keys_state_and_ground_truth(lift64):
    obs, info = lift64.reset(seed=0)
    obs, reward, terminated, truncated, info = lift64.step(np.zeros(7))
    assert set(info) == {"success", "episode_success", "state", "gt"}
    assert info["success"] is False and info["episode_success"] is False
    state = info["state"]
    assert state.dtype == np.float64 and state.ndim == 1
    np.testing.assert_array_equal(state, lift64.robosuite_env.sim.get_state().flatten())
    gt = info["gt"]
    assert {"eef_pos", "eef_quat", "gripper_qpos", "cube_pos", "cube_quat"} <= set(gt)
    # the cube rests on the table (table top 0.8 m) in front of the gripper
    assert 0.8 < gt["cube_pos"][2] < 0.85 and gt["eef_pos"][2] > gt["cube_pos"][2]
    # the observation is only the uint8 image stack, no state vector alongside
    assert isinstance(obs, np.ndarray) and obs.dtype == np.uint8 and obs.shape == (6, 64, 64)


def test_reset_seeding(lift64):
    _, a = lift64.reset(seed=7)
    _, b = lift64.reset(seed=7)
    _, c = lift64.reset(seed=8)
    np.testing.assert_array_equal(a["gt"]["cube_pos"], b["gt"]["cube_pos"])
    np.testing.assert_array_equal(a["state"], b["state"])
    assert not np.allclose(a["gt"]["cube_pos"], c["gt"]["cube_pos"])


def test_move_can_robot_base_between_bins():
    env = make_env("move_can", image_size=32, seed=0)
    rs = env.robosuite_env
    base_body = rs.sim.model.body_name2id(rs.robots[0].robot_model.root_body)
    base = rs.sim.data.body_xpos[base_body]
    assert base[1] == pytest.approx((rs.bin1_pos[1] + rs.bin2_pos[1]) / 2, abs=1e-6)
    _, info = env.reset(seed=0)
    gt = info["gt"]
    # only the can is in play, and it starts in the source bin, outside its target
    assert rs.single_object_mode == 2 and rs.obj_to_use == "Can"
    assert gt["can_pos"][1] < rs.bin1_pos[1] + 0.25
    assert not np.all((gt["target_low"] < gt["can_pos"]) & (gt["can_pos"] < gt["target_high"]))
    env.close()


@pytest.mark.parametrize("task", TASKS)
def test_scripted_policy_succeeds(task):
    env = make_env(task, image_size=32, seed=0)
    assert env.max_steps == default_max_steps(task)
    for seed in (0, 1):
        obs, info = env.reset(seed=seed)
        policy = make_scripted_policy(task, env, np.random.default_rng(seed))
        policy.reset(info)
        rewards, terminated, truncated = [], False, False
        while not (terminated or truncated):
            action = policy(obs, info)
            assert action.dtype == np.float32 and action.shape == (7,)
            assert np.all(np.abs(action) <= 1.0)
            obs, reward, terminated, truncated, info = env.step(action)
            rewards.append(reward)
        assert terminated and not truncated, f"{task} seed {seed} failed"
        assert info["success"] is True
        assert rewards[-1] == 100.0 and all(r == -1.0 for r in rewards[:-1])
        assert len(rewards) <= env.max_steps
    env.close()


def _run_python(code: str, **env_vars: str) -> subprocess.CompletedProcess:
    env = {**os.environ, **env_vars}
    return subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120
    )


def test_missing_robosuite_is_one_clear_error():
    code = (
        "import sys; sys.modules['robosuite'] = None\n"
        "from latentnn.envs import make_env\n"
        "from latentnn.errors import LatentnnError\n"
        "try:\n    make_env('lift')\n"
        "except LatentnnError as e:\n    print('ERR', e)\n"
    )
    out = _run_python(code)
    assert "ERR robosuite/MuJoCo is not installed" in out.stdout, out.stderr
    assert "pip install" in out.stdout


def test_bad_gl_backend_is_one_clear_error():
    code = (
        "from latentnn.envs import make_env\n"
        "from latentnn.errors import LatentnnError\n"
        "try:\n    make_env('lift')\n"
        "except LatentnnError as e:\n    print('ERR', e)\n"
    )
    out = _run_python(code, MUJOCO_GL="no-such-backend")
    assert "ERR MuJoCo rendering is misconfigured" in out.stdout, out.stderr
    assert "MUJOCO_GL" in out.stdout
