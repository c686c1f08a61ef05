"""Method ``modem``: sequence batches, the p_d schedule and the update burst it relies on;
the planner's actions; behaviour cloning fits the demos; the world-model loss falls;
training changes the parameters, reaches the fake env's goal, and resumes (sync and
async)."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import torch

from latentnn.checkpoint import find_checkpoint, load_state
from latentnn.cli import main
from latentnn.config import make_config
from latentnn.demos.episode import Episode
from latentnn.replay import ReplayBuffer

from .helpers import fake_buffer, fake_sequences, train_args


def modem_config(**overrides):
    return make_config("debug", {"env.task": "fake", "train.method": "modem", **overrides})


def modem_agent(cfg, num_demo_steps=0, seed=0):
    from latentnn.run import make_agent
    from latentnn.runtime import make_runtime

    torch.manual_seed(seed)
    s = cfg.env.image_size
    return make_agent(cfg, (6, s, s), 7, make_runtime(cfg.train), num_demo_steps=num_demo_steps)


def tiny_buffer() -> ReplayBuffer:
    """One 3-step demo ending at the goal, then online episodes of 4 (truncated) and 2
    steps (the newest, still open), frames numbered by their pixel value."""
    frame = lambda v: np.full((6, 4, 4), v, dtype=np.uint8)  # noqa: E731
    demo = Episode(
        obs=np.stack([frame(v) for v in (1, 2, 3, 4)]),
        actions=np.ones((3, 7), np.float32),
        rewards=np.array([-1, -1, 100], np.float32),
        terminated=np.array([0, 0, 1], bool),
        states=np.zeros((4, 1)),
    )
    buf = ReplayBuffer((6, 4, 4), 7, 50, [demo])
    buf.start_episode(frame(10))
    for v in (11, 12, 13, 14):
        buf.add(np.full(7, v, np.float32), -1.0, frame(v), False)
    buf.start_episode(frame(20))
    for v in (21, 22):
        buf.add(np.full(7, v, np.float32), -1.0, frame(v), False)
    return buf


def test_sequences_stop_at_a_goal_and_at_an_episodes_last_frame():
    buf = tiny_buffer()
    demo0, online2, newest = 0, buf.num_demo_slots + 2, buf.num_demo_slots + 6
    b = buf.gather_sequences(np.array([demo0, online2, newest]), horizon=3)
    frames = b.obs[:, :, 0, 0, 0].T.tolist()
    # demo: three steps, the last reaches the goal; online: 12 -> 13 -> 14 then the
    # truncated end (masked, frame repeated); newest: 21 -> 22, then nothing stored yet
    assert frames == [[1, 2, 3, 4], [12, 13, 14, 14], [21, 22, 22, 22]]
    assert b.mask.T.tolist() == [[1, 1, 1], [1, 1, 0], [1, 0, 0]]
    assert b.terminated.T.tolist() == [[0, 0, 1], [0, 0, 0], [0, 0, 0]]
    assert b.reward.T.tolist() == [[-1, -1, 100], [-1, -1, 0], [-1, 0, 0]]
    assert b.action[:, 1, 0].tolist() == [13, 14, 0]  # the action into each next frame
    assert b.is_demo.tolist() == [True, False, False]


def test_frames_stack_within_an_episode_and_repeat_its_first_frame():
    """MoDem's frame stack: each observation with the frame before it, the first frame of
    an episode (demo or online) repeated; the agent's acting stack matches."""
    buf = tiny_buffer()
    n = buf.num_demo_slots
    # frames 1, 2 (demo), 10, 11 (online), 20 (the next episode: 14 before it is another's)
    slots = np.array([0, 1, n, n + 1, n + 5])
    stacked = buf.stacked_obs(slots, 2)[:, ::6, 0, 0]
    assert stacked.tolist() == [[1, 1], [1, 2], [10, 10], [10, 11], [20, 20]]
    assert buf.stacked_obs(slots, 3)[:, ::6, 0, 0].tolist()[3] == [10, 10, 11]
    b = buf.gather_sequences(np.array([0, n + 2]), horizon=3, frames=2)
    assert b.obs.shape == (4, 2, 12, 4, 4)
    pairs = b.obs[:, :, ::6, 0, 0].permute(1, 0, 2).tolist()
    assert pairs == [[[1, 1], [1, 2], [2, 3], [3, 4]], [[11, 12], [12, 13], [13, 14], [14, 14]]]
    obs, _ = buf.sample_steps(8, 1.0, np.random.default_rng(0), frames=2)
    assert obs.shape == (8, 12, 4, 4)

    agent = modem_agent(modem_config())
    frame = lambda v: np.full((6, 32, 32), v, dtype=np.uint8)  # noqa: E731
    agent.begin_episode()
    assert agent._stack(frame(5))[::6, 0, 0].tolist() == [5, 5]
    assert agent._stack(frame(6))[::6, 0, 0].tolist() == [5, 6]
    agent.begin_episode()
    assert agent._stack(frame(9))[::6, 0, 0].tolist() == [9, 9]


