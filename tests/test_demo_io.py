"""Demo collection and robomimic-style HDF5 files, including every bad-file case."""

from __future__ import annotations

import json
import os

import h5py
import numpy as np
import pytest

from latentnn.demos.collect import collect_demos
from latentnn.demos.io import load_demos, save_demos
from latentnn.errors import LatentnnError

SIZE = 32
CAMS = ("top", "local")


@pytest.fixture(scope="module")
def demos():
    episodes, stats = collect_demos("fake", 3, image_size=SIZE, seed=0)
    return episodes, stats


@pytest.fixture
def demo_file(tmp_path, demos):
    path = tmp_path / "demos.hdf5"
    save_demos(path, demos[0], task="fake", image_size=SIZE, camera_names=CAMS)
    return path


def test_collect_keeps_only_successes(demos):
    episodes, stats = demos
    assert len(episodes) == 3 and stats["successes"] == 3
    assert stats["attempts"] >= 3 and stats["success_rate"] == 3 / stats["attempts"]
    assert stats["lengths"] == [ep.length for ep in episodes]
    assert stats["total_steps"] == sum(stats["lengths"])
    assert stats["camera_names"] == CAMS
    for ep in episodes:
        ep.validate()
        assert ep.success and ep.rewards[-1] == 100.0 and np.all(ep.rewards[:-1] == -1.0)
        assert ep.obs.shape[1:] == (6, SIZE, SIZE)


def test_collect_is_reproducible(demos):
    again, _ = collect_demos("fake", 3, image_size=SIZE, seed=0)
    for a, b in zip(demos[0], again, strict=True):
        assert np.array_equal(a.obs, b.obs) and np.array_equal(a.actions, b.actions)


def test_collect_gives_up_after_max_attempts():
    # max_steps=1 cannot reach the goal from the start corner
    with pytest.raises(LatentnnError, match=r"0 of 4 attempts"):
        collect_demos("fake", 2, image_size=SIZE, max_attempts=4, env_kwargs={"max_steps": 1})


def test_round_trip_is_exact(demo_file, demos):
    episodes = demos[0]
    loaded, meta = load_demos(demo_file, image_size=SIZE, task="fake")
    assert len(loaded) == len(episodes)
    for a, b in zip(episodes, loaded, strict=True):
        assert b.obs.dtype == np.uint8 and b.obs.shape == a.obs.shape
        assert np.array_equal(a.obs, b.obs)
        assert np.array_equal(a.actions, b.actions) and b.actions.dtype == np.float32
        assert np.array_equal(a.rewards, b.rewards)
        assert np.array_equal(a.terminated, b.terminated) and b.terminated.dtype == bool
        assert np.array_equal(a.states, b.states) and b.states.dtype == np.float64
    assert meta["task"] == "fake" and meta["image_size"] == SIZE
    assert meta["camera_names"] == CAMS and meta["num_demos"] == 3
    assert meta["total_steps"] == sum(ep.length for ep in episodes)
    assert meta["source"] == "latentnn" and not meta["states_padded"]


def test_file_layout_is_robomimic_style(demo_file, demos):
    ep = demos[0][0]
    with h5py.File(demo_file, "r") as f:
        data = f["data"]
        args = json.loads(data.attrs["env_args"])
        assert args["env_name"] == "fake" and "env_kwargs" in args
        # not a robosuite task: robomimic's env_args repeat ours
        assert json.loads(data.attrs["latentnn_env_args"]) == args
        assert int(data.attrs["total"]) == sum(e.length for e in demos[0])
        g = data["demo_0"]
        t = ep.length
        assert int(g.attrs["num_samples"]) == t
        assert g["obs/top_image"].shape == (t, SIZE, SIZE, 3)
        assert g["obs/top_image"].dtype == np.uint8
        assert g["next_obs/local_image"].shape == (t, SIZE, SIZE, 3)
        assert g["actions"].shape == (t, 7) and g["dones"][-1] == 1
        assert g["states"].shape == (t, ep.states.shape[1])
        # camera 1 (HWC) is channels 3-5 of o_1 in the [6, H, W] episode layout
        np.testing.assert_array_equal(
            g["next_obs/local_image"][0], ep.obs[1, 3:].transpose(1, 2, 0)
        )


