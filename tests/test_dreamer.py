"""Method ``dreamerv2``: its settings, lambda-returns on known answers, imagination shapes,
the world-model loss falling on a fixed batch, a filtered acting state, and training
that changes the parameters and resumes (sync and async)."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import torch

from latentnn.checkpoint import find_checkpoint, load_state
from latentnn.cli import main
from latentnn.config import make_config
from latentnn.errors import LatentnnError

from .helpers import fake_sequences, train_args


def dreamer_config(**overrides):
    return make_config("debug", {"env.task": "fake", "train.method": "dreamerv2", **overrides})


def dreamer_agent(cfg, seed=0):
    from latentnn.agent.dreamer import DreamerAgent

    torch.manual_seed(seed)
    s = cfg.env.image_size
    return DreamerAgent(cfg.dreamer, (6, s, s), 7, cfg.agent.gamma, torch.device("cpu"))


def test_dreamer_settings():
    cfg = dreamer_config()
    d = cfg.dreamer
    assert cfg.env.fixed_length  # the paper's protocol for DreamerV2
    assert cfg.replay.demo_fraction == 0.0  # demos are only the replay's initial content
    assert cfg.replay.batch_size == d.batch_size
    assert cfg.train.updates_per_step == pytest.approx(1 / d.train_every)
    with pytest.raises(LatentnnError, match="power-of-two env.image_size"):
        dreamer_config(**{"env.image_size": 48, "env.crop_size": 40})


def test_lambda_returns_known_answers():
    from latentnn.agent.dreamer import lambda_returns

    r = torch.tensor([[1.0], [2.0]])
    v = torch.tensor([[10.0], [20.0], [30.0]])
    d = torch.tensor([[0.5], [0.5]])
    # lam = 1: discounted Monte Carlo to the bootstrap v_2
    assert lambda_returns(r, v, d, 1.0).flatten().tolist() == [1 + 0.5 * (2 + 0.5 * 30), 2 + 15]
    # lam = 0: one-step TD targets
    assert lambda_returns(r, v, d, 0.0).flatten().tolist() == [1 + 0.5 * 20, 2 + 0.5 * 30]
    # in between: R_1 = 2 + 0.5 * 30 = 17; R_0 = 1 + 0.5 * (0.5 * 20 + 0.5 * 17)
    assert lambda_returns(r, v, d, 0.5).flatten().tolist() == [1 + 0.5 * (10 + 8.5), 17.0]


def test_imagination_rollout_shapes():
    cfg = dreamer_config()
    agent = dreamer_agent(cfg)
    d = cfg.dreamer
    h, z = agent.model.rssm.initial(12, torch.device("cpu"))
    feat, logp = agent.imagine(h, z)
    f = d.deter_dim + d.stoch_dim * d.classes
    assert feat.shape == (d.imag_horizon + 1, 12, f) and logp.shape == (d.imag_horizon, 12)
    # each latent is one-hot per categorical
    z_part = feat[1:, :, d.deter_dim :].reshape(-1, d.stoch_dim, d.classes)
    z_part = z_part.detach()
    assert ((z_part - z_part.round()).abs() < 1e-5).all()  # straight-through: values of 0/1
    assert (z_part.round().sum(-1) == 1).all()


def test_world_model_loss_falls_on_a_fixed_batch():
    cfg = dreamer_config()
    agent = dreamer_agent(cfg)
    batch = fake_sequences(cfg, 8, cfg.dreamer.seq_len)
    before = [p.detach().clone() for p in agent.actor.parameters()]
    history = [agent.update(batch, 0) for _ in range(60)]
    image = [m["dreamer/image_loss"] for m in history]
    assert np.mean(image[-5:]) < 0.7 * np.mean(image[:5])  # lr 3e-4: ~0.56 after 60
    assert all(np.isfinite(m["dreamer/actor_loss"]) for m in history)
    assert any(not torch.equal(a, b) for a, b in zip(before, agent.actor.parameters()))
    # the target critic is a copy taken every target_every updates
    assert agent.num_updates == 60 and 60 % cfg.dreamer.target_every == 0
    for p, q in zip(agent.critic.parameters(), agent.critic_target.parameters()):
        assert torch.equal(p, q)


def test_acting_filters_within_an_episode_and_resets():
    cfg = dreamer_config()
    agent = dreamer_agent(cfg)
    obs = np.random.default_rng(0).integers(0, 256, (6, 32, 32), dtype=np.uint8)
    agent.begin_episode()
    a0 = agent.act(obs, deterministic=True)
    h0 = agent._state[0].clone()
    a1 = agent.act(obs, deterministic=True)
    assert a0.shape == (7,) and np.all(np.abs(a0) <= 1) and np.all(np.abs(a1) <= 1)
    assert not torch.equal(agent._state[0], h0)  # the state carries on
    agent.begin_episode()
    agent.act(obs, deterministic=True)
    # a fresh start: the first GRU state again (z is sampled, as DreamerV2 does when acting)
    assert torch.equal(agent._state[0], h0)


@pytest.mark.parametrize("used", [True, False])
def test_only_the_action_dims_the_task_uses_are_acted_and_modelled(used):
    """The fake task moves on action dims 0-1 of 7: with ``dreamer.act_used_actions`` the
    actor chooses those two (the rest are acted as 0) and the model takes only them."""
    from latentnn.run import make_agent
    from latentnn.runtime import make_runtime

    cfg = dreamer_config(**{"dreamer.act_used_actions": used})
    torch.manual_seed(0)
    agent = make_agent(cfg, (6, 32, 32), 7, make_runtime(cfg.train))
    obs = np.random.default_rng(0).integers(0, 256, (6, 32, 32), dtype=np.uint8)
    agent.begin_episode()
    a = agent.act(obs)
    assert a.shape == (7,)
    assert np.count_nonzero(a[2:]) == (0 if used else 5) and np.count_nonzero(a[:2]) == 2
    assert agent.actor.net[-1].out_features == 2 * (2 if used else 7)
    # training batches keep 7-dim actions; the update takes what the model uses
    history = [agent.update(fake_sequences(cfg, 4, cfg.dreamer.seq_len), 0) for _ in range(2)]
    assert all(np.isfinite(m["dreamer/image_loss"]) for m in history)


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_dreamer_trains_and_resumes(tmp_path, fake_demos, mode):
    run = tmp_path / "run"
    args = train_args(
        fake_demos,
        run,
        *("--train.mode", mode, "--train.log-every", "50", "--train.checkpoint-every", "100"),
        method="dreamerv2",
    )
    assert main([*args, "--steps", "150"]) == 0
    rows = list(csv.DictReader(open(run / "dreamer.csv")))
    assert rows and all(np.isfinite(float(r["dreamer/image_loss"])) for r in rows)
    state = load_state(find_checkpoint(run))
    assert state["counters"]["step"] == 150 and state["agent"]["num_updates"] == 30
    before = {k: v.clone() for k, v in state["agent"]["actor"].items()}
    assert main([*args, "--steps", "250", "--resume"]) == 0
    state = load_state(find_checkpoint(run))
    assert state["counters"]["step"] == 250 and state["agent"]["num_updates"] == 50
    assert any(not torch.equal(v, before[k]) for k, v in state["agent"]["actor"].items())
    assert len(list(csv.DictReader(open(run / "eval.csv")))) >= 2


# ---- the actor's truncated normal (DreamerV2) -------------------------------------------
@pytest.mark.parametrize("loc, scale", [(0.0, 1.1), (0.9, 0.1), (-1.0, 0.1), (0.3, 2.1)])
def test_truncated_normal_matches_scipy(loc, scale):
    from scipy.stats import truncnorm

    from latentnn.agent.trunc_normal import TruncatedNormal

    ref = truncnorm((-1 - loc) / scale, (1 - loc) / scale, loc=loc, scale=scale)
    dist = TruncatedNormal(torch.tensor([loc]), torch.tensor([scale]))
    assert dist.entropy().item() == pytest.approx(ref.entropy(), abs=1e-5)
    grid = torch.linspace(-0.999, 0.999, 7)
    d7 = TruncatedNormal(torch.full((7,), loc), torch.full((7,), scale))
    np.testing.assert_allclose(d7.log_prob(grid).numpy(), ref.logpdf(grid.numpy()), atol=1e-4)
    torch.manual_seed(0)
    big = TruncatedNormal(torch.full((20_000,), loc), torch.full((20_000,), scale))
    x = big.rsample()
    assert x.min() > -1 and x.max() < 1  # kept inside the bounds
    assert x.mean().item() == pytest.approx(ref.mean(), abs=4 * ref.std() / 20_000**0.5)
    assert x.std().item() == pytest.approx(ref.std(), rel=0.03)


def test_truncated_normal_sample_gradients_are_those_of_its_moments():
    from scipy.stats import truncnorm

    from latentnn.agent.trunc_normal import TruncatedNormal

    def moment(loc, scale, k):  # E[x^k] of the truncated normal, by scipy
        return truncnorm.moment(k, (-1 - loc) / scale, (1 - loc) / scale, loc=loc, scale=scale)

    n, h, loc0, scale0 = 200_000, 1e-4, 0.2, 0.7
    for k, wrt in ((1, "loc"), (2, "scale")):
        loc = torch.full((n,), loc0, requires_grad=True)
        scale = torch.full((n,), scale0, requires_grad=True)
        torch.manual_seed(k)
        TruncatedNormal(loc, scale).rsample().pow(k).mean().backward()
        got = (loc if wrt == "loc" else scale).grad.sum().item()
        if wrt == "loc":
            want = (moment(loc0 + h, scale0, k) - moment(loc0 - h, scale0, k)) / (2 * h)
        else:
            want = (moment(loc0, scale0 + h, k) - moment(loc0, scale0 - h, k)) / (2 * h)
        assert got == pytest.approx(want, abs=0.01), (k, wrt)


def test_dreamer_actor_dists_start_as_dreamerv2_and_dreamerv1_do():
    from latentnn.agent.dreamer import Actor

    torch.manual_seed(0)
    feat = torch.randn(2048, 8)
    trunc, tanh = Actor(8, 2, 16), Actor(8, 2, 16, "tanh_normal")
    a, entropy = trunc(feat)
    assert a.shape == (2048, 2) and a.abs().max() < 1
    # std 2 sigmoid(~0) + 0.1 ~ 1.1 on [-1, 1]: close to uniform (log 2 = 0.69 nats a dim)
    assert 0.5 < entropy.mean().item() / 2 < 0.69
    assert a.abs().mean().item() == pytest.approx(0.5, abs=0.08)  # spread over the range
    mode, zero = trunc(feat, deterministic=True)
    assert torch.equal(zero, torch.zeros(2048)) and mode.abs().max() < 1
    b, _ = tanh(feat)
    assert (b.abs() > 0.95).float().mean() > 0.5  # std 5 before the tanh: mostly at the bounds
    with pytest.raises(ValueError, match="actor dist must be one of"):
        Actor(8, 2, 16, "beta")
    with pytest.raises(LatentnnError, match="dreamer.actor_dist must be"):
        dreamer_config(**{"dreamer.actor_dist": "beta"})