def test_sequence_starts_are_windows_inside_one_episode_or_an_episodes_first_slot():
    buf = tiny_buffer()
    n = buf.num_demo_slots
    every = np.flatnonzero(buf.valid)
    # horizon 3: demo 1 -> 2 -> 3 (goal) and online 10.. / 11.. fit; 12.. would run past
    # the truncated end; the open episode (20 -> 21 -> 22) is too short: its first slot
    assert every[buf.fits_window(every, 3)].tolist() == [0, n, n + 1, n + 5]
    assert buf.fits_window(every, 1).all()  # one step: every transition
    rng = np.random.default_rng(0)
    drawn = buf.sample_sequence_slots(400, 0.25, rng, horizon=3)
    assert len(drawn) == 400 and set(drawn.tolist()) == {0, n, n + 1, n + 5}
    assert (drawn[:100] == 0).all()  # the demo share: the demo's one start
    online = drawn[100:]
    assert abs((online == n).mean() - 1 / 3) < 0.1  # uniform over the online starts
    b = buf.gather_sequences(drawn, 3)
    full = b.mask.sum(0) == 3
    assert full[drawn != n + 5].all()  # every window that fits is real end to end


def test_sequence_windows_across_the_rings_wrap_without_demos():
    frame = lambda v: np.full((6, 4, 4), v, dtype=np.uint8)  # noqa: E731
    buf = ReplayBuffer((6, 4, 4), 7, 6)  # 9 frames into 6 slots: the ring wraps
    for first, n in ((10, 4), (20, 3)):
        buf.start_episode(frame(first))
        for v in range(first + 1, first + n + 1):
            buf.add(np.zeros(7, np.float32), -1.0, frame(v), False)
    # slots now hold 21 22 23 | 13 14 20: episode 20..23 wraps from slot 5 to slot 2,
    # 13 -> 14 is what is left of the first episode
    assert buf.frames[:, 0, 0, 0].tolist() == [21, 22, 23, 13, 14, 20]
    every = np.flatnonzero(buf.valid)
    assert every.tolist() == [0, 1, 3, 5]
    # horizon 3: 20 -> 21 -> 22 fits across the wrap; slot 0 (21 -> 22 -> 23, the open
    # newest frame) does not and is mid-episode; 13 is its remnant's first slot
    assert every[buf.fits_window(every, 3)].tolist() == [3, 5]
    assert every[buf.fits_window(every, 2)].tolist() == [0, 3, 5]


def test_modem_settings_demo_schedule_and_update_burst():
    cfg = modem_config()
    m, r, t = cfg.modem, cfg.replay, cfg.train
    assert cfg.env.fixed_length  # the paper's protocol for MoDem
    assert not modem_config(**{"env.fixed_length": False}).env.fixed_length  # a flag wins
    assert (r.batch_size, t.update_after, t.update_burst) == (m.batch_size, m.seed_steps, True)
    assert r.demo_fraction_at(0) == m.demo_start
    assert r.demo_fraction_at(m.demo_decay_steps // 2) == pytest.approx(
        (m.demo_start + m.demo_end) / 2
    )
    assert r.demo_fraction_at(10 * m.demo_decay_steps) == m.demo_end
    # other methods keep a constant p_d
    sac = make_config("debug", {"env.task": "fake", "train.method": "rad+is+vc"})
    assert sac.replay.demo_fraction_at(10**6) == sac.replay.demo_fraction

    from latentnn.train import Counters, Trainer

    trainer = Trainer.__new__(Trainer)
    trainer.cfg, trainer.counters = cfg, Counters()
    owed = []
    for step in (m.seed_steps - 1, m.seed_steps, m.seed_steps + 5):
        trainer.counters.step = step
        owed.append(trainer.update_target())
    # nothing while seeding, then the seeding steps' updates at once, then 1 per step
    assert owed == [0, m.seed_steps, m.seed_steps + 5]


