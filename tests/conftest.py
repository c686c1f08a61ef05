import os

import numpy as np
import pytest
import torch

os.environ.setdefault("MUJOCO_GL", "egl")
torch.set_num_threads(1)


@pytest.fixture
def rng():
    return np.random.default_rng(0)


@pytest.fixture(scope="module")
def fake_demos(tmp_path_factory):
    """A demo file of 5 scripted fake-env episodes at 32 px."""
    from latentnn.demos.collect import collect_demos
    from latentnn.demos.io import save_demos

    path = tmp_path_factory.mktemp("demos") / "fake.hdf5"
    episodes, _ = collect_demos("fake", 5, image_size=32, seed=0)
    save_demos(path, episodes, task="fake", image_size=32, camera_names=("top", "local"))
    return path
