"""`latentnn check-demos`: demo files replayed through the env's own action path."""

from __future__ import annotations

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


def test_lift_demo_replays_from_its_recorded_state(tmp_path):
    pytest.importorskip("robosuite")
    path, episodes = _demo_file(tmp_path, "lift", 1)
    episodes, meta = load_demos(path)
    env = make_env("lift", image_size=meta["image_size"], **meta["env_kwargs"])
    obs, info = env.reset(seed=11, options={"state": episodes[0].states[0]})
    # MuJoCo's state restored exactly, so the first frame is the recorded one
    assert np.array_equal(info["state"], episodes[0].states[0])
    # the first frame is the recorded one but for a few pixels: robosuite renders the
    # frames it returns from the kinematics of the last physics substep (a step computes
    # positions before it integrates), the restored state from the state itself
    assert np.abs(obs.astype(int) - episodes[0].obs[0]).mean() < 0.5
    result = replay_demo(env, episodes[0])
    env.close()
    assert result.ok and result.replayed_success == episodes[0].length
    with pytest.raises(LatentnnError, match="recorded with another robot or task"):
        make_env("lift", image_size=32).reset(options={"state": np.zeros(5)})