def test_planner_actions_are_in_bounds_and_follow_the_models_reward():
    from latentnn.agent.tdmpc import WorldModel, plan

    cfg = modem_config().modem
    torch.manual_seed(0)
    model = WorldModel((6, 28, 28), 7, (2, 2), cfg)
    # reward = action[0]: the best plan pushes the first action coordinate to +1
    with torch.no_grad():
        model.reward[-1].weight.zero_()
        model.reward[-1].bias.zero_()
    model.reward.forward = lambda x: x[:, cfg.latent_dim : cfg.latent_dim + 1]
    z0 = torch.randn(1, cfg.latent_dim)
    firsts = []
    mean = None
    for _ in range(5):
        a, mean = plan(model, z0, cfg, 0.99, 3, 0.05, mean, explore=True)
        assert a.shape == (7,) and bool((a.abs() <= 1).all())
        assert mean.shape == (3, 7)
        firsts.append(float(a[0]))
    a, _ = plan(model, z0, cfg, 0.99, 3, 0.05, None, explore=False)
    assert float(a[0]) > 0.5 and np.mean(firsts) > 0.3


@pytest.mark.parametrize("used", [True, False])
def test_only_the_action_dims_the_task_uses_are_planned_and_modelled(used):
    """The fake task (as PointMaze) moves on action dims 0-1 of 7: the planner, the
    prior and exploration leave dims 2-6 at 0, and the model ignores them."""
    from latentnn.agent.tdmpc import plan

    agent = modem_agent(modem_config(**{"modem.plan_used_actions": used}))
    model = agent.model
    assert model.action_mask.tolist() == ([1.0] * 2 + [0.0] * 5 if used else [1.0] * 7)
    z = torch.randn(4, agent.cfg.latent_dim)
    a, _ = plan(model, z[:1], agent.cfg, 0.99, 2, 0.05, None, explore=True)
    prior = model.policy(z, std=0.3)
    if used:
        assert torch.count_nonzero(a[2:]) == 0 and torch.count_nonzero(prior[:, 2:]) == 0
        assert torch.count_nonzero(a[:2]) == 2
    else:
        assert torch.count_nonzero(a[2:]) == 5
    other = torch.zeros(4, 7)
    other[:, 2:] = torch.rand(4, 5) * 2 - 1
    z_next, r = model.next(z, torch.zeros(4, 7))
    z_other, r_other = model.next(z, other)
    assert torch.equal(z_next, z_other) == used
    assert "action_mask" not in model.state_dict()  # checkpoints keep their keys


def test_behaviour_cloning_fits_the_demo_actions():
    cfg = modem_config(**{"modem.batch_size": 32})
    buf = fake_buffer(cfg, num_steps=20)
    agent = modem_agent(cfg, num_demo_steps=buf.num_demo_transitions)
    obs, act = buf.sample_steps(64, 1.0, np.random.default_rng(1), agent.frame_stack)
    assert obs.shape[1] == 12  # two frames of two cameras (MoDem's frame stack)

    def mse() -> float:
        with torch.no_grad():
            z = agent._encode(agent.model, obs[:, :, 2:30, 2:30])
            return float(((agent.model.policy(z) - act) ** 2).mean())

    before = mse()
    agent.bc_total = 150
    agent.pretrain(
        lambda n, rng: buf.sample_steps(n, 1.0, rng, agent.frame_stack), np.random.default_rng(0)
    )
    assert agent.pretrain_progress == (150, 150)
    assert mse() < 0.5 * before
    assert agent.num_updates == 0 and int(agent.model.updates) == 0  # still the BC prior


