"""The release (LaNE v1.0) nearest-demonstration bonus (``explore.match = "release"``):
o_0 left out, epsilon = mean over demos of each demo's mean squared step, d^2 < epsilon,
o' embedded with a fixed random crop per replay slot and model version."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from latentnn.augment import center_crop, crop_at, random_crop
from latentnn.config import ExploreConfig, make_config
from latentnn.demos.collect import rollout
from latentnn.demos.episode import Episode
from latentnn.demos.scripted import FakeGoalPolicy
from latentnn.envs.fake import FakeImageEnv
from latentnn.explore import ExplorationReward, dense_reward, slot_crop_offsets
from latentnn.latent.metric import DemoIndex
from latentnn.latent.model import LatentModel
from latentnn.replay import Batch, ReplayBuffer

torch.set_num_threads(1)

RELEASE = ExploreConfig(alpha=0.9, bonus=1.0, match="release")
PAPER = ExploreConfig(alpha=0.9, bonus=1.0)


# ---- hand-made latents ------------------------------------------------------------
class PixelLatent(nn.Module):
    """Stands in for LatentModel: z = (pixel - 100) / 10 read from two pixels; 8 x 8
    frames = the crop size, so every crop is the identity."""

    crop_size = 8
    latent_dim = 2

    def embed(self, obs_u8, offsets=None):  # 8 x 8 frames, crop 8: offsets are 0
        return (obs_u8[:, 0, 0, :2].float() - 100) / 10


def pixel_frame(x: float, y: float) -> np.ndarray:
    """An 8 x 8 frame whose ``PixelLatent`` latent is (x, y)."""
    f = np.zeros((6, 8, 8), np.uint8)
    f[0, 0, 0], f[0, 0, 1] = round(10 * x + 100), round(10 * y + 100)
    return f


def hand_batch(points, is_demo=None, terminated=None):
    n = len(points)
    nxt = torch.from_numpy(np.stack([pixel_frame(x, y) for x, y in points]))
    return Batch(
        obs=torch.zeros_like(nxt),
        action=torch.zeros(n, 7),
        reward=-torch.ones(n),
        next_obs=nxt,
        terminated=torch.zeros(n) if terminated is None else torch.tensor(terminated).float(),
        is_demo=torch.zeros(n, dtype=torch.bool) if is_demo is None else torch.tensor(is_demo),
        index=torch.arange(n),
    )


# o_0 of each demo is far from the rest: it must not count in the release's epsilon
DEMOS = [
    torch.tensor([[100.0, 100.0], [0.0, 0.0], [3.0, 4.0], [3.0, 9.0]]),  # T=3: d^2 25, 25
    torch.tensor([[50.0, 50.0], [10.0, 10.0], [11.0, 10.0], [11.0, 12.0], [11.0, 13.0]]),
    torch.tensor([[-5.0, -5.0], [20.0, 20.0]]),  # T=1: no pair within o_1..o_T
]


def test_release_epsilon_and_layout_by_hand():
    index = DemoIndex.from_latents(DEMOS, match="release")
    # demo 1: (25 + 25) / 2 = 25; demo 2: (1 + 4 + 1) / 3 = 2; demo 3 has no pair
    assert index.epsilon == (25.0 + 2.0) / 2
    assert index.squared and index.strict
    assert index.step.tolist() == [1, 2, 3, 1, 2, 3, 4, 1]
    assert index.length.tolist() == [3, 3, 3, 4, 4, 4, 4, 1]
    assert index.demo_id.tolist() == [0, 0, 0, 1, 1, 1, 1, 2]
    assert torch.equal(index.latents, torch.cat([z[1:] for z in DEMOS]))
    # paper mode on the same trajectories: o_0 indexed, pooled mean of plain distances
    paper = DemoIndex.from_latents(DEMOS)
    steps = [100 * 2**0.5, 5, 5, 40 * 2**0.5, 1, 2, 1, 25 * 2**0.5]
    assert paper.epsilon == pytest.approx(sum(steps) / 8, rel=1e-6)
    assert paper.step.tolist() == [0, 1, 2, 3, 0, 1, 2, 3, 4, 0, 1]


def test_release_never_matches_o0():
    index = DemoIndex.from_latents(DEMOS, match="release")
    o0 = torch.stack([z[0] for z in DEMOS])
    dist, t, big_t = index.nearest(o0)
    assert (t >= 1).all()
    # (100, 100) -> (20, 20) of demo 3 (d^2 = 2 * 80^2); (50, 50) -> (20, 20) too;
    # (-5, -5) -> (0, 0) of demo 1
    assert t.tolist() == [1, 1, 1] and big_t.tolist() == [1, 1, 3]
    assert dist.tolist() == [2 * 80.0**2, 2 * 30.0**2, 50.0]
    g = torch.Generator().manual_seed(0)
    noisy = o0.repeat(50, 1) + 0.01 * torch.randn(150, 2, generator=g)
    assert (index.nearest(noisy)[1] >= 1).all()
    # the paper's index does return o_0
    assert DemoIndex.from_latents(DEMOS).nearest(o0)[1].tolist() == [0, 0, 0]


def test_strict_threshold_in_dense_reward():
    args = (torch.tensor([0.0, 0.0]), torch.tensor([2, 2]), torch.tensor([4, 4]), 0.9, 1.0)
    d = torch.tensor([4.0, float(np.nextafter(np.float32(4.0), np.float32(0.0)))])
    _, strict = dense_reward(torch.tensor([-1.0, -1.0]), args[0], d, 4.0, *args[1:], strict=True)
    _, loose = dense_reward(torch.tensor([-1.0, -1.0]), args[0], d, 4.0, *args[1:])
    assert strict.tolist() == pytest.approx([0.0, 0.81])  # d^2 == eps: no bonus
    assert loose.tolist() == pytest.approx([0.81, 0.81])  # paper: d <= eps


# o_1..o_4 one unit apart: release epsilon = 1 exactly; o_0 sits at (9, 9)
LINE0 = torch.tensor([[9.0, 9.0], [0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.0]])


@pytest.mark.parametrize("cache", [True, False])
def test_release_hook_bonus_cases_exact(cache):
    index = DemoIndex.from_latents([LINE0], match="release")
    assert index.epsilon == 1.0
    hook = ExplorationReward(PixelLatent(), index, RELEASE, 8, cache=cache)
    points = [
        (1.0, 1.0),  # d^2 = 1 == eps to (1, 0): no bonus (the paper's d <= eps would pay)
        (2.0, 0.5),  # d^2 = 0.25 < eps to (2, 0), t = 3 of T = 4: alpha^(4 - 3)
        (9.0, 9.0),  # exactly o_0: not indexed, nearest is (3, 0) far away: nothing
        (0.0, -0.5),  # d^2 = 0.25 to o_1: alpha^(4 - 1)
    ]
    reward, m = hook(hand_batch(points))
    assert reward.tolist() == pytest.approx([-1.0, -1 + 0.9, -1.0, -1 + 0.9**3])
    _, dist, t, big_t = hook.match(hand_batch(points))
    assert dist.tolist() == [1.0, 0.25, 6.0**2 + 9.0**2, 0.25]
    assert t.tolist() == [2, 3, 4, 1] and big_t.tolist() == [4, 4, 4, 4]
    assert m["explore/epsilon"] == 1.0
    assert m["explore/bonus_rate"] == 0.5
    # the paper index on the same demo: o_0 matches (9, 9) and d == eps pays
    paper = ExplorationReward(PixelLatent(), DemoIndex.from_latents([LINE0]), PAPER, 8, cache=cache)
    assert paper.index.epsilon == pytest.approx((162**0.5 + 3) / 4)
    r_paper, _ = paper(hand_batch([(9.0, 9.0), (1.0, 0.0)]))
    assert r_paper.tolist() == pytest.approx([-1 + 0.9**4, -1 + 0.9**2])


def test_hook_refuses_an_index_of_the_other_match():
    with pytest.raises(ValueError, match="match"):
        ExplorationReward(PixelLatent(), DemoIndex.from_latents([LINE0]), RELEASE, 8)
    with pytest.raises(ValueError, match="match"):
        ExplorationReward(PixelLatent(), DemoIndex.from_latents([LINE0], match="release"), PAPER, 8)


@pytest.mark.parametrize("cfg", [PAPER, RELEASE])
def test_online_and_demo_bonus_rates_count_their_rows_only(cfg):
    index = DemoIndex.from_latents([LINE0], match=cfg.match)
    hook = ExplorationReward(PixelLatent(), index, cfg, 8, cache=False)
    close, far = (2.0, 0.1), (2.0, 5.0)
    points = [close, close, far, far, close, far]
    is_demo = [True, False, False, True, False, False]
    reward, m = hook(hand_batch(points, is_demo))
    assert (reward > -1).tolist() == [True, True, False, False, True, False]
    assert m["explore/bonus_rate"] == 3 / 6
    assert m["explore/online_bonus_rate"] == 2 / 4
    assert m["explore/demo_bonus_rate"] == 1 / 2
    # a goal transition gets no bonus and counts as a miss in its own group
    _, m = hook(hand_batch([close, close], [False, False], terminated=[1, 0]))
    assert m["explore/online_bonus_rate"] == 0.5 and "explore/demo_bonus_rate" not in m
    # a batch without online rows has no online rate (not a made-up 0)
    _, m = hook(hand_batch([close, far], [True, True]))
    assert "explore/online_bonus_rate" not in m and m["explore/demo_bonus_rate"] == 0.5


# ---- per-slot crops ---------------------------------------------------------------
def test_slot_crop_offsets_depend_on_slot_version_seed_only():
    slots = torch.tensor([5, 9, 5, 123456789, 0])
    top, left = slot_crop_offsets(slots, 3, 7, 5, 9)
    assert top[0] == top[2] and left[0] == left[2]
    assert all(0 <= y < 5 for y in top) and all(0 <= x < 9 for x in left)
    for i, s in enumerate(slots.tolist()):  # alone or in any batch: the same offset
        assert slot_crop_offsets(torch.tensor([s]), 3, 7, 5, 9) == ([top[i]], [left[i]])
    many = torch.arange(2000)
    base = slot_crop_offsets(many, 3, 7, 5, 9)
    assert base != slot_crop_offsets(many, 4, 7, 5, 9)  # another version
    assert base != slot_crop_offsets(many, 3, 8, 5, 9)  # another seed
    # roughly uniform over the 5 x 9 offsets
    counts = np.bincount(np.array(base[0]) * 9 + np.array(base[1]), minlength=45)
    assert counts.min() > 0.5 * 2000 / 45 and counts.max() < 1.5 * 2000 / 45


def test_crop_at_windows():
    x = torch.arange(2 * 3 * 10 * 10).reshape(2, 3, 10, 10)
    out = crop_at(x, 6, [0, 4], [3, 1])
    assert torch.equal(out[0], x[0, :, 0:6, 3:9]) and torch.equal(out[1], x[1, :, 4:10, 1:7])
    with pytest.raises(ValueError):
        crop_at(x, 6, [5, 0], [0, 0])
    # random_crop is crop_at at random offsets, centre_crop at the middle one
    assert torch.equal(crop_at(x, 6, [2, 2], [2, 2]), center_crop(x, 6))
    g = torch.Generator().manual_seed(1)
    top, left = (torch.randint(0, 5, (2,), generator=g).tolist() for _ in range(2))
    assert torch.equal(
        random_crop(x, 6, torch.Generator().manual_seed(1)), crop_at(x, 6, top, left)
    )


@pytest.fixture(scope="module")
def release_setup():
    cfg = make_config("debug", {"env.task": "fake", "latent.recipe": "release"})
    assert cfg.explore.match == "release"
    env = FakeImageEnv(image_size=cfg.env.image_size, max_steps=20, seed=0)
    rng = np.random.default_rng(0)
    demos = [rollout(env, FakeGoalPolicy(rng), seed=s) for s in range(3)]
    buf = ReplayBuffer(demos[0].obs.shape[1:], 7, 2000, demos=demos)
    for s in range(4):
        ep = rollout(env, lambda obs, info: rng.uniform(-1, 1, 7).astype(np.float32), seed=10 + s)
        buf.start_episode(ep.obs[0])
        for t in range(ep.length):
            buf.add(ep.actions[t], ep.rewards[t], ep.obs[t + 1], ep.terminated[t])
    torch.manual_seed(0)
    size, crop = cfg.env.image_size, cfg.env.crop_size
    model = LatentModel(cfg.latent, (6, size, size), crop, 7)
    return cfg, demos, buf, model


def test_release_index_on_a_real_model(release_setup):
    cfg, demos, _, model = release_setup
    index = DemoIndex(model, demos, cfg.env.crop_size, match="release")
    obs = torch.from_numpy(np.concatenate([ep.obs[1:] for ep in demos]))
    assert torch.equal(index.latents, model.embed(obs))  # centre crop, o_1..o_T
    assert index.step.min() == 1 and len(index) == sum(ep.length for ep in demos)
    z, start, means = index.latents, 0, []
    for ep in demos:
        zi = z[start : start + ep.length].double()
        means.append((zi[1:] - zi[:-1]).pow(2).sum(-1).mean())
        start += ep.length
    assert index.epsilon == pytest.approx(float(torch.stack(means).mean()), rel=1e-6)


def fresh(model, buf, slots, version, seed, crop):
    """Uncached, by hand: each o' alone, with its slot's crop, through model.encode."""
    nxt = buf.gather(np.asarray(slots)).next_obs
    span = nxt.shape[-1] - crop + 1
    top, left = slot_crop_offsets(torch.as_tensor(slots), version, seed, span, span)
    rows = []
    for i in range(len(slots)):
        y, x = top[i], left[i]
        img = nxt[i : i + 1, :, y : y + crop, x : x + crop].float().div(255.0)
        with torch.no_grad():
            rows.append(model.encode(img)[0])
    return torch.cat(rows)


def test_crop_consistent_cache_is_exact(release_setup):
    cfg, demos, buf, model = release_setup
    crop, seed = cfg.env.crop_size, 11
    index = DemoIndex(model, demos, crop, match="release")
    cached = ExplorationReward(model, index, cfg.explore, crop, cache=True, crop_seed=seed)
    direct = ExplorationReward(model, index, cfg.explore, crop, cache=False, crop_seed=seed)
    valid = np.flatnonzero(buf.valid)
    rng = np.random.default_rng(0)
    a = rng.choice(valid, 24, replace=False)
    b = np.concatenate([a[::-1][:10], rng.choice(np.setdiff1d(valid, a), 14, replace=False)])
    rng.shuffle(b)  # another order and composition, sharing 10 slots with a

    def by_slot(hook, slots):
        z, dist, t, big_t = hook.match(buf.gather(slots))
        return {s: (z[i], dist[i], t[i], big_t[i]) for i, s in enumerate(slots.tolist())}

    first = by_slot(cached, a)
    assert cached.cache.misses == len(a)
    again = by_slot(cached, b)  # the 10 shared slots come from the cache
    assert cached.cache.hits == 10
    plain_a, plain_b = by_slot(direct, a), by_slot(direct, b)
    for s in a.tolist():
        assert all(torch.equal(x, y) for x, y in zip(first[s], plain_a[s]))
    for s in b.tolist():
        assert all(torch.equal(x, y) for x, y in zip(again[s], plain_b[s]))
        if s in first:  # one value per slot whatever batch it is drawn in
            assert all(torch.equal(x, y) for x, y in zip(again[s], first[s]))
    # equal to encoding each frame alone with its slot's crop (a fresh computation)
    z_a = torch.stack([first[s][0] for s in a.tolist()])
    by_hand = fresh(model, buf, a, cached.model_version, seed, crop)
    assert torch.allclose(z_a, by_hand, rtol=0, atol=1e-6)
    d_a = torch.stack([first[s][1] for s in a.tolist()])
    d_hand, t_hand, _ = index.nearest(by_hand)
    assert torch.allclose(d_a, d_hand, rtol=1e-5, atol=1e-6)
    # the random crop is really used: not the centre-crop embedding
    centre = model.embed(buf.gather(a).next_obs)
    differ = (z_a - centre).abs().amax(-1) > 1e-4
    assert differ.any()
    # a new model version: new crops (same weights here), cache dropped, still exact
    cached.on_model_update()
    direct.on_model_update()
    assert cached.model_version == direct.model_version == 1
    after = by_slot(cached, a)
    assert cached.cache.misses == len(a) and cached.cache.hits == 0
    plain = by_slot(direct, a)
    z_after = torch.stack([after[s][0] for s in a.tolist()])
    assert torch.equal(z_after, torch.stack([plain[s][0] for s in a.tolist()]))
    assert not torch.equal(z_after, z_a)
    assert torch.allclose(z_after, fresh(model, buf, a, 1, seed, crop), rtol=0, atol=1e-6)
    # an explicit version (the stage passes the model's update count) names the crops
    cached.on_model_update(version=0)
    back = by_slot(cached, a)
    assert torch.equal(torch.stack([back[s][0] for s in a.tolist()]), z_a)


def test_paper_mode_still_uses_the_centre_crop(release_setup):
    cfg, demos, buf, model = release_setup
    crop = cfg.env.crop_size
    index = DemoIndex(model, demos, crop)
    hook = ExplorationReward(model, index, ExploreConfig(), crop, cache=True)
    batch = buf.gather(np.flatnonzero(buf.valid)[:20])
    z = hook.match(batch)[0]
    assert torch.equal(z, model.embed(batch.next_obs))
    hook.on_model_update()
    assert torch.equal(hook.match(batch)[0], z)  # no crops that move with the version


def line_episode_buffer() -> tuple[ReplayBuffer, int]:
    """A buffer with one far-away demo and one online episode o_0 .. o_4 = (5, 5),
    (2, 0.5), (7, 7), (0, -0.5), (5, 5) (LINE0 bonuses 0, 0.9, 0, 0.9^3, 0), truncated
    after its 4 steps; returns it and the slot of the episode's first step."""
    far = pixel_frame(5, 5)
    demo = Episode(
        obs=np.stack([far, far, far]),
        actions=np.zeros((2, 7), np.float32),
        rewards=np.array([-1.0, 100.0], np.float32),
        terminated=np.array([False, True]),
        states=np.zeros((3, 1)),
    )
    buf = ReplayBuffer((6, 8, 8), 7, 20, [demo])
    buf.start_episode(far)
    for x, y in ((2.0, 0.5), (7, 7), (0.0, -0.5), (5, 5)):
        buf.add(np.zeros(7, np.float32), -1.0, pixel_frame(x, y), False)
    buf.start_episode(far)
    return buf, buf.num_demo_slots


