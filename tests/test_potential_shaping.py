"""``explore.shaping = "potential"``: the nearest-demo value as a potential,
r + gamma^k Phi(o_{t+k}) (1 - terminated) - Phi(o_t), on hand-made latents."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from latentnn.config import make_config
from latentnn.errors import LatentnnError
from latentnn.explore import ExplorationReward
from latentnn.latent.metric import DemoIndex
from latentnn.replay import Batch
from tests.test_explore_release import (
    LINE0,
    RELEASE,
    PixelLatent,
    line_episode_buffer,
    pixel_frame,
)

POTENTIAL = dataclasses.replace(RELEASE, shaping="potential")
G = 0.5
# LINE0's demo states o_1..o_4 at (0, 0) ... (3, 0), T = 4, epsilon 1 (squared, strict):
# Phi = 0.9^(4 - t*) within it, else 0
# line_episode_buffer's states
FAR, CLOSE1, OFF, CLOSE3 = (pixel_frame(*p) for p in ((5, 5), (2.0, 0.5), (7, 7), (0.0, -0.5)))
PHI = {"far": 0.0, "close1": 0.9, "off": 0.0, "close3": 0.9**3}


def hook(cache: bool) -> ExplorationReward:
    index = DemoIndex.from_latents([LINE0], match="release")
    return ExplorationReward(PixelLatent(), index, POTENTIAL, 8, cache=cache, gamma=G)


@pytest.mark.parametrize("cache", [True, False])
def test_one_step_rows_add_gamma_phi_next_minus_phi_now(cache):
    buf, o = line_episode_buffer()
    h = hook(cache)
    reward, m = h(buf.gather(np.array([o, o + 1, o + 2, o + 3])))
    p = PHI
    want = [
        -1 + G * p["close1"] - p["far"],
        -1 + G * p["off"] - p["close1"],  # leaving the demos costs what was reached
        -1 + G * p["close3"] - p["off"],
        -1 + G * p["far"] - p["close3"],
    ]
    assert reward.tolist() == pytest.approx(want)
    assert m["explore/bonus_rate"] == 0.5  # o' matched: close1, close3
    assert m["explore/mean_bonus"] == pytest.approx(float(np.mean(want)) + 1)


@pytest.mark.parametrize("cache", [True, False])
def test_n_step_rows_telescope_to_their_first_and_last_state(cache):
    """A 3-step row's shaped reward equals the discounted sum of its 1-step rows'; a row
    cut by the truncation stops at the episode's last frame."""
    buf, o = line_episode_buffer()
    h = hook(cache)
    one, _ = h(buf.gather(np.array([o, o + 1, o + 2, o + 3])))
    batch = buf.gather_n_step(np.array([o, o + 2, o + 3]), 3, G, windows=True)
    assert batch.discount.tolist() == [G**3, G**2, G]
    reward, _ = h(batch)
    want = [one[0] + G * one[1] + G**2 * one[2], one[2] + G * one[3], one[3]]
    assert reward.tolist() == pytest.approx([float(x) for x in want])
    # the same from the two ends alone: env sum + gamma^k Phi(o_{t+k}) - Phi(o_t)
    assert float(reward[0]) == pytest.approx(-1 - G - G**2 + G**3 * PHI["close3"] - 0.0)


def test_a_terminal_next_state_has_no_potential():
    h = hook(cache=False)
    nxt = torch.from_numpy(np.stack([CLOSE1, CLOSE1]))
    batch = Batch(
        obs=torch.from_numpy(np.stack([CLOSE3, CLOSE3])),
        action=torch.zeros(2, 7),
        reward=torch.tensor([0.0, -1.0]),
        next_obs=nxt,
        terminated=torch.tensor([1.0, 0.0]),
        is_demo=torch.zeros(2, dtype=torch.bool),
        index=torch.arange(2),
    )
    reward, _ = h(batch)
    assert reward.tolist() == pytest.approx([0.0 - PHI["close3"], -1 + G * 0.9 - PHI["close3"]])


def test_paper_shaping_is_unchanged_and_bad_values_are_refused():
    buf, o = line_episode_buffer()
    index = DemoIndex.from_latents([LINE0], match="release")
    paper = ExplorationReward(PixelLatent(), index, RELEASE, 8, gamma=G)
    reward, _ = paper(buf.gather(np.array([o, o + 1, o + 2, o + 3])))
    assert reward.tolist() == pytest.approx([-1 + 0.9, -1, -1 + 0.9**3, -1])
    assert make_config("cpu", {"explore.shaping": "potential"}).explore.shaping == "potential"
    with pytest.raises(LatentnnError, match="explore.shaping must be paper or potential"):
        make_config("cpu", {"explore.shaping": "telescoped"})
