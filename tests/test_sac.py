import copy

import numpy as np
import pytest
import torch

from latentnn.augment import center_crop, random_crop
from tests.helpers import debug_config, fake_buffer, make_agent


def params(module):
    return [p.detach().clone() for p in module.parameters()]


def test_random_crop_is_a_window_of_the_input():
    x = torch.arange(2 * 3 * 10 * 10).reshape(2, 3, 10, 10)
    out = random_crop(x, 6, torch.Generator().manual_seed(1))
    assert out.shape == (2, 3, 6, 6)
    for i in range(2):
        top, left = divmod(int(out[i, 0, 0, 0] - x[i, 0, 0, 0]), 10)
        assert torch.equal(out[i], x[i, :, top : top + 6, left : left + 6])
    assert torch.equal(center_crop(x, 6), x[..., 2:8, 2:8])
    # channels_last output: the same windows, already in the encoder's layout
    nhwc = random_crop(x, 6, torch.Generator().manual_seed(1), memory_format=torch.channels_last)
    assert nhwc.is_contiguous(memory_format=torch.channels_last)
    assert torch.equal(nhwc, out)


def test_td_targets_within_clip_bounds(rng):
    cfg = debug_config(**{"train.method": "rad+is+vc"})
    agent = make_agent(cfg)
    lo, hi = agent.value_bounds
    assert (lo, hi) == pytest.approx((-100.0, 100.0))
    # make the target critic wildly optimistic and pessimistic
    for bias in (1e4, -1e4):
        for head in (agent.critic_target.q1, agent.critic_target.q2):
            head[-1].bias.data.fill_(bias)
        feat = torch.randn(64, cfg.agent.feature_dim)
        reward = torch.from_numpy(rng.choice([-1.0, 100.0], 64).astype(np.float32))
        term = (reward > 0).float()
        target = agent.td_target(reward, term, feat)
        assert target.min() >= lo and target.max() <= hi
        # terminal transitions do not bootstrap
        assert torch.allclose(target[term.bool()], reward[term.bool()])
    # without value clipping (rad / rad+is) the same targets leave the range
    unclipped = make_agent(debug_config(**{"train.method": "rad+is"}))
    assert unclipped.value_bounds is None


def test_one_update_changes_nets_and_moves_targets_by_tau(rng):
    cfg = debug_config()
    agent = make_agent(cfg)
    buf = fake_buffer(cfg)
    before = {n: params(getattr(agent, n)) for n in ("encoder", "actor", "critic")}
    targets = {"critic": "critic_target", "encoder": "encoder_target"}
    target_before = {n: params(getattr(agent, t)) for n, t in targets.items()}
    metrics = agent.update(buf.sample(16, 0.15, rng), step=1)
    for name, old in before.items():
        new = params(getattr(agent, name))
        assert any(not torch.equal(a, b) for a, b in zip(old, new)), f"{name} did not change"
    taus = {"critic": cfg.agent.critic_tau, "encoder": cfg.agent.encoder_tau}
    for name, target in targets.items():
        online = params(getattr(agent, name))
        for tb, ta, p in zip(target_before[name], params(getattr(agent, target)), online):
            assert torch.allclose(ta, tb + taus[name] * (p - tb), atol=1e-6)
    assert {"critic_loss", "actor_loss", "alpha", "entropy", "q_demo", "q_online"} <= set(metrics)


def test_critic_layernorm_normalises_hidden_units_and_trains(rng):
    cfg = debug_config(**{"agent.critic_layernorm": True})
    agent = make_agent(cfg)
    q1 = agent.critic.q1
    norms = [m for m in q1 if isinstance(m, torch.nn.LayerNorm)]
    assert len(norms) == 2 and all(m.normalized_shape == (cfg.agent.hidden_dim,) for m in norms)
    # before each ReLU every row has zero mean and unit variance (affine at its init)
    x = 5 + 3 * torch.randn(8, q1[0].in_features)
    pre_relu = q1[:2](x)
    assert torch.allclose(pre_relu.mean(-1), torch.zeros(8), atol=1e-5)
    assert torch.allclose(pre_relu.var(-1, unbiased=False), torch.ones(8), atol=1e-3)
    before = params(agent.critic)
    agent.update(fake_buffer(cfg).sample(16, 0.15, rng), step=1)
    assert any(not torch.equal(a, b) for a, b in zip(before, params(agent.critic)))
    # the default keeps the paper's plain MLP heads
    plain = make_agent(debug_config()).critic.q1
    assert not any(isinstance(m, torch.nn.LayerNorm) for m in plain)


