"""Latent model, its trainer, the ADM demo index and the exploration reward."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch import nn

from latentnn.config import ExploreConfig, make_config
from latentnn.demos.collect import rollout
from latentnn.demos.episode import Episode
from latentnn.demos.scripted import FakeGoalPolicy
from latentnn.envs.fake import FakeImageEnv
from latentnn.explore import ExplorationReward, FrameFingerprint, dense_reward
from latentnn.latent.metric import DemoIndex, distance
from latentnn.latent.model import (
    LatentModel,
    apply_transition,
    kl_diag,
    kl_full_diag,
    kl_lowrank_diag,
    kl_std_normal,
    predicted_cov,
    squared_error,
    transition_matrix,
    upsample_conv,
)
from latentnn.latent.trainer import STOP_REASONS, ModelTrainer, plateau_can_stop
from latentnn.replay import Batch, ReplayBuffer

torch.set_num_threads(1)


# ---- helpers -----------------------------------------------------------------
def random_policy(rng):
    return lambda obs, info: rng.uniform(-1, 1, 7).astype(np.float32)


@pytest.fixture(scope="module")
def fake_data():
    cfg = make_config("debug", {"env.task": "fake"})
    env = FakeImageEnv(image_size=cfg.env.image_size, max_steps=20, seed=0)
    rng = np.random.default_rng(0)
    demos = [rollout(env, FakeGoalPolicy(rng), seed=s) for s in range(3)]
    online = [rollout(env, random_policy(rng), seed=10 + s) for s in range(6)]
    return cfg, demos, online


def make_buffer(demos, online, capacity=2000):
    buf = ReplayBuffer(demos[0].obs.shape[1:], 7, capacity, demos=demos)
    for ep in online:
        buf.start_episode(ep.obs[0])
        for t in range(ep.length):
            buf.add(ep.actions[t], ep.rewards[t], ep.obs[t + 1], ep.terminated[t])
    return buf


def make_model(cfg, seed=0):
    torch.manual_seed(seed)
    s = cfg.env.image_size
    return LatentModel(cfg.latent, (6, s, s), cfg.env.crop_size, 7)


# ---- closed-form KLs -----------------------------------------------------------
def mc_kl(p: torch.distributions.Distribution, q: torch.distributions.Distribution, n=200_000):
    torch.manual_seed(0)
    x = p.sample((n,))
    return (p.log_prob(x) - q.log_prob(x)).mean(0)


def diag_normal(mu, log_std):
    return torch.distributions.Independent(torch.distributions.Normal(mu, log_std.exp()), 1)


def test_kl_diag_and_std_normal_match_monte_carlo():
    g = torch.Generator().manual_seed(1)
    mu1, mu2 = torch.randn(3, 4, generator=g), torch.randn(3, 4, generator=g)
    ls1, ls2 = 0.3 * torch.randn(3, 4, generator=g), 0.3 * torch.randn(3, 4, generator=g)
    p, q = diag_normal(mu1, ls1), diag_normal(mu2, ls2)
    mc = mc_kl(p, q)
    assert torch.allclose(kl_diag(mu1, ls1, mu2, ls2), mc, atol=0.03, rtol=0.02)
    # exact against torch's own closed form too
    assert torch.allclose(kl_diag(mu1, ls1, mu2, ls2), torch.distributions.kl_divergence(p, q))
    prior = diag_normal(torch.zeros(3, 4), torch.zeros(3, 4))
    assert torch.allclose(kl_std_normal(mu1, ls1), mc_kl(p, prior), atol=0.03, rtol=0.02)


def test_kl_full_vs_diag_low_rank_matches_monte_carlo_and_reference():
    g = torch.Generator().manual_seed(2)
    b, d = 4, 5
    m1, mu2 = torch.randn(b, d, generator=g), torch.randn(b, d, generator=g)
    ls1, ls2 = 0.3 * torch.randn(b, d, generator=g), 0.3 * torch.randn(b, d, generator=g)
    u, v = 0.5 * torch.randn(b, d, generator=g), 0.5 * torch.randn(b, d, generator=g)
    cov1 = predicted_cov(u, v, ls1)
    closed = kl_lowrank_diag(m1, ls1, u, v, mu2, ls2)
    reference = kl_full_diag(m1, cov1, mu2, ls2)
    assert torch.allclose(closed, reference, rtol=1e-4, atol=1e-4)
    p = torch.distributions.MultivariateNormal(m1.double(), cov1.double())
    q = torch.distributions.MultivariateNormal(
        mu2.double(), torch.diag_embed(torch.exp(2 * ls2.double()))
    )
    assert torch.allclose(closed.double(), torch.distributions.kl_divergence(p, q), rtol=1e-4)
    mc = mc_kl(p, q)
    assert torch.allclose(closed.double(), mc, atol=0.05, rtol=0.03)
    assert (closed > 0).all()


def test_transition_matrix_and_predicted_cov_hand_case():
    u = torch.tensor([[1.0, 0.0]])
    v = torch.tensor([[0.0, 2.0]])
    a = transition_matrix(u, v)
    assert a.shape == (1, 2, 2)
    assert torch.equal(a[0], torch.tensor([[1.0, 2.0], [0.0, 1.0]]))
    log_std = torch.log(torch.tensor([[1.0, 2.0]]))  # Sigma = diag(1, 4)
    cov = predicted_cov(u, v, log_std)
    assert cov.shape == (1, 2, 2)
    assert torch.allclose(cov[0], torch.tensor([[17.0, 8.0], [8.0, 4.0]]))
    # A z + B a + c without forming A: [1+2, 1] + [3, 0] + [0, 1]
    z = torch.tensor([[1.0, 1.0]])
    bmat = torch.tensor([[[1.0], [0.0]]])
    out = apply_transition(z, u, v, bmat, torch.tensor([[0.0, 1.0]]), torch.tensor([[3.0]]))
    assert torch.equal(out, torch.tensor([[6.0, 2.0]]))
    # det(A Sigma A^T) = (1 + v.u)^2 det(Sigma) is what the closed-form KL uses
    kl_same = kl_lowrank_diag(
        torch.zeros(1, 2),
        log_std,
        u,
        v,
        torch.zeros(1, 2),
        0.5 * torch.log(torch.tensor([[17.0, 4.0]])),
    )
    # q has the same marginal variances as p, so KL = 0.5 (log det diag - log det full)
    assert torch.allclose(kl_same, 0.5 * (torch.log(torch.tensor(68.0)) - math.log(4.0)))


@pytest.mark.parametrize("channels_last", [False, True])
def test_upsample_conv_equals_upsampling_then_the_conv(channels_last):
    torch.manual_seed(0)
    conv = nn.Conv2d(5, 3, 3, padding=1)
    x = torch.randn(2, 5, 4, 6)
    if channels_last:
        x = x.contiguous(memory_format=torch.channels_last)
    x.requires_grad_(True)
    ref = conv(torch.nn.functional.interpolate(x, scale_factor=2, mode="nearest"))
    target = torch.randn_like(ref)
    grads_ref = torch.autograd.grad((ref * target).sum(), (x, conv.weight, conv.bias))
    out = upsample_conv(x, conv)
    grads = torch.autograd.grad((out * target).sum(), (x, conv.weight, conv.bias))
    assert out.shape == (2, 3, 8, 12)
    assert torch.allclose(out, ref, atol=1e-5)
    for g, g_ref in zip(grads, grads_ref):
        assert torch.allclose(g, g_ref, atol=1e-4)
    with pytest.raises(ValueError, match="3x3 conv"):
        upsample_conv(x, nn.Conv2d(5, 3, 3, padding=0))


@pytest.mark.parametrize("channels_last", [False, True])
def test_squared_error_matches_autograd_on_uint8_frames(channels_last):
    torch.manual_seed(0)
    pred = torch.rand(3, 6, 8, 10)
    frames = torch.randint(0, 256, (3, 6, 8, 10), dtype=torch.uint8)
    if channels_last:
        pred = pred.contiguous(memory_format=torch.channels_last)
        frames = frames.contiguous(memory_format=torch.channels_last)
    pred.requires_grad_(True)
    weights = torch.tensor([1.0, -2.0, 0.5])
    ref = (pred - frames.float() / 255).pow(2).sum((1, 2, 3))
    (g_ref,) = torch.autograd.grad((weights * ref).sum(), pred)
    out = squared_error(pred, frames, 1 / 255)
    (g,) = torch.autograd.grad((weights * out).sum(), pred)
    assert out.shape == (3,)
    assert torch.allclose(out, ref, rtol=1e-5)
    assert torch.allclose(g, g_ref, atol=1e-6)
    # a float target that needs a gradient gets minus the prediction's
    target = torch.rand(3, 6, 8, 10, requires_grad=True)
    g_pred, g_target = torch.autograd.grad(squared_error(pred, target).sum(), (pred, target))
    assert torch.allclose(g_target, -g_pred)


# ---- model -----------------------------------------------------------------------
def test_model_shapes(fake_data):
    cfg, demos, _ = fake_data
    model = make_model(cfg)
    s, c = cfg.env.image_size, cfg.env.crop_size
    x = torch.rand(5, 6, c, c)
    mu, log_std = model.encode(x)
    assert mu.shape == log_std.shape == (5, cfg.latent.latent_dim)
    assert model.decoder(mu).shape == (5, 6, s, s)  # the full, un-cropped image
    u, v, b, cc = model.dynamics(mu)
    assert u.shape == v.shape == cc.shape == (5, cfg.latent.latent_dim)
    assert b.shape == (5, cfg.latent.latent_dim, 7)
    emb = model.embed(torch.from_numpy(demos[0].obs))
    assert emb.shape == (demos[0].length + 1, cfg.latent.latent_dim)


def test_model_loss_falls_on_fake_env(fake_data):
    cfg, demos, online = fake_data
    buf = make_buffer(demos, online)
    model = make_model(cfg)
    trainer = ModelTrainer(model, cfg.latent)
    rng = np.random.default_rng(0)
    slots = np.flatnonzero(buf.valid)
    before = trainer.evaluate(buf, slots)
    for _ in range(50):
        metrics = trainer.update(buf, slots[rng.integers(0, len(slots), 16)])
    after = trainer.evaluate(buf, slots)
    assert after < 0.5 * before
    assert set(metrics) >= {"loss", "recon_loss", "next_recon_loss", "kl_loss", "dynamics_kl"}
    total = metrics["recon_loss"] + metrics["next_recon_loss"] + metrics["kl_loss"]
    assert metrics["loss"] == pytest.approx(
        total + cfg.latent.dynamics_weight * metrics["dynamics_kl"], rel=1e-4
    )


def test_plain_vae_has_no_dynamics_terms(fake_data):
    cfg, demos, _ = fake_data
    cfg.latent.dynamics_weight = 0.0
    cfg.latent.next_recon_weight = 0.0
    try:
        model = make_model(cfg)
        obs = torch.from_numpy(demos[0].obs[:-1])
        nxt = torch.from_numpy(demos[0].obs[1:])
        loss, metrics = model.loss(obs, torch.from_numpy(demos[0].actions), nxt)
        assert "dynamics_kl" not in metrics
        assert metrics["loss"] == pytest.approx(
            metrics["recon_loss"] + metrics["kl_loss"], rel=1e-5
        )
        loss.backward()
        assert all(p.grad is None for p in model.dynamics.parameters())
    finally:
        cfg.latent.dynamics_weight = 1.0
        cfg.latent.next_recon_weight = 1.0


def test_loss_is_deterministic_given_generator(fake_data):
    cfg, demos, _ = fake_data
    model = make_model(cfg)
    obs, nxt = torch.from_numpy(demos[0].obs[:-1]), torch.from_numpy(demos[0].obs[1:])
    act = torch.from_numpy(demos[0].actions)
    l1, _ = model.loss(obs, act, nxt, torch.Generator().manual_seed(3))
    l2, _ = model.loss(obs, act, nxt, torch.Generator().manual_seed(3))
    l3, _ = model.loss(obs, act, nxt, torch.Generator().manual_seed(4))
    assert l1.item() == l2.item() != l3.item()


# ---- trainer stopping rule ---------------------------------------------------------
class ScriptedLossModel(nn.Module):
    """Stands in for LatentModel: the loss is ``value(n)`` after n training calls."""

    def __init__(self, value) -> None:
        super().__init__()
        self.w = nn.Parameter(torch.zeros(1))
        self.value = value
        self.calls = 0

    def loss(self, obs, action, next_obs, generator=None, kl_weight=1.0):
        if self.training:
            self.calls += 1
        v = self.value(self.calls)
        return self.w.sum() * 0 + v, {"loss": v, "recon_loss": v}


def trainer_cfg(**kw):
    cfg = make_config("debug", {"env.task": "fake"}).latent
    cfg.min_updates, cfg.eval_every, cfg.patience, cfg.max_updates = 20, 10, 3, 60
    for k, val in kw.items():
        setattr(cfg, k, val)
    return cfg


def test_trainer_stops_on_plateau(fake_data):
    _, demos, online = fake_data
    buf = make_buffer(demos, online)
    cfg = trainer_cfg(max_updates=1000)
    trainer = ModelTrainer(ScriptedLossModel(lambda n: 5.0), cfg, channels_last=False)
    m = trainer.fit(buf, np.random.default_rng(0))
    # evals at 10 (best), 20, 30, 40 (3 misses, >= min_updates) -> stop at 40
    assert m["model/updates"] == 40
    assert trainer.last_stop_reason == "plateau"
    assert STOP_REASONS[int(m["model/stop_reason"])] == "plateau"
    assert m["model/val_loss"] == 5.0


def test_trainer_plateau_waits_for_min_updates(fake_data):
    _, demos, online = fake_data
    buf = make_buffer(demos, online)
    trainer = ModelTrainer(
        ScriptedLossModel(lambda n: 5.0), trainer_cfg(min_updates=55), channels_last=False
    )
    m = trainer.fit(buf, np.random.default_rng(0))
    assert m["model/updates"] == 60  # misses pile up, but the first allowed eval is at 60
    assert trainer.last_stop_reason == "plateau"


@pytest.mark.parametrize(
    "max_updates, at",
    [(25, [25]), (30, [30]), (40, [10, 20, 30, 40]), (45, [10, 20, 30, 40])],
)
def test_held_out_loss_only_where_the_plateau_rule_can_stop_a_phase(fake_data, max_updates, at):
    """Evaluations every 10 updates, patience 3: a plateau needs 4 evaluations, so a phase
    of 25 or 30 updates is measured once, at its end; one of 40 or more at every 10th
    (45 stops on its plateau at 40)."""
    _, demos, online = fake_data
    buf = make_buffer(demos, online)
    model = ScriptedLossModel(lambda n: 5.0)
    trainer = ModelTrainer(model, trainer_cfg(max_updates=max_updates), channels_last=False)
    assert plateau_can_stop(trainer.cfg) == (max_updates >= 40)
    seen, evaluate = [], trainer.evaluate
    trainer.evaluate = lambda b, slots: seen.append(model.calls) or evaluate(b, slots)
    m = trainer.fit(buf, np.random.default_rng(0))
    assert seen == at and m["model/val_loss"] == 5.0
    assert m["model/updates"] == at[-1]


def test_cpu_preset_phases_cannot_plateau_and_the_paper_s_can():
    assert not plateau_can_stop(make_config("cpu", {"env.task": "lift"}).latent)
    assert plateau_can_stop(make_config("paper", {"env.task": "lift"}).latent)


def test_trainer_stops_at_max_updates(fake_data):
    _, demos, online = fake_data
    buf = make_buffer(demos, online)
    trainer = ModelTrainer(
        ScriptedLossModel(lambda n: 100 * 0.9**n), trainer_cfg(), channels_last=False
    )
    m = trainer.fit(buf, np.random.default_rng(0))
    assert m["model/updates"] == 60
    assert trainer.last_stop_reason == "max_updates"
    assert m["model/stop_reason"] == STOP_REASONS.index("max_updates")


def test_trainer_resumes_a_phase_exactly_from_its_checkpoint(fake_data):
    import copy

    cfg, demos, online = fake_data
    buf = make_buffer(demos, online)
    lcfg = trainer_cfg(max_updates=14, eval_every=4, min_updates=100, fg_weight=10.0)

    def run(resume=None, model_seed=0):
        saved = {}
        trainer = ModelTrainer(make_model(cfg, seed=model_seed), lcfg, channels_last=False)
        m = trainer.fit(
            buf,
            np.random.default_rng(7),
            checkpoint=lambda state: saved.setdefault(
                state["phase"]["updates"], copy.deepcopy(state)
            ),
            checkpoint_every=5,
            resume=resume,
        )
        return trainer, m, saved

    straight, m_straight, saved = run()
    assert sorted(saved) == [5, 10]
    assert saved[5]["total_updates"] == 5 and len(saved[5]["phase"]["window"]) == 4
    torch.manual_seed(99)  # the resumed phase must not depend on the RNGs' state before it
    resumed, m_resumed, later = run(resume=saved[5], model_seed=1)
    assert sorted(later) == [10]  # it went on from update 5
    assert resumed.total_updates == straight.total_updates == 14
    for (name, a), b in zip(
        straight.model.state_dict().items(), resumed.model.state_dict().values()
    ):
        assert torch.equal(a, b), name
    m_straight.pop("model/seconds"), m_resumed.pop("model/seconds")
    assert m_resumed == m_straight


class CountingLossModel(ScriptedLossModel):
    """ScriptedLossModel whose count of training calls is part of its state_dict, so a
    resumed phase sees the losses the uninterrupted one saw."""

    def __init__(self, value) -> None:
        super().__init__(value)
        self.register_buffer("n", torch.zeros((), dtype=torch.long))

    def loss(self, obs, action, next_obs, generator=None, kl_weight=1.0):
        if self.training:
            self.n += 1
        v = self.value(int(self.n))
        return self.w.sum() * 0 + v, {"loss": v, "recon_loss": v}


def test_trainer_resume_keeps_the_plateau_state_and_the_metric_window(fake_data):
    import copy

    _, demos, online = fake_data
    buf = make_buffer(demos, online)
    # held-out losses: 1.0 at update 4 (the best), then ever worse: misses at 8, 12, 16
    cfg = trainer_cfg(max_updates=100, eval_every=4, min_updates=0, patience=3)

    def value(n):
        return 1.0 if n <= 4 else 2.0 + 0.01 * n

    saved = {}
    trainer = ModelTrainer(CountingLossModel(value), cfg, channels_last=False)
    straight = trainer.fit(
        buf,
        np.random.default_rng(0),
        checkpoint=lambda st: saved.setdefault(st["phase"]["updates"], copy.deepcopy(st)),
        checkpoint_every=3,
    )
    assert straight["model/updates"] == 16 and trainer.last_stop_reason == "plateau"
    assert straight["model/best_val_loss"] == 1.0
    assert straight["model/train_loss"] == pytest.approx(np.mean([2.13, 2.14, 2.15, 2.16]))
    assert sorted(saved) == [3, 6, 9, 12, 15]
    straight.pop("model/seconds")
    for at, state in saved.items():  # before and after the best, between and after misses
        again = ModelTrainer(CountingLossModel(value), cfg, channels_last=False)
        m = again.fit(buf, np.random.default_rng(1), resume=state)
        m.pop("model/seconds")
        assert m == straight, at
        assert again.last_stop_reason == "plateau"


def test_trainer_split_is_held_out_and_demo_only_works(fake_data):
    cfg, demos, _ = fake_data
    buf = make_buffer(demos, [])  # only demonstrations
    trainer = ModelTrainer(make_model(cfg), cfg.latent)
    train, val = trainer.split(buf, np.random.default_rng(0))
    assert len(np.intersect1d(train, val)) == 0
    assert len(train) + len(val) == buf.num_demo_transitions
    assert len(val) == buf.num_demo_transitions // 4  # min_val capped at a quarter
    m = trainer.fit(buf, np.random.default_rng(0))
    assert cfg.latent.eval_every <= m["model/updates"] <= cfg.latent.max_updates
    assert math.isfinite(m["model/val_loss"]) and m["model/train_loss"] > 0
    assert {"model/recon_loss", "model/dynamics_kl", "model/seconds"} <= set(m)


# ---- demo index --------------------------------------------------------------------
def test_epsilon_on_hand_made_trajectories():
    demo1 = torch.tensor([[0.0, 0.0], [3.0, 4.0], [3.0, 9.0]])  # steps 5, 5
    demo2 = torch.tensor([[10.0, 10.0], [11.0, 10.0]])  # step 1; the jump 1->2 is not a step
    index = DemoIndex.from_latents([demo1, demo2])
    assert index.epsilon == pytest.approx(11 / 3)
    assert index.step.tolist() == [0, 1, 2, 0, 1]
    assert index.length.tolist() == [2, 2, 2, 1, 1]
    assert index.demo_id.tolist() == [0, 0, 0, 1, 1]
    sq = DemoIndex.from_latents([demo1, demo2], squared=True)
    assert sq.epsilon == pytest.approx(51 / 3)
    dist, t, big_t = sq.nearest(torch.tensor([[3.0, 10.0]]))
    assert dist.item() == pytest.approx(1.0) and t.item() == 2 and big_t.item() == 2


def test_demo_index_refresh_uses_current_encoder(fake_data):
    cfg, demos, _ = fake_data
    model = make_model(cfg)
    index = DemoIndex(model, demos, cfg.env.crop_size)
    obs = torch.from_numpy(np.concatenate([ep.obs for ep in demos]))
    assert torch.allclose(index.latents, model.embed(obs))
    z = index.latents
    steps = [(z[i + 1] - z[i]).norm() for i in range(len(z) - 1) if index.step[i] < index.length[i]]
    assert index.epsilon == pytest.approx(float(torch.stack(steps).mean()), rel=1e-5)
    assert len(steps) == sum(ep.length for ep in demos)
    old = index.latents.clone()
    with torch.no_grad():
        model.encoder.mlp[-1].bias.add_(1.0)
    index.refresh()
    assert not torch.allclose(old, index.latents)
    a, b = obs[:4], obs[4:8]
    d = index.distance(a, b)
    assert torch.allclose(d, (model.embed(a) - model.embed(b)).norm(dim=-1))
    assert torch.allclose(distance(model, a, a), torch.zeros(4))


def test_nearest_matches_brute_force():
    g = torch.Generator().manual_seed(0)
    demos = [torch.randn(n, 8, generator=g) for n in (300, 1, 700, 1999)]
    index = DemoIndex.from_latents(demos, chunk=512)  # several chunks
    q = torch.randn(128, 8, generator=g)
    dist, t, big_t = index.nearest(q)
    lat = torch.cat(demos).numpy().astype(np.float64)
    d2 = ((q.numpy()[:, None, :].astype(np.float64) - lat[None]) ** 2).sum(-1)
    arg = d2.argmin(1)
    np.testing.assert_array_equal(index.nearest_rows(q).numpy(), arg)
    np.testing.assert_allclose(dist.numpy(), np.sqrt(d2.min(1)), rtol=1e-5)
    np.testing.assert_array_equal(t.numpy(), index.step.numpy()[arg])
    np.testing.assert_array_equal(big_t.numpy(), index.length.numpy()[arg])
    # a query equal to a demo state finds it at distance 0
    dist0, t0, _ = index.nearest(demos[2][[5]])
    assert dist0.item() == pytest.approx(0.0, abs=1e-6) and t0.item() == 5


# ---- exploration reward ------------------------------------------------------------
class PixelLatentModel(nn.Module):
    """Stands in for LatentModel: the latent is read from pixels, z = (pix - 100) / 10."""

    crop_size = 8
    latent_dim = 2

    def __init__(self) -> None:
        super().__init__()
        self.offset = 0.0
        self.calls = 0

    def embed(self, obs_u8):
        self.calls += obs_u8.shape[0]
        return (obs_u8[:, 0, 0, :2].float() - 100) / 10 + self.offset


def latent_obs(points):
    obs = torch.zeros(len(points), 6, 8, 8, dtype=torch.uint8)
    for i, (x, y) in enumerate(points):
        obs[i, 0, 0, 0], obs[i, 0, 0, 1] = round(10 * x + 100), round(10 * y + 100)
    return obs


def make_batch(points, terminated, reward, index=None):
    n = len(points)
    nxt = latent_obs(points)
    return Batch(
        obs=torch.zeros_like(nxt),
        action=torch.zeros(n, 7),
        reward=torch.tensor(reward, dtype=torch.float32),
        next_obs=nxt,
        terminated=torch.tensor(terminated, dtype=torch.float32),
        is_demo=torch.zeros(n, dtype=torch.bool),
        index=torch.arange(n) if index is None else torch.tensor(index),
    )


LINE = torch.tensor([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.0], [4.0, 0.0]])  # T = 4


@pytest.mark.parametrize("cache", [True, False])
def test_reward_cases_exact(cache):
    cfg = ExploreConfig(alpha=0.9, bonus=1.0)
    index = DemoIndex.from_latents([LINE])
    assert index.epsilon == pytest.approx(1.0)
    hook = ExplorationReward(PixelLatentModel(), index, cfg, crop_size=8, cache=cache)
    points = [
        (2.2, 0.3),  # inside epsilon of t=2: alpha^(4-2)
        (2.0, 1.5),  # outside epsilon: nothing
        (4.0, 0.0),  # a goal (terminated) transition: nothing, even at the goal state
        (4.0, 0.1),  # close to the terminal demo state: the full r_e
        (0.0, -0.1),  # close to the earliest demo state: alpha^T
    ]
    batch = make_batch(points, [0, 0, 1, 0, 0], [-1, -1, 100, -1, -1])
    reward, m = hook(batch)
    expected = torch.tensor([-1 + 0.9**2, -1, 100, -1 + 1.0, -1 + 0.9**4])
    assert reward.dtype == torch.float32
    assert torch.allclose(reward, expected, atol=1e-6)
    assert m["explore/bonus_rate"] == pytest.approx(3 / 5)
    assert m["explore/mean_bonus"] == pytest.approx((0.81 + 1 + 0.9**4) / 5, rel=1e-5)
    assert m["explore/epsilon"] == pytest.approx(1.0)
    assert m["explore/mean_steps_to_goal"] == pytest.approx((2 + 2 + 0 + 0 + 4) / 5)


def test_dense_reward_boundary_and_squared():
    # dist == epsilon counts as close (paper: d <= epsilon)
    r, extra = dense_reward(
        torch.tensor([-1.0]),
        torch.tensor([0.0]),
        torch.tensor([1.0]),
        1.0,
        torch.tensor([3]),
        torch.tensor([5]),
        0.98,
        0.5,
    )
    assert extra.item() == pytest.approx(0.5 * 0.98**2) and r.item() == pytest.approx(
        -1 + extra.item()
    )
    # squared mode: 1.5^2 = 2.25 > mean squared step 1 -> nothing
    index = DemoIndex.from_latents([LINE], squared=True)
    hook = ExplorationReward(PixelLatentModel(), index, ExploreConfig(squared=True), 8, cache=False)
    reward, _ = hook(make_batch([(2.0, 1.5), (2.0, 0.9)], [0, 0], [-1, -1]))
    assert reward.tolist() == pytest.approx([-1.0, -1 + 0.98**2])


def test_cache_follows_model_updates_and_overwrites():
    model = PixelLatentModel()
    frames = latent_obs(LINE.tolist()).numpy()
    demo = Episode(
        frames,
        np.zeros((4, 7), np.float32),
        -np.ones(4, np.float32),
        np.array([0, 0, 0, 1], bool),
        np.zeros((5, 1)),
    )
    index = DemoIndex(model, [demo], crop_size=8)
    hook = ExplorationReward(model, index, ExploreConfig(alpha=0.9), 8, cache=True)
    batch = make_batch([(2.0, 0.2), (9.0, 9.0)], [0, 0], [-1, -1], index=[7, 3])
    model.calls = 0
    searched = []
    nearest = index.nearest
    index.nearest = lambda z: searched.append(len(z)) or nearest(z)
    r1, _ = hook(batch)
    assert model.calls == 2 and r1[0].item() == pytest.approx(-1 + 0.81)
    r2, m = hook(batch)  # same slots, same frames, same model: no encoding, no search
    assert model.calls == 2 and torch.equal(r1, r2) and m["explore/cache_hit_rate"] == 0.5
    assert searched == [2]
    # the encoder changes: on_model_update re-encodes the demos and drops the cache
    model.offset = 5.0
    hook.on_model_update()
    assert model.calls == 2 + 5
    assert torch.allclose(index.latents, LINE + 5.0)
    r3, _ = hook(batch)
    assert model.calls == 9 and torch.equal(r3, r1)  # everything moved together
    assert torch.allclose(
        hook.cache.latents[torch.tensor([7, 3])], torch.tensor([[7.0, 5.2], [14.0, 14.0]])
    )
    # the ring overwrote slot 7 with a new frame: re-encoded although the model is the same
    moved = make_batch([(3.0, 0.1), (9.0, 9.0)], [0, 0], [-1, -1], index=[7, 3])
    r4, _ = hook(moved)
    assert model.calls == 10 and r4[0].item() == pytest.approx(-1 + 0.9)


def test_cached_reward_equals_sample_time_reward(fake_data):
    cfg, demos, online = fake_data
    buf = make_buffer(demos, online)
    model = make_model(cfg)
    index = DemoIndex(model, demos, cfg.env.crop_size)
    cached = ExplorationReward(model, index, cfg.explore, cfg.env.crop_size, cache=True)
    direct = ExplorationReward(model, index, cfg.explore, cfg.env.crop_size, cache=False)
    rng = np.random.default_rng(0)
    for _ in range(3):
        batch = buf.sample(32, 0.5, rng)
        assert torch.equal(cached(batch)[0], direct(batch)[0])
    # epsilon is data-driven: a demo's own next frames are within it often enough
    batch = buf.gather(np.flatnonzero(buf.valid[: buf.num_demo_slots]))
    _, m = direct(batch)
    assert m["explore/bonus_rate"] > 0


def test_fingerprint_detects_one_bit_and_ignores_batching():
    g = torch.Generator().manual_seed(0)
    frames = torch.randint(0, 256, (10, 6, 8, 8), dtype=torch.uint8, generator=g)
    fp = FrameFingerprint(frames[0].numel(), torch.device("cpu"))
    full = fp(frames)
    assert torch.equal(torch.cat([fp(frames[:3]), fp(frames[3:])]), full)
    flipped = frames.clone()
    flipped[4, 5, 7, 7] ^= 1
    changed = fp(flipped) != full
    assert changed.tolist() == [i == 4 for i in range(10)]


# ---- PointMaze distance table (on a stand-in for PointMazeEnv) ------------------------
class FakeMaze(FakeImageEnv):
    """FakeImageEnv with PointMazeEnv's ``place(d4rl_xy)``: D4RL (p, q) -> the unit
    square as (q - 1.8, 1.8 - p) / 2, the same rotation PointMazeEnv uses."""

    def place(self, d4rl_xy):
        p, q = d4rl_xy
        self.pos = np.array([(q - 1.8) / 2, (1.8 - p) / 2])
        return self._observe()


def test_distance_table_on_fake_maze(tmp_path, monkeypatch):
    import csv

    from latentnn.experiments import distance_table as dt

    monkeypatch.setattr(dt, "make_policy", lambda env, rng: FakeGoalPolicy(rng))
    monkeypatch.setattr(dt, "random_reset_options", lambda env, rng: {})
    out = tmp_path / "table.csv"
    seen = []  # the seeds the mazes are built with
    rows = dt.distance_table(
        seeds=2,
        first_seed=3,
        image_size=32,
        out_csv=out,
        preset="debug",
        max_updates=20,
        num_random=24,
        random_len=8,
        num_scripted=2,
        num_pairs=12,
        make_env_fn=lambda size, seed: seen.append(seed) or FakeMaze(image_size=size, seed=seed),
        # a tiny, briefly trained unit-variance model can collapse to one latent
        overrides={"latent.decoder_std": 0.1},
        log=None,
    )
    by = {r["metric"]: r for r in rows}
    assert set(seen) == {3, 4}  # seeds first_seed .. first_seed + seeds - 1
    assert list(by) == ["ground_truth", "geodesic", "pixel", "vae", "adm"]
    assert by["ground_truth"]["d_ab"] == pytest.approx(0.5)
    assert by["ground_truth"]["d_ac"] == pytest.approx(2.0)
    assert by["ground_truth"]["ratio"] == pytest.approx(0.25)
    assert by["ground_truth"]["ratio_std"] == pytest.approx(0.0)
    env = FakeMaze(image_size=32)
    obs = {
        k: dt.select_cameras(env.place(xy), "top").astype(np.float64) / 255
        for k, xy in dt.STATES.items()
    }
    pix_ab = np.linalg.norm(obs["a"] - obs["b"])
    pix_ac = np.linalg.norm(obs["a"] - obs["c"])
    assert by["pixel"]["d_ab"] == pytest.approx(pix_ab)
    assert by["pixel"]["ratio"] == pytest.approx(pix_ab / pix_ac)
    assert obs["a"].shape[0] == 3  # the top camera alone
    # the geodesic row: exact along the straight a-b segment, round the wall to c
    assert by["geodesic"]["d_ab"] == pytest.approx(0.5)
    assert by["geodesic"]["ratio"] == pytest.approx(0.106, abs=0.005)
    assert by["geodesic"]["geodesic_spearman"] == 1.0
    # Euclidean distance ranks pairs much like the path length does, but not exactly
    assert 0.3 < by["ground_truth"]["geodesic_spearman"] < 1.0
    for m in ("pixel", "vae", "adm"):
        assert -1.0 <= by[m]["geodesic_spearman"] <= 1.0
    assert by["adm"]["updates"] >= 1 and math.isnan(by["pixel"]["updates"])
    for m in ("vae", "adm"):
        assert by[m]["d_ac"] > 0 and np.isfinite(by[m]["ratio"])
        assert by[m]["paper_ratio"] == dt.PAPER_RATIOS[m]
        assert by[m]["latent_spread"] > 0
    assert np.isnan(by["pixel"]["latent_spread"])
    spreads = {"vae": 1e-5, "adm": 0.5}
    marked = [{**r, "latent_spread": spreads.get(r["metric"], math.nan)} for r in rows]
    table = dt.format_table(marked)
    assert "Collapsed encoder (vae):" in table and "| 1e-05 |" in table and "| 0.5 |" in table
    assert "Collapsed" not in dt.format_table([{**r, "latent_spread": 0.5} for r in rows])
    with open(out) as f:
        read = list(csv.DictReader(f))
    assert tuple(read[0]) == dt.COLUMNS
    assert float(read[0]["ratio"]) == pytest.approx(0.25)
    assert {r["seeds"] for r in read} == {"3 4"}
    settings = read[0]["settings"]  # what made the file, so that files can be pooled safely
    assert "latent.max_updates=20" in settings and "latent.decoder_std=0.1" in settings


def test_distance_table_resumes_after_a_crash_and_refuses_other_settings(tmp_path, monkeypatch):
    from latentnn.errors import LatentnnError
    from latentnn.experiments import distance_table as dt

    monkeypatch.setattr(dt, "make_policy", lambda env, rng: FakeGoalPolicy(rng))
    monkeypatch.setattr(dt, "random_reset_options", lambda env, rng: {})
    built = []  # envs built: data collected

    def make_env(size, seed):
        built.append(seed)
        return FakeMaze(size, seed=seed)

    kw = dict(
        seeds=1, image_size=32, preset="debug", max_updates=20, num_random=24, random_len=8,
        num_scripted=2, num_pairs=12, make_env_fn=make_env,
        overrides={"latent.decoder_std": 0.1}, log=None, checkpoint_every=5,
    )  # fmt: skip
    straight = dt.distance_table(checkpoint_dir=tmp_path / "a", **kw)
    assert not (tmp_path / "a").exists()  # spent once the table is written

    calls, crash_at = [], [13]
    real_update = dt.ModelTrainer.update

    def crashing_update(self, *a, **k):
        calls.append(1)
        if len(calls) == crash_at[0]:
            raise RuntimeError("power cut")
        return real_update(self, *a, **k)

    monkeypatch.setattr(dt.ModelTrainer, "update", crashing_update)
    ckpt_dir = tmp_path / "b"
    with pytest.raises(RuntimeError, match="power cut"):  # the ADM (trained first) dies
        dt.distance_table(checkpoint_dir=ckpt_dir, **kw)
    adm, vae = ckpt_dir / "seed0_adm.pt", ckpt_dir / "seed0_vae.pt"
    data = ckpt_dir / "seed0_data.pt"
    saved = torch.load(adm, weights_only=False)
    assert not saved["done"] and saved["fit"]["phase"]["updates"] == 10 and not vae.exists()
    assert data.exists()  # the collected data, kept for the resume
    before = adm.read_bytes()
    with pytest.raises(LatentnnError, match="other settings"):
        dt.distance_table(
            checkpoint_dir=ckpt_dir, **{**kw, "overrides": {"latent.decoder_std": 0.2}}
        )
    assert adm.read_bytes() == before  # refused without touching it
    # without its data file, data collected anew must be the data the model was trained on
    kept = data.read_bytes()
    data.unlink()
    other_env = {"make_env_fn": lambda size, seed: FakeMaze(size, seed=seed, start_noise=0.3)}
    with pytest.raises(LatentnnError, match="other data"):
        dt.distance_table(checkpoint_dir=ckpt_dir, **{**kw, **other_env})
    assert adm.read_bytes() == before
    data.write_bytes(kept)

    calls.clear()
    built.clear()
    crash_at[0] = 10 + 7  # the ADM's last 10 updates, then the VAE dies in its 7th
    with pytest.raises(RuntimeError, match="power cut"):
        dt.distance_table(checkpoint_dir=ckpt_dir, **kw)
    assert torch.load(adm, weights_only=False)["done"]
    assert torch.load(vae, weights_only=False)["fit"]["phase"]["updates"] == 5

    calls.clear()
    crash_at[0] = -1  # power is back
    resumed = dt.distance_table(checkpoint_dir=ckpt_dir, **kw)
    assert len(calls) == 15  # the finished ADM is read back; the VAE's last 15 updates
    assert built == []  # both resumes read the data back instead of collecting it
    assert resumed == straight
    assert not ckpt_dir.exists()

    mine = tmp_path / "mine"  # a folder a person made keeps what else is in it
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    assert dt.distance_table(checkpoint_dir=mine, **kw) == straight
    assert sorted(f.name for f in mine.iterdir()) == ["notes.txt"]


def _seed_rows(dt, seeds, ratios, spreads, settings="recipe release", scale=1.0, rho=(0.5, 0.0)):
    """A distance-table CSV's rows as a run over ``seeds`` with these per-seed ADM ratios
    and spreads would write them (other metrics: ratio 1, spread nan); d_ab ``scale``,
    d_ac 2 ``scale``, updates 100 ``scale``, geodesic Spearman (mean, std) ``rho``."""
    r = np.asarray(ratios)
    rows = []
    for m in dt.METRICS:
        learned = m in dt.LEARNED
        rows.append(
            {
                "metric": m, "d_ab": scale, "d_ac": 2 * scale,
                "ratio": r.mean() if learned else 1.0, "ratio_std": r.std() if learned else 0.0,
                "paper_ratio": dt.PAPER_RATIOS[m],
                "latent_spread": min(spreads) if learned else math.nan,
                "geodesic_spearman": rho[0], "geodesic_spearman_std": rho[1],
                "updates": 100.0 * scale if learned else math.nan,
                "seeds": " ".join(map(str, seeds)), "settings": settings,
            }
        )  # fmt: skip
    return rows


def test_distance_table_combines_disjoint_seed_files_exactly(tmp_path, capsys):
    from latentnn.cli import main
    from latentnn.experiments import distance_table as dt

    # seeds 0 and 1 in one file, seed 2 in another: the pooled table is the 3-seed table
    # (Spearman 0.4 and 0.6 in the first file, 0.8 in the second)
    first = _seed_rows(dt, [0, 1], [0.2, 0.4], [0.5, 1e-5], rho=(0.5, 0.1))
    dt.write_rows(first, tmp_path / "s01.csv")
    dt.write_rows(_seed_rows(dt, [2], [0.9], [0.3], scale=4.0, rho=(0.8, 0.0)), tmp_path / "s2.csv")
    out = tmp_path / "all.csv"
    assert main(["distance-table", "--combine", str(tmp_path / "s01.csv"),
                 str(tmp_path / "s2.csv"), "--out", str(out)]) == 0  # fmt: skip
    adm = {r["metric"]: r for r in dt.combine_tables([out])}["adm"]
    assert adm["ratio"] == pytest.approx(np.mean([0.2, 0.4, 0.9]))
    assert adm["ratio_std"] == pytest.approx(np.std([0.2, 0.4, 0.9]))
    assert adm["latent_spread"] == 1e-5 and adm["seeds"] == "0 1 2"
    assert adm["settings"] == "recipe release"
    # weighted by each file's seeds: (2 x 1 + 4) / 3, and the Spearman of 0.4, 0.6, 0.8
    assert (adm["d_ab"], adm["d_ac"], adm["updates"]) == pytest.approx((2.0, 4.0, 200.0))
    assert adm["geodesic_spearman"] == pytest.approx(0.6)
    assert adm["geodesic_spearman_std"] == pytest.approx(np.std([0.4, 0.6, 0.8]))
    printed = capsys.readouterr().out
    assert (
        "| adm | 2 | 4 | 0.500 +/- 0.294 |" in printed and "Collapsed encoder (vae, adm)" in printed
    )
    # the same seed twice, a file without the seeds column, and --out onto an input: refused
    dt.write_rows(_seed_rows(dt, [2], [0.1], [0.3]), tmp_path / "again.csv")
    old = tmp_path / "old.csv"
    old.write_text("metric,ratio\nadm,0.3\n")
    bad = tmp_path / "bad.csv"
    bad.write_text((tmp_path / "again.csv").read_text().replace("0.1", "zero point one", 1))
    dt.write_rows(_seed_rows(dt, [3], [0.1], [0.3], "recipe paper"), tmp_path / "other.csv")
    for args, message in (
        ([tmp_path / "s2.csv", tmp_path / "again.csv"], "the files share seeds"),
        ([tmp_path / "s2.csv", tmp_path / "other.csv"], "made with different settings"),
        ([tmp_path / "s2.csv", old], "is not a distance-table CSV with a seeds column"),
        ([tmp_path / "s2.csv", "--out", tmp_path / "s2.csv"], "is one of the files to combine"),
        ([bad], "has a malformed cell"),
    ):
        before = (tmp_path / "s2.csv").read_bytes()
        assert main(["distance-table", "--combine", *map(str, args)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and message in err[0]
        assert (tmp_path / "s2.csv").read_bytes() == before