def test_world_model_loss_falls_on_a_fixed_batch_and_only_pi_learns_from_q():
    cfg = modem_config()
    agent = modem_agent(cfg)
    batch = fake_sequences(cfg, 16, cfg.modem.horizon)
    encoder_before = [p.detach().clone() for p in agent.model.encoder.parameters()]
    history = [agent.update(batch, step=10) for _ in range(60)]
    loss = [m["modem/consistency_loss"] + m["modem/reward_loss"] for m in history]
    assert np.mean(loss[-5:]) < 0.5 * np.mean(loss[:5])
    assert agent.num_updates == 60 and int(agent.model.updates) == 60
    assert int(agent.model.env_step) == 10
    assert any(
        not torch.equal(a, b) for a, b in zip(encoder_before, agent.model.encoder.parameters())
    )
    # the target network trails the online one (Polyak every 2nd update)
    online, target = agent.model.q1[0].weight, agent.target.q1[0].weight
    assert not torch.equal(online, target)
    assert float((online - target).detach().abs().max()) > 0


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_modem_trains_changes_its_model_and_resumes(tmp_path, fake_demos, mode):
    run = tmp_path / "run"
    args = train_args(
        fake_demos,
        run,
        "--train.mode",
        mode,
        "--train.log-every",
        "50",
        "--train.checkpoint-every",
        "100",
        method="modem",
    )
    assert main([*args, "--steps", "160"]) == 0
    pre = list(csv.DictReader(open(run / "pretrain.csv")))
    assert float(pre[0]["pretrain/updates"]) == 20 and float(pre[0]["pretrain/bc_loss"]) > 0
    rows = list(csv.DictReader(open(run / "modem.csv")))
    assert rows and all(np.isfinite(float(r["modem/value_loss"])) for r in rows)
    state = load_state(find_checkpoint(run))
    c = state["counters"]
    assert c["step"] == 160 and state["agent"]["bc_done"] == 20
    # seeding (40 steps) is owed at once, then one update per step
    assert state["agent"]["num_updates"] == 160
    model_before = {k: v.clone() for k, v in state["agent"]["model"].items()}
    assert main([*args, "--steps", "260", "--resume"]) == 0
    state = load_state(find_checkpoint(run))
    assert state["counters"]["step"] == 260 and state["agent"]["num_updates"] == 260
    assert state["agent"]["bc_done"] == 20  # BC is not repeated on resume
    moved = [k for k, v in state["agent"]["model"].items() if not torch.equal(v, model_before[k])]
    assert any(k.startswith("dynamics") for k in moved) and any(k.startswith("pi") for k in moved)
    evals = list(csv.DictReader(open(run / "eval.csv")))
    assert len(evals) >= 2


def test_modem_learns_the_fake_tasks_reward(tmp_path, fake_demos):
    """After 500 steps on the fake env, the world model's reward head ranks the goal
    steps of the demos above their other steps (the planner ranks plans by it). Measured
    over seeds 0-3: AUC 0.95-1.0 at 500 steps; at 300 it was 0.28-1.0."""
    from latentnn.augment import center_crop
    from latentnn.run import build_trainer

    cfg = modem_config(**{"train.steps": 500})
    trainer = build_trainer(cfg, fake_demos, tmp_path / "run", progress=False)
    trainer.run()
    agent, buf = trainer.agent, trainer.buffer
    slots = np.flatnonzero(buf.valid[: buf.num_demo_slots])
    with torch.no_grad():
        obs = torch.from_numpy(buf.stacked_obs(slots, agent.frame_stack))
        obs = center_crop(obs, cfg.env.crop_size)
        z = agent._encode(agent.model, obs)
        _, r_hat = agent.model.next(z, torch.from_numpy(buf.actions[slots]))
    goal = buf.rewards[slots] > 0
    assert goal.sum() == 5 and (~goal).sum() == 20
    # probability that a goal step outranks a non-goal step (AUC)
    auc = (r_hat[goal][:, None] > r_hat[~goal][None, :]).float().mean()
    assert float(auc) > 0.9


def test_an_async_actors_plans_follow_its_own_env_step(monkeypatch):
    """The planning horizon and std floor follow the acting step: in sync mode the
    model's env_step (the step of its last update) is that step; an async actor's model
    holds the learner's, behind by the policy lag, so the actor's own step is used."""
    import latentnn.agent.modem as modem_module
    from latentnn.agent.tdmpc import planning_horizon, std_floor

    cfg = modem_config()
    agent = modem_agent(cfg)
    seen = []

    def fake_plan(model, z, mcfg, gamma, horizon, floor, prev, explore):
        seen.append((horizon, floor))
        return torch.zeros(7), None

    monkeypatch.setattr(modem_module, "plan", fake_plan)
    s = cfg.env.image_size
    obs = np.zeros((6, s, s), np.uint8)
    with torch.no_grad():
        agent.model.updates.fill_(1)  # past the BC prior: it plans
        agent.model.env_step.fill_(0)  # the learner's step at its last update
    agent.act(obs)
    agent.acting_step = late = cfg.modem.horizon_ramp_steps  # the actor's step
    agent.act(obs)
    first, second = seen
    assert first == (planning_horizon(cfg.modem, 0), std_floor(cfg.modem, 0))
    assert second == (planning_horizon(cfg.modem, late), std_floor(cfg.modem, late))
    assert second != first