def test_td_target_uses_the_target_encoder(rng):
    agent = make_agent(debug_config())
    batch = fake_buffer(debug_config()).sample(16, 0.15, rng)
    with torch.no_grad():  # move the online encoder far from its target
        for p in agent.encoder.parameters():
            p.add_(torch.randn_like(p))
    outputs, seen = [], []
    agent.encoder_target.register_forward_hook(lambda m, i, out: outputs.append(out))
    agent.td_target = lambda r, d, feat, discount=None: seen.append(feat) or r
    agent.update(batch, step=0)
    assert len(outputs) == 1 and torch.equal(seen[0], outputs[0].float())
    assert seen[0].abs().max() <= 1.0  # tanh-bounded features


def test_actor_loss_does_not_train_encoder(rng):
    cfg = debug_config()
    agent = make_agent(cfg)
    feat = agent.encoder(torch.zeros(4, 6, cfg.env.crop_size, cfg.env.crop_size, dtype=torch.uint8))
    agent.encoder.zero_grad()
    agent._update_actor(feat.detach())
    assert all(p.grad is None for p in agent.encoder.parameters())


def test_same_seed_same_parameters(rng):
    cfg = debug_config()
    buf = fake_buffer(cfg)
    results = []
    for _ in range(2):
        agent = make_agent(cfg, seed=3)
        torch.manual_seed(3)
        r = np.random.default_rng(5)
        for i in range(5):
            agent.update(buf.sample(16, 0.15, r), i)
        results.append(params(agent.actor) + params(agent.critic) + params(agent.encoder))
    assert all(torch.equal(a, b) for a, b in zip(*results))


def test_encoder_blocks_give_the_same_step_as_one_pass(rng):
    """The critic loss back-propagated block by block sums to the whole batch's gradient."""
    cfg = debug_config()
    batch = fake_buffer(cfg).sample(32, 0.15, rng)
    results = {}
    for chunk in (32, 5):  # one block; blocks of 5 rows (the last one of 2)
        cfg.agent.encoder_chunk = chunk
        agent = make_agent(cfg, seed=2)
        torch.manual_seed(4)  # same crops
        metrics = agent.update(batch, step=0)
        results[chunk] = (metrics, params(agent.encoder) + params(agent.critic))
    (m1, p1), (m5, p5) = results[32], results[5]
    assert len(make_agent(cfg).encoder_blocks(32)) == 7
    assert m5["critic_loss"] == pytest.approx(m1["critic_loss"], rel=1e-5)
    assert m5["q_mean"] == pytest.approx(m1["q_mean"], rel=1e-5, abs=1e-6)
    assert all(torch.allclose(a, b, atol=1e-6) for a, b in zip(p1, p5))
    # the step moved the parameters, so the match is not trivial
    fresh = params(make_agent(cfg, seed=2).encoder)
    assert any(not torch.equal(a, b) for a, b in zip(fresh, p5))


def test_fast_path_losses_match_fp32(rng):
    cfg = debug_config(**{"replay.batch_size": 64})
    buf = fake_buffer(cfg)
    batch = buf.sample(64, 0.15, rng)
    ref = make_agent(cfg, seed=1)
    fast = make_agent(cfg, seed=1, autocast_dtype=torch.bfloat16, channels_last=True)
    fast.encoder.load_state_dict(ref.encoder.state_dict())
    losses = []
    for agent in (ref, fast):
        torch.manual_seed(0)  # same crops, same policy noise
        losses.append(copy.deepcopy(agent).update(batch, 0))
    for key in ("critic_loss", "actor_loss", "q_mean"):
        a, b = losses[0][key], losses[1][key]
        assert abs(a - b) <= 0.05 * abs(a) + 0.05, (key, a, b)