def test_save_is_atomic_on_failure(tmp_path, demos, monkeypatch):
    path = tmp_path / "demos.hdf5"
    save_demos(path, demos[0][:1], task="fake", image_size=SIZE, camera_names=CAMS)
    before = path.read_bytes()

    def boom(*args, **kwargs):
        raise RuntimeError("disk died")

    monkeypatch.setattr("latentnn.demos.io._write_episode", boom)
    with pytest.raises(RuntimeError):
        save_demos(path, demos[0], task="fake", image_size=SIZE, camera_names=CAMS)
    assert path.read_bytes() == before  # old file intact
    assert os.listdir(tmp_path) == ["demos.hdf5"]  # no temp file left


def test_save_rejects_failed_episode(tmp_path, demos):
    ep = demos[0][0]
    bad = type(ep)(ep.obs, ep.actions, ep.rewards, np.zeros_like(ep.terminated), ep.states)
    with pytest.raises(LatentnnError, match="does not end in success"):
        save_demos(tmp_path / "x.hdf5", [bad], task="fake", image_size=SIZE, camera_names=CAMS)
    assert not (tmp_path / "x.hdf5").exists()


# ---- bad files: one clear LatentnnError naming the file --------------------


def _expect(path, match, **kwargs):
    with pytest.raises(LatentnnError, match=match) as info:
        load_demos(path, **kwargs)
    msg = str(info.value)
    assert str(path) in msg and "\n" not in msg
    return msg


def test_missing_file(tmp_path):
    _expect(tmp_path / "nope.hdf5", "does not exist")


