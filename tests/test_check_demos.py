"""`latentnn check-demos`: demo files replayed through the env's own action path."""

from __future__ import annotations

import dataclasses

import h5py
import numpy as np
import pytest

from latentnn.cli import main
from latentnn.demos.check import check_demos, replay_demo
from latentnn.demos.collect import collect_demos
from latentnn.demos.io import load_demos, save_demos
from latentnn.envs import make_env
from latentnn.envs.fake import FakeImageEnv
from latentnn.errors import LatentnnError


def _demo_file(tmp_path, task: str, n: int, size: int = 32):
    episodes, stats = collect_demos(task, n, image_size=size, seed=3)
    path = tmp_path / f"{task}.hdf5"
    save_demos(path, episodes, task=task, image_size=size, camera_names=stats["camera_names"])
    return path, episodes


@pytest.mark.parametrize("task", ["fake", "pointmaze"])
def test_recorded_demos_replay_exactly(tmp_path, task):
    path, episodes = _demo_file(tmp_path, task, 2)
    results = check_demos(path)
    assert [r.demo for r in results] == [0, 1]
    for r, ep in zip(results, episodes, strict=True):
        assert r.ok
        assert r.steps == ep.length and r.recorded_success == r.replayed_success == ep.length
        assert r.reward_mismatches == 0
        assert r.pixel_error == 0.0 and r.state_error == 0.0  # deterministic tasks
    assert len(check_demos(path, max_demos=1)) == 1


def test_tampered_actions_are_reported_and_fail_the_command(tmp_path, capsys):
    path, episodes = _demo_file(tmp_path, "fake", 2)
    with h5py.File(path, "r+") as f:  # demo 1 now stands still: it never reaches the goal
        f["data/demo_1/actions"][...] = 0.0
    results = check_demos(path)
    assert results[0].ok and not results[1].ok
    assert results[1].replayed_success is None
    # every replayed step earns r_live where the file says the last one earned r_done
    assert results[1].reward_mismatches == 1 and results[1].state_error > 0
    assert main(["check-demos", str(path)]) == 1
    out = capsys.readouterr().out
    assert "NOT REPRODUCED" in out and "1 of 2 demos reproduce" in out


def test_restoring_a_moving_state_continues_as_the_original():
    env = make_env("pointmaze", image_size=32, seed=0)
    a1, a2 = np.full(7, 0.5, dtype=np.float32), np.full(7, -0.3, dtype=np.float32)
    env.reset(seed=5)
    _, _, _, _, info = env.step(a1)
    moving = info["state"]
    assert np.abs(moving[2:4]).max() > 0  # a state with velocity
    after, _, _, _, info = env.step(a2)
    _, info2 = env.reset(seed=0, options={"state": moving})
    assert np.array_equal(info2["state"], moving) and env.elapsed_steps == 0
    again, _, _, _, info2 = env.step(a2)
    assert np.array_equal(again, after) and np.array_equal(info2["state"], info["state"])
    env.close()


def test_a_task_that_cannot_restore_says_so(tmp_path):
    class NoRestore(FakeImageEnv):
        restores_state = False

    env = NoRestore(image_size=32)
    with pytest.raises(LatentnnError, match="cannot start from a recorded state"):
        env.reset(options={"state": np.zeros(4)})
    _, episodes = _demo_file(tmp_path, "fake", 1)
    with pytest.raises(LatentnnError, match="cannot start"):
        replay_demo(env, episodes[0])


def test_bad_max_demos_is_one_clear_error(tmp_path):
    path, _ = _demo_file(tmp_path, "fake", 1)
    with pytest.raises(LatentnnError, match="--max-demos must be >= 1"):
        check_demos(path, max_demos=0)


def test_demo_files_keep_each_demos_reset_seed(tmp_path):
    path, episodes = _demo_file(tmp_path, "fake", 2)
    assert [ep.seed for ep in episodes] == [3, 4]  # collect's seed + attempt
    loaded, _ = load_demos(path)
    assert [ep.seed for ep in loaded] == [3, 4]
    with h5py.File(path, "r+") as f:  # a file written before the seed was stored
        del f["data/demo_0"].attrs["latentnn_seed"]
    assert load_demos(path)[0][0].seed is None
    assert [r.seeded for r in check_demos(path)] == [False, True]


def test_wrong_state_and_a_robot_file_are_one_clear_error(tmp_path, monkeypatch):
    env = make_env("fake", image_size=32)
    with pytest.raises(LatentnnError, match=r"a fake state has 4 values, got shape \[6\]"):
        env.reset(options={"state": np.zeros(6)})
    path, _ = _demo_file(tmp_path, "fake", 1)
    with h5py.File(path, "r+") as f:  # the same file, as if recorded on a robot
        f["data"].attrs["latentnn_env_args"] = '{"env_name": "robot", "env_kwargs": {}}'

    def no_env(*args, **kwargs):
        raise AssertionError("an env was built for a task that cannot restore")

    monkeypatch.setattr("latentnn.demos.check.make_env", no_env)  # refused before building
    with pytest.raises(LatentnnError, match="task robot cannot start from a recorded state"):
        check_demos(path)


@pytest.mark.parametrize("task", ["lift", "door"])
def test_robosuite_demos_replay_from_their_seed_and_state(tmp_path, task):
    """Door's frame pose is drawn at reset into the model, not the state: only a reset
    with the recording's seed (5, not the demo's index 0) puts it back."""
    pytest.importorskip("robosuite")
    episodes, stats = collect_demos(task, 1, image_size=32, seed=5)
    path = tmp_path / f"{task}.hdf5"
    save_demos(path, episodes, task=task, image_size=32, camera_names=stats["camera_names"])
    (result,) = check_demos(path)
    assert result.ok and result.seeded and result.replayed_success == episodes[0].length
    # reset with its seed, the demo replays bit for bit
    assert result.pixel_error == 0.0 and result.state_error == 0.0
    env = make_env(task, image_size=32)
    obs, info = env.reset(seed=episodes[0].seed, options={"state": episodes[0].states[0]})
    assert np.array_equal(obs, episodes[0].obs[0])
    assert np.array_equal(info["state"], episodes[0].states[0])
    unseeded = replay_demo(env, dataclasses.replace(episodes[0], seed=None))
    env.close()
    if task == "door":  # without its seed, the frame stands elsewhere: the replay drifts
        assert unseeded.state_error > 1e-2
    else:  # Lift's reset draws nothing the state lacks: restoring the arm's controller
        # and the observables' timers makes even an unseeded replay all but exact
        assert unseeded.ok and unseeded.state_error < 1e-4 and unseeded.pixel_error < 0.01