def test_n_step_batch_gets_each_summed_steps_bonus_discounted():
    """sum_i gamma^i (r_{t+i} + bonus_i): the bonus of every step an n-step sum covers,
    each step's o' matched on its own slot, none past a truncation."""
    g = 0.5
    buf, o = line_episode_buffer()
    slots = np.array([o, o + 2, o + 3])
    want = [
        (-1 + 0.9) + g * -1 + g**2 * (-1 + 0.9**3),  # three steps
        (-1 + 0.9**3) + g * -1,  # two: the truncation ends the sum
        -1.0,  # one
    ]
    index = DemoIndex.from_latents([LINE0], match="release")
    for cache in (True, False):
        hook = ExplorationReward(PixelLatent(), index, RELEASE, 8, cache=cache)
        batch = buf.gather_n_step(slots, 3, g, windows=True)
        assert batch.steps.index.tolist() == [[o, o + 2, o + 3], [o + 1, o + 3, o + 3]] + [
            [o + 2, o + 3, o + 3]
        ]
        assert batch.steps.discount.tolist() == [[1, 1, 1], [g, g, 0], [g * g, 0, 0]]
        env_sum = (batch.steps.discount * batch.steps.reward).sum(0)
        assert torch.allclose(env_sum, batch.reward)
        reward, m = hook(batch)
        assert reward.tolist() == pytest.approx(want)
        assert m["explore/bonus_rate"] == 3 / 6  # over the 6 steps summed, not the 3 rows
        # one step at a time, the same bonuses as a 1-step batch of those slots
        one, _ = hook(buf.gather(np.array([o, o + 1, o + 2, o + 3])))
        assert one.tolist() == pytest.approx([-1 + 0.9, -1, -1 + 0.9**3, -1])
    # without windows an n-step batch would miss the bonuses of its later steps
    assert buf.gather_n_step(slots, 3, g).steps is None