def test_truncated_file(demo_file):
    raw = demo_file.read_bytes()
    demo_file.write_bytes(raw[: len(raw) // 2])
    _expect(demo_file, "not a readable HDF5 file")


def test_garbage_bytes(tmp_path):
    path = tmp_path / "junk.hdf5"
    path.write_bytes(b"this is not hdf5" * 100)
    _expect(path, "not a readable HDF5 file")


def test_no_data_group_and_no_demos(tmp_path):
    path = tmp_path / "empty.hdf5"
    with h5py.File(path, "w") as f:
        f.create_group("other")
    _expect(path, "no 'data' group")
    with h5py.File(path, "w") as f:
        f.create_group("data")
    _expect(path, "no demo_")


def test_missing_key(demo_file):
    with h5py.File(demo_file, "a") as f:
        del f["data/demo_1/actions"]
    _expect(demo_file, "demo_1 is missing 'actions'")


def test_missing_camera_key(demo_file):
    with h5py.File(demo_file, "a") as f:
        del f["data/demo_0/obs/local_image"]
    _expect(demo_file, "demo_0/obs is missing 'local_image'")


def test_missing_next_obs(demo_file):
    with h5py.File(demo_file, "a") as f:
        del f["data/demo_2/next_obs"]
    _expect(demo_file, "demo_2 has no 'next_obs'")


def test_inconsistent_lengths(demo_file):
    with h5py.File(demo_file, "a") as f:
        r = f["data/demo_0/rewards"][()]
        del f["data/demo_0/rewards"]
        f["data/demo_0/rewards"] = r[:-1]
    msg = _expect(demo_file, "demo_0 has inconsistent lengths")
    assert "rewards" in msg


def test_wrong_image_size(demo_file):
    msg = _expect(demo_file, "32x32 images but image size 64", image_size=64)
    assert "--image-size 32" in msg


def test_task_mismatch(demo_file):
    _expect(demo_file, "for task 'fake', not 'lift'", task="lift")


def test_episode_not_ending_in_success(demo_file):
    with h5py.File(demo_file, "a") as f:
        f["data/demo_1/dones"][-1] = 0
    _expect(demo_file, "demo_1 does not end in success")


def test_last_reward_not_success_reward(demo_file):
    with h5py.File(demo_file, "a") as f:
        f["data/demo_0/rewards"][-1] = -1.0
    _expect(demo_file, "demo_0 does not end in success.*last reward -1")


def test_foreign_robomimic_file_loads(tmp_path):
    """A file written the way robomimic writes them, with none of our attrs."""
    rng = np.random.default_rng(0)
    path = tmp_path / "robomimic.hdf5"
    lengths = [4, 6]
    frames = {}
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        for i, t in enumerate(lengths):
            g = data.create_group(f"demo_{i}")
            # o_0 .. o_T per camera; obs holds 0..T-1, next_obs 1..T
            for cam in ("agentview_image", "robot0_eye_in_hand_image"):
                seq = rng.integers(0, 256, (t + 1, 24, 24, 3), dtype=np.uint8)
                frames[(i, cam)] = seq
                g[f"obs/{cam}"] = seq[:-1]
                g[f"next_obs/{cam}"] = seq[1:]
            g["obs/robot0_eef_pos"] = rng.normal(size=(t, 3))  # low-dim key: not a camera
            g["next_obs/robot0_eef_pos"] = rng.normal(size=(t, 3))
            g["actions"] = rng.uniform(-1, 1, (t, 7))
            g["rewards"] = np.r_[np.zeros(t - 1), 1.0]
            g["dones"] = np.r_[np.zeros(t - 1, dtype=np.int64), 1]
            g["states"] = rng.normal(size=(t, 5))
    episodes, meta = load_demos(path, image_size=24)
    assert meta["camera_names"] == ("agentview", "robot0_eye_in_hand")
    assert meta["task"] is None and meta["source"] == "robomimic"
    assert meta["num_demos"] == 2 and meta["total_steps"] == sum(lengths)
    assert meta["states_padded"]
    for i, (ep, t) in enumerate(zip(episodes, lengths, strict=True)):
        ep.validate()
        assert ep.obs.shape == (t + 1, 6, 24, 24)
        np.testing.assert_array_equal(
            ep.obs[:, :3], frames[(i, "agentview_image")].transpose(0, 3, 1, 2)
        )
        np.testing.assert_array_equal(
            ep.obs[:, 3:], frames[(i, "robot0_eye_in_hand_image")].transpose(0, 3, 1, 2)
        )
        assert ep.actions.dtype == np.float32 and ep.success
        assert ep.states.shape == (t + 1, 5)


def test_foreign_file_cameras_from_env_args(tmp_path):
    """robomimic's env_args camera_names fix the camera order, and the task name."""
    path = tmp_path / "lift.hdf5"
    t = 3
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["env_args"] = json.dumps(
            {"env_name": "Lift", "type": 1, "env_kwargs": {"camera_names": ["wrist", "front"]}}
        )
        g = data.create_group("demo_0")
        for grp in ("obs", "next_obs"):
            g[f"{grp}/front_image"] = np.full((t, 16, 16, 3), 10, np.uint8)
            g[f"{grp}/wrist_image"] = np.full((t, 16, 16, 3), 200, np.uint8)
        g["actions"] = np.zeros((t, 7))
        g["rewards"] = np.r_[0.0, 0.0, 1.0]
        g["dones"] = np.r_[0, 0, 1]
    episodes, meta = load_demos(path, task="lift")
    assert meta["camera_names"] == ("wrist", "front") and meta["task"] == "Lift"
    assert np.all(episodes[0].obs[:, :3] == 200) and np.all(episodes[0].obs[:, 3:] == 10)
    _expect(path, "for task 'Lift', not 'door'", task="door")