def test_cpu_runtime_keeps_channels_last_and_takes_bf16_only_where_native(monkeypatch):
    import latentnn.runtime as rt
    from latentnn.config import TrainConfig

    threads = torch.get_num_threads()
    try:
        for native, dtype in ((True, torch.bfloat16), (False, None)):
            monkeypatch.setattr(rt, "cpu_supports_bf16", lambda native=native: native)
            run = rt.make_runtime(TrainConfig(device="cpu", num_threads=1))
            assert (run.autocast_dtype, run.channels_last) == (dtype, True)
            off = rt.make_runtime(TrainConfig(device="cpu", num_threads=1, fast_cpu=False))
            assert (off.autocast_dtype, off.channels_last) == (None, False)
    finally:
        torch.set_num_threads(threads)


@pytest.mark.parametrize(
    "avx512_bf16, amx, native",
    [(False, False, False), (True, False, True), (False, True, True), (True, True, True)],
)
def test_bf16_counts_as_native_only_with_avx512_bf16_or_amx(monkeypatch, avx512_bf16, amx, native):
    """oneDNN says bf16 is supported on plain AVX-512 too, where it is emulated and slower
    than fp32: that answer must not decide."""
    import latentnn.runtime as rt

    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: avx512_bf16)
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: amx)
    monkeypatch.setattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: True, raising=False)
    assert rt.cpu_supports_bf16() is native
    assert rt.cpu_autocast_dtype() == (torch.bfloat16 if native else None)


def test_act_is_bounded_and_deterministic_when_asked():
    cfg = debug_config()
    agent = make_agent(cfg)
    obs = np.random.default_rng(0).integers(0, 255, (6, 32, 32), dtype=np.uint8)
    a1, a2 = agent.act(obs, deterministic=True), agent.act(obs, deterministic=True)
    assert a1.shape == (7,) and np.all(np.abs(a1) <= 1) and np.array_equal(a1, a2)
    assert not np.array_equal(agent.act(obs), agent.act(obs))


def test_bf16_heads_keep_fp32_outputs():
    from latentnn.agent.networks import Critic

    critic = Critic(16, 7, 32)
    feat, action = torch.randn(4, 16), torch.rand(4, 7)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        q1, _ = critic(feat, action)
        hidden = critic.q1[0](torch.cat([feat, action], -1))
    assert hidden.dtype == torch.bfloat16  # the hidden layers do run in bf16
    assert q1.dtype == torch.float32
    # the output layer itself computed in fp32: it matches an fp32 pass on its input
    x = critic.q1[:-1](torch.cat([feat, action], -1).bfloat16().float())
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = critic.q1[-1](x.bfloat16())
    ref = torch.nn.functional.linear(x.bfloat16().float(), critic.q1[-1].weight, critic.q1[-1].bias)
    assert out.dtype == torch.float32 and torch.allclose(out, ref)


def test_eval_average_follows_the_actor_by_tau_and_evaluations_act_with_it(rng):
    tau = 0.25
    cfg = debug_config(**{"agent.eval_average_tau": tau, "agent.actor_update_every": 1})
    agent = make_agent(cfg)
    buf = fake_buffer(cfg)
    assert set(agent.acting_modules()) == {"encoder", "actor", "eval_encoder", "eval_actor"}
    obs = buf.frames[0]
    before_any = agent.act(obs, deterministic=True)
    with torch.no_grad():  # before any update: the online pair acts
        next(agent.eval_actor.parameters()).add_(1.0)
    assert np.array_equal(agent.act(obs, deterministic=True), before_any)
    agent.update(buf.sample(16, 0.15, rng), step=1)  # the first actor update: a copy
    for n in ("encoder", "actor"):
        for a, p in zip(params(getattr(agent, f"eval_{n}")), params(getattr(agent, n))):
            assert torch.equal(a, p)
    avg_before = {n: params(getattr(agent, f"eval_{n}")) for n in ("encoder", "actor")}
    agent.update(buf.sample(16, 0.15, rng), step=2)
    for n, before in avg_before.items():  # avg <- avg + tau (online - avg), per actor update
        online, avg = params(getattr(agent, n)), params(getattr(agent, f"eval_{n}"))
        for b, a, p in zip(before, avg, online):
            assert torch.allclose(a, b + tau * (p - b), atol=1e-6)
        assert any(not torch.equal(a, p) for a, p in zip(avg, online))
    x = center_crop(torch.as_tensor(obs)[None], cfg.env.crop_size)
    with torch.no_grad():
        expect = agent.eval_actor(agent.eval_encoder(x), deterministic=True)[0][0].numpy()
        online = agent.actor(agent.encoder(x), deterministic=True)[0][0].numpy()
    assert np.allclose(agent.act(obs, deterministic=True), expect, atol=1e-6)
    assert not np.allclose(expect, online, atol=1e-4)  # the online pair acts otherwise
    # checkpointed with the agent
    other = make_agent(cfg, seed=1)
    other.load_state_dict(copy.deepcopy(agent.state_dict()))
    for a, b in zip(params(other.eval_actor), params(agent.eval_actor)):
        assert torch.equal(a, b)
    # off by default: no averaged copies, evaluations act with the online networks
    assert make_agent(debug_config()).eval_actor is None


