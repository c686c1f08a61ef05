"""n-step returns: sums, early stops at goals and episode ends, demo/online boundaries,
the TD target's per-sample discount, and a training run."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from latentnn.config import make_config
from latentnn.demos.episode import Episode
from latentnn.errors import LatentnnError
from latentnn.replay import ReplayBuffer

G = 0.5  # a discount that makes the sums easy to read


def frame(i: int) -> np.ndarray:
    return np.full((6, 4, 4), i, dtype=np.uint8)


def buffer_with(online: list[tuple[float, bool, bool]], demo_len: int = 3) -> ReplayBuffer:
    """Demo of ``demo_len`` steps ending at the goal (frames 100+), then online steps
    (reward, terminated, episode ends) with frames 1, 2, ..."""
    demo = Episode(
        obs=np.stack([frame(100 + t) for t in range(demo_len + 1)]),
        actions=np.zeros((demo_len, 7), np.float32),
        rewards=np.array([-1.0] * (demo_len - 1) + [100.0], np.float32),
        terminated=np.array([False] * (demo_len - 1) + [True]),
        states=np.zeros((demo_len + 1, 1)),
    )
    buf = ReplayBuffer((6, 4, 4), 7, 50, [demo])
    k = 1
    buf.start_episode(frame(k))
    for reward, term, ends in online:
        k += 1
        buf.add(np.zeros(7, np.float32), reward, frame(k), term)
        if ends:
            k += 1
            buf.start_episode(frame(k))
    return buf


def test_sums_stop_at_goals_and_episode_ends():
    # episode A: 4 steps truncated; episode B: 2 steps to the goal
    buf = buffer_with(
        [
            (-1, False, False),
            (-2, False, False),
            (-3, False, False),
            (-4, False, True),
            (-1, False, False),
            (100, True, True),
        ]
    )
    demo_slots = buf.num_demo_slots
    slots = np.array(
        [demo_slots + 0, demo_slots + 2, demo_slots + 3, demo_slots + 5, demo_slots + 6, 0, 1]
    )
    b = buf.gather_n_step(slots, 3, G)
    np.testing.assert_allclose(
        b.reward.numpy(),
        [
            -1 + G * -2 + G**2 * -3,  # a full 3 steps
            -3 + G * -4,  # truncation after 2: bootstraps from the last frame
            -4,
            -1 + G * 100,  # the goal after 2 steps: no bootstrap
            100,
            -1 + G * -1 + G**2 * 100,  # the demo, to its goal
            -1 + G * 100,
        ],
    )
    np.testing.assert_allclose(b.discount.numpy(), [G**3, G**2, G, G**2, G, G**3, G**2])
    np.testing.assert_array_equal(b.terminated.numpy(), [0, 0, 0, 1, 1, 1, 1])
    # next_obs: the frame the sum stopped at (frame ids are the pixel values)
    np.testing.assert_array_equal(b.next_obs[:, 0, 0, 0].numpy(), [4, 5, 5, 8, 8, 103, 103])
    one = buf.gather(slots)
    np.testing.assert_array_equal(buf.gather_n_step(slots, 1, G).reward.numpy(), one.reward.numpy())


def test_the_newest_frame_ends_a_sum_in_progress():
    buf = buffer_with([(-1, False, False), (-1, False, False)])  # an open episode
    b = buf.gather_n_step(np.array([buf.num_demo_slots + 1]), 5, G)
    assert b.reward.item() == -1 and b.discount.item() == G and b.terminated.item() == 0
    assert b.next_obs[0, 0, 0, 0].item() == 3  # the newest frame


def test_td_target_uses_the_per_sample_discount():
    from .helpers import debug_config, make_agent

    agent = make_agent(debug_config())
    feat = torch.zeros(2, agent.cfg.feature_dim)
    r, d = torch.tensor([1.0, 1.0]), torch.zeros(2)
    torch.manual_seed(0)  # the same sampled next actions in both calls
    one = agent.td_target(r, d, feat)
    disc = torch.tensor([agent.cfg.gamma, agent.cfg.gamma**3])
    torch.manual_seed(0)
    n = agent.td_target(r, d, feat, disc)
    assert torch.allclose(n[0], one[0])
    soft_v = (one[1] - 1.0) / agent.cfg.gamma  # same sampled a' per row in both calls
    assert torch.allclose(n[1], 1.0 + disc[1] * soft_v, atol=1e-5)


def test_full_with_n_step_adds_the_bonus_of_every_summed_step(tmp_path, fake_demos):
    from latentnn.run import build_trainer

    from .helpers import debug_config

    cfg = debug_config(**{"train.method": "full", "train.steps": 250, "replay.n_step": 3})
    trainer = build_trainer(cfg, fake_demos, tmp_path / "run", progress=False)
    assert trainer.step_windows
    assert trainer.run()["step"] == 250
    batch = trainer.buffer.sample(64, 0.5, np.random.default_rng(0), 3, 0.99, windows=True)
    reward, m = trainer.model_stage.reward(batch)
    extra = (reward - batch.reward).numpy()
    assert (extra >= 0).all() and (extra > 0).any() and m["explore/bonus_rate"] > 0
    # rows whose later steps were rewarded get more than their first step's bonus alone
    one_step = trainer.buffer.gather(batch.index.numpy())
    first, _ = trainer.model_stage.reward(one_step)
    first_extra = (first - one_step.reward).numpy()
    assert (extra >= first_extra - 1e-6).all() and (extra > first_extra + 1e-6).any()
    # a method without the bonus samples plain n-step batches
    rad = debug_config(**{"train.steps": 10, "replay.n_step": 3})
    assert not build_trainer(rad, fake_demos, tmp_path / "rad", progress=False).step_windows


def test_n_step_is_validated_and_trains(tmp_path, fake_demos):
    with pytest.raises(LatentnnError, match="n_step must be in"):
        make_config("debug", {"env.task": "fake", "replay.n_step": 0})
    from latentnn.checkpoint import find_checkpoint, load_state
    from latentnn.cli import main

    from .helpers import train_args

    run = tmp_path / "run"
    assert main(train_args(fake_demos, run, "--steps", "80", "--replay.n-step", "3")) == 0
    assert load_state(find_checkpoint(run))["agent"]["num_updates"] == 80
