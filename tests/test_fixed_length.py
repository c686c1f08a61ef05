"""Fixed-length episodes (``env.fixed_length``): success does not terminate, the episode
still counts as a success, and the value clip allows the longer return."""

from __future__ import annotations

import numpy as np

from latentnn.config import make_config, value_bounds
from latentnn.envs import make_env
from latentnn.train import evaluate


class Straight:
    """An agent that always moves up-right: through the fake goal disc and out again."""

    def act(self, obs, deterministic=False):
        return np.array([1, 1, 0, 0, 0, 0, 0], np.float32)

    def begin_episode(self):
        pass


def test_success_does_not_terminate_but_counts():
    env = make_env("fake", image_size=32, seed=0, start_noise=0.0, max_steps=12)
    env.fixed_length = True
    env.reset(seed=0)
    rewards, in_goal = [], []
    for t in range(12):
        _, r, term, trunc, info = env.step(Straight().act(None))
        rewards.append(r)
        in_goal.append(info["success"])
        assert not term
        assert trunc == (t == 11)
    assert any(in_goal) and not in_goal[-1]  # reached the goal, then left it
    assert info["episode_success"]
    assert rewards == [100.0 if s else -1.0 for s in in_goal]
    # counted as a success by evaluation, though the last step is outside the goal
    env.fixed_length = True
    assert evaluate(env, Straight(), 2, seed=0)["eval/success_rate"] == 1.0
    assert evaluate(env, Straight(), 1, seed=0)["eval/episode_length"] == 12
    env.fixed_length = False  # the default: the episode ends at the goal
    env.reset(seed=0)
    for _ in range(12):
        _, _, term, trunc, info = env.step(Straight().act(None))
        if term or trunc:
            break
    assert term and info["success"]


def test_value_clip_allows_rewards_on_every_step():
    cfg = make_config("cpu", {"env.fixed_length": True})
    low, high = value_bounds(cfg)
    assert high == 100.0 / (1 - cfg.agent.gamma) and low < 0
    assert value_bounds(make_config("cpu"))[1] == 100.0


def test_training_runs_fixed_length_episodes(tmp_path, fake_demos):
    import csv

    from latentnn.cli import main

    from .helpers import train_args

    run = tmp_path / "run"
    extra = ("--steps", "100", "--env.fixed-length", "true", "--train.log-every", "20")
    assert main(train_args(fake_demos, run, *extra)) == 0
    rows = list(csv.DictReader(open(run / "train.csv")))
    lengths = [float(r["train/episode_length"]) for r in rows if r.get("train/episode_length")]
    assert lengths and all(v == 20.0 for v in lengths)  # the fake task's max_steps


def test_fixed_length_demos_bootstrap_and_goal_steps_get_no_bonus(fake_demos):
    import torch

    from latentnn.explore import dense_reward
    from latentnn.run import load_run_demos

    plain = load_run_demos(make_config("debug", {"env.task": "fake"}), fake_demos)
    fixed = load_run_demos(
        make_config("debug", {"env.task": "fake", "env.fixed_length": True}), fake_demos
    )
    assert all(ep.terminated[-1] for ep in plain)  # recorded ending at the goal
    assert not any(ep.terminated.any() for ep in fixed)
    # a non-terminal goal step (r_done) inside epsilon gets no bonus; a normal step does
    zeros = torch.zeros(2)
    _, bonus = dense_reward(
        torch.tensor([100.0, -1.0]), zeros, zeros, 1.0, zeros, torch.full((2,), 3.0), 0.98, 0.5
    )
    assert bonus[0] == 0 and bonus[1] > 0


def test_min_step_s_paces_a_simulated_task_and_changes_nothing_else():
    """``env.min_step_s``: a robot's step time rehearsed in simulation."""
    import time

    import pytest

    from latentnn.errors import LatentnnError

    fast = make_env("fake", image_size=32, seed=0)
    slow = make_env("fake", image_size=32, seed=0, min_step_s=0.05)
    fast.reset(seed=3)
    slow.reset(seed=3)
    t0 = time.perf_counter()
    for _ in range(4):
        a = np.array([0.5, -0.2, 0, 0, 0, 0, 0], np.float32)
        o_slow, r_slow, *_ = slow.step(a)
    assert time.perf_counter() - t0 >= 4 * 0.05
    for _ in range(4):
        o_fast, r_fast, *_ = fast.step(a)
    assert np.array_equal(o_fast, o_slow) and r_fast == r_slow
    with pytest.raises(LatentnnError, match="robot-server"):
        make_config("debug", {"env.task": "robot", "env.min_step_s": 0.5})
