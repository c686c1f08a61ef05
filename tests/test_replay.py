import numpy as np
import pytest

from latentnn.demos.episode import Episode
from latentnn.replay import ReplayBuffer

SHAPE = (6, 4, 4)


def frame(v: int) -> np.ndarray:
    return np.full(SHAPE, v % 256, dtype=np.uint8)


def demo(first: int, length: int) -> Episode:
    obs = np.stack([frame(first + t) for t in range(length + 1)])
    term = np.zeros(length, dtype=bool)
    term[-1] = True
    rewards = np.where(term, 100.0, -1.0).astype(np.float32)
    actions = np.full((length, 7), first / 100, dtype=np.float32)
    return Episode(obs, actions, rewards, term, np.zeros((length + 1, 2)))


def fill(buf: ReplayBuffer, start: int, n: int, episode_len: int = 5) -> None:
    v = start
    buf.start_episode(frame(v))
    for i in range(n):
        v += 1
        buf.add(np.full(7, v, np.float32), -1.0, frame(v), False)
        if (i + 1) % episode_len == 0 and i + 1 < n:
            v += 1
            buf.start_episode(frame(v))


def test_transitions_link_consecutive_frames(rng):
    buf = ReplayBuffer(SHAPE, 7, capacity=50)
    fill(buf, 0, 20)
    b = buf.sample(64, 0.0, rng)
    # o' is always the frame after o in the same episode (value + 1)
    assert np.array_equal(b.next_obs[:, 0, 0, 0].numpy(), b.obs[:, 0, 0, 0].numpy() + 1)
    # the action stored with a transition is the one that produced o'
    assert np.array_equal(b.action[:, 0].numpy(), b.next_obs[:, 0, 0, 0].numpy().astype(np.float32))


def test_frames_are_stored_once():
    buf = ReplayBuffer(SHAPE, 7, capacity=100)
    fill(buf, 0, 40, episode_len=10)
    # 40 transitions in 4 episodes -> 44 frames, not 80 (no separate next_obs array)
    assert len(buf) == 40
    assert buf.frames.shape[0] == 100
    assert not hasattr(buf, "next_frames")
    assert int((buf.frames[:, 0, 0, 0] > 0).sum()) == 44 - 1  # frame 0 has value 0


def test_demo_fraction_exact_on_every_batch(rng):
    buf = ReplayBuffer(SHAPE, 7, capacity=200, demos=[demo(100, 5), demo(150, 7)])
    fill(buf, 0, 150)
    for batch_size, p_d in [(128, 0.15), (128, 0.2), (10, 0.15), (7, 1.0)]:
        for _ in range(20):
            b = buf.sample(batch_size, p_d, rng)
            n_demo_forced = int(np.ceil(p_d * batch_size))
            assert b.is_demo[:n_demo_forced].all()
            assert int(b.is_demo.sum()) >= n_demo_forced
    # p_d = 0 (method rad): demos appear only as often as uniform sampling gives
    counts = [int(buf.sample(128, 0.0, rng).is_demo.sum()) for _ in range(50)]
    assert np.mean(counts) < 0.15 * 128


def test_demos_survive_wraparound(rng):
    d = [demo(200, 4)]
    buf = ReplayBuffer(SHAPE, 7, capacity=16, demos=d)
    before = buf.frames[: buf.num_demo_slots].copy()
    fill(buf, 0, 100, episode_len=3)  # wraps the 16-slot ring many times
    assert np.array_equal(buf.frames[: buf.num_demo_slots], before)
    b = buf.sample(32, 1.0, rng)
    assert b.is_demo.all()
    assert set(b.obs[:, 0, 0, 0].tolist()) <= {200, 201, 202, 203}
    # online transitions after wrap-around still link frame t to t+1
    b = buf.sample(256, 0.0, rng)
    online = ~b.is_demo.numpy()
    o, n = b.obs[:, 0, 0, 0].numpy()[online], b.next_obs[:, 0, 0, 0].numpy()[online]
    assert np.array_equal(n, o + 1)
    assert o.min() > 100 - 16 - 10  # only recent frames remain


def test_terminated_and_truncated_kept_apart(rng):
    buf = ReplayBuffer(SHAPE, 7, capacity=20)
    buf.start_episode(frame(0))
    buf.add(np.zeros(7), -1.0, frame(1), False)
    buf.add(np.zeros(7), 100.0, frame(2), True)  # goal reached: terminated
    buf.start_episode(frame(10))
    buf.add(np.zeros(7), -1.0, frame(11), False)  # last step of a truncated episode
    b = buf.sample(200, 0.0, rng)
    for o, t, r in zip(b.obs[:, 0, 0, 0].tolist(), b.terminated.tolist(), b.reward.tolist()):
        assert t == (1.0 if o == 1 else 0.0)
        assert r == (100.0 if o == 1 else -1.0)


def test_memory_per_transition_paper_size():
    buf = ReplayBuffer((6, 128, 128), 7, capacity=10)
    per = buf.bytes_per_transition()
    assert 6 * 128 * 128 <= per < 6 * 128 * 128 * 1.01
    # 100k transitions plus one end frame per 40-step episode: 9.4 GiB (< 10 GiB;
    # a naive obs + next_obs layout needs 18.3 GiB)
    assert per * 100_000 * (41 / 40) < 10 * 2**30


def test_add_before_start_raises():
    buf = ReplayBuffer(SHAPE, 7, capacity=5)
    with pytest.raises(RuntimeError):
        buf.add(np.zeros(7), -1.0, frame(1), False)