def test_the_actor_process_acts_with_the_averaged_pair_it_pulls(rng):
    """An async actor builds its own agent and only copies weights: after
    ``pull_weights`` its averaged evaluations are the learner's (its update count follows
    the version), its online acts the learner's online ones."""
    import multiprocessing as mp

    from latentnn.parallel.actor import pull_weights
    from latentnn.parallel.weights import WeightBoard
    from latentnn.train import averaged_policy

    cfg = debug_config(**{"agent.eval_average_tau": 0.25, "agent.actor_update_every": 1})
    learner, actor = make_agent(cfg), make_agent(cfg, seed=1)
    learner.eval_averaged = actor.eval_averaged = False  # train.eval_average_beside
    buf = fake_buffer(cfg)
    for step in range(3):
        learner.update(buf.sample(16, 0.15, rng), step=step)
    board = WeightBoard(learner.acting_modules(), mp.get_context("spawn"))
    board.publish(learner.acting_modules(), learner.num_updates)
    nets = actor.acting_modules()
    assert pull_weights(board, nets, actor, -1, 10) == learner.num_updates == actor.num_updates
    obs = buf.frames[0]
    acts = {}  # (averaged, online) deterministic action of each side
    for name, agent in (("learner", learner), ("actor", actor)):
        with averaged_policy(agent):
            averaged = agent.act(obs, deterministic=True)
        acts[name] = averaged, agent.act(obs, deterministic=True)
    assert np.allclose(acts["actor"][0], acts["learner"][0], atol=1e-6)
    assert np.allclose(acts["actor"][1], acts["learner"][1], atol=1e-6)
    assert not np.allclose(*acts["actor"], atol=1e-4)  # the two pairs act differently


@pytest.mark.parametrize("used", [True, False])
def test_sac_acts_and_learns_in_the_action_dims_the_task_uses(rng, used):
    """The fake task (like PointMaze) moves on action dims 0-1 of 7: with
    ``agent.act_used_actions`` the actor chooses those two (the env gets 0 in the rest),
    the critic sees only them and the entropy target is -2; without, all 7 and -7."""
    from latentnn.run import make_agent as run_make_agent
    from latentnn.runtime import make_runtime

    cfg = debug_config(**{"agent.act_used_actions": used})
    s = cfg.env.image_size
    torch.manual_seed(0)
    agent = run_make_agent(cfg, (6, s, s), 7, make_runtime(cfg.train))
    k = 2 if used else 7
    assert agent.target_entropy == -k
    assert agent.actor.net[-1].out_features == 2 * k
    obs = rng.integers(0, 256, (6, s, s), dtype=np.uint8)
    for deterministic in (False, True):
        a = agent.act(obs, deterministic=deterministic)
        assert a.shape == (7,) and np.count_nonzero(a[:2]) == 2
        assert np.count_nonzero(a[2:]) == (0 if used else 5)
    # replay keeps 7-dim actions; what the ignored dims hold does not change the TD
    # targets or the Q values (and so the critic loss) when only the used dims count
    batch = fake_buffer(cfg).sample(16, 0.15, rng)
    noisy = copy.copy(batch)
    noisy.action = batch.action.clone()
    noisy.action[:, 2:] = torch.rand_like(batch.action[:, 2:]) * 2 - 1
    losses = []
    for b in (batch, noisy):
        twin = copy.deepcopy(agent)
        torch.manual_seed(1)
        losses.append(twin.update(b, step=1)["critic_loss"])
    assert (losses[0] == losses[1]) is used
