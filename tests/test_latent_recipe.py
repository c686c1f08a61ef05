"""The authors' release recipe for the latent model: config, covariance noise, the MSE
stopping rule, and the distance table's geodesic, --states and Spearman column."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch import nn

from latentnn.config import RECIPES, make_config
from latentnn.errors import LatentnnError
from latentnn.latent.model import LatentModel, kl_full_diag, kl_lowrank_noise_diag, predicted_cov
from latentnn.latent.trainer import STOP_REASONS, ModelTrainer
from latentnn.replay import ReplayBuffer

torch.set_num_threads(1)


def test_release_recipe_sets_fields_and_flags_win():
    cfg = make_config("cpu", {"latent.recipe": "release"})
    lat = cfg.latent
    assert (lat.lr, lat.encoder_strides, lat.encoder_layernorm) == (1e-4, "2,2,2", False)
    assert (lat.cov_noise, lat.stop_mse, lat.max_updates, lat.model_every) == (
        0.01,
        0.01,
        5000,
        300,
    )
    assert cfg.explore.match == "release"
    # the recipe beats the preset (cpu: model_every 1000) but an explicit flag beats both
    cfg = make_config("cpu", {"latent.recipe": "release", "latent.model_every": 600})
    assert cfg.latent.model_every == 600 and cfg.latent.lr == 1e-4
    # the paper recipe is the field defaults
    assert RECIPES["paper"] == {} and make_config("cpu").latent.lr == 4e-3
    with pytest.raises(LatentnnError, match="unknown latent.recipe 'nope'"):
        make_config("cpu", {"latent.recipe": "nope"})
    with pytest.raises(LatentnnError, match="3 values"):
        make_config("cpu", {"latent.encoder_strides": "2,2"})
    with pytest.raises(LatentnnError, match="latent.max_updates must be >= 1"):
        make_config("cpu", {"latent.max_updates": 0})
    with pytest.raises(LatentnnError, match="latent.second_phase_after must be >= 0, got -1"):
        make_config("cpu", {"latent.second_phase_after": -1})


def test_encoder_strides_shrink_the_feature_map():
    ours = make_config("debug", {"env.task": "fake"}).latent
    release = make_config("debug", {"env.task": "fake", "latent.recipe": "release"}).latent
    sizes = []
    for cfg in (ours, release):
        model = LatentModel(cfg, (3, 32, 32), crop_size=32)
        convs = [m for m in model.encoder.convs if isinstance(m, nn.Conv2d)]
        sizes.append(model.encoder.convs(torch.zeros(1, 3, 32, 32)).shape[-1])
        assert [c.stride[0] for c in convs] == [int(s) for s in cfg.encoder_strides.split(",")]
    assert sizes == [11, 3]  # 32 -> 15 -> 13 -> 11 (2,1,1) and 32 -> 15 -> 7 -> 3 (2,2,2)
    assert not any(isinstance(m, nn.LayerNorm) for m in LatentModel(release).encoder.mlp)


def test_noise_kl_matches_full_covariance_reference():
    g = torch.Generator().manual_seed(0)
    b, d = 5, 4
    mean1, mu2 = torch.randn(b, d, generator=g), torch.randn(b, d, generator=g)
    ls1, ls2 = 0.3 * torch.randn(b, d, generator=g), 0.3 * torch.randn(b, d, generator=g)
    u, v = torch.randn(b, d, generator=g), torch.randn(b, d, generator=g)
    cov = predicted_cov(u, v, ls1) + 0.01 * torch.eye(d)
    want = kl_full_diag(mean1, cov, mu2, ls2)
    got = kl_lowrank_noise_diag(mean1, ls1, u, v, 0.01, mu2, ls2)
    torch.testing.assert_close(got, want)
    # a singular A (v.u = -1) has a finite KL only thanks to the noise
    v_sing = -u / u.pow(2).sum(-1, keepdim=True)
    assert torch.isfinite(kl_lowrank_noise_diag(mean1, ls1, u, v_sing, 0.01, mu2, ls2)).all()
    mc = torch.distributions.MultivariateNormal(mean1[0], cov[0])
    q = torch.distributions.Independent(torch.distributions.Normal(mu2[0], ls2[0].exp()), 1)
    torch.manual_seed(0)
    x = mc.sample((200_000,))
    assert float((mc.log_prob(x) - q.log_prob(x)).mean()) == pytest.approx(float(got[0]), rel=0.02)


def test_mse_metric_is_the_release_statistic():
    cfg = make_config("debug", {"env.task": "fake", "latent.recipe": "release"}).latent
    torch.manual_seed(0)
    model = LatentModel(cfg, (3, 16, 16), crop_size=16, action_dim=7)
    obs = torch.randint(0, 256, (4, 3, 16, 16), dtype=torch.uint8)
    nxt = torch.randint(0, 256, (4, 3, 16, 16), dtype=torch.uint8)
    act = torch.zeros(4, 7)
    gen = torch.Generator().manual_seed(1)
    _, m = model.loss(obs, act, nxt, gen)
    assert m["mse"] == pytest.approx(0.5 * m["recon_mse"] + 0.5 * m["next_mse"])
    # unit-variance decoder: recon NLL = 0.5 * sum of squares = 0.5 * MSE * pixels
    assert m["recon_loss"] == pytest.approx(0.5 * m["recon_mse"] * 3 * 16 * 16, rel=1e-5)


class MseScriptModel(nn.Module):
    """Stands in for LatentModel: batch MSE ``value(n)`` after n training calls."""

    def __init__(self, value) -> None:
        super().__init__()
        self.w = nn.Parameter(torch.zeros(1))
        self.value, self.calls = value, 0

    def loss(self, obs, action, next_obs, generator=None, kl_weight=1.0):
        if self.training:
            self.calls += 1
        v = self.value(self.calls)
        return self.w.sum() * 0 + v, {"loss": 100 * v, "recon_loss": v, "mse": v}


def small_buffer(size: int = 8):
    rng = np.random.default_rng(0)
    shape = (3, size, size)
    buf = ReplayBuffer(shape, 7, 200)
    buf.start_episode(rng.integers(0, 255, shape, dtype=np.uint8))
    for _ in range(100):
        buf.add(np.zeros(7, np.float32), -1.0, rng.integers(0, 255, shape, np.uint8), False)
    return buf


def test_mse_stop_rule_ends_a_phase_at_the_first_batch_below_tolerance():
    cfg = make_config("debug", {"env.task": "fake", "latent.recipe": "release"}).latent
    cfg.max_updates = 500
    seen = []
    trainer = ModelTrainer(MseScriptModel(lambda n: 0.5 / n), cfg, channels_last=False)
    m = trainer.fit(small_buffer(), np.random.default_rng(0), progress=lambda u, mt: seen.append(u))
    # 0.5 / n < 0.01 first at n = 51; no plateau rule, no min_updates
    assert m["model/updates"] == 51 and trainer.last_stop_reason == "mse"
    assert STOP_REASONS[int(m["model/stop_reason"])] == "mse"
    assert seen == list(range(1, 52))
    assert math.isfinite(m["model/val_loss"])
    # a model that already fits stops after one update (later phases are cheap)
    trainer = ModelTrainer(MseScriptModel(lambda n: 0.001), cfg, channels_last=False)
    assert trainer.fit(small_buffer(), np.random.default_rng(0))["model/updates"] == 1
    # never below: the cap ends it
    cfg.max_updates = 30
    trainer = ModelTrainer(MseScriptModel(lambda n: 1.0), cfg, channels_last=False)
    m = trainer.fit(small_buffer(), np.random.default_rng(0))
    assert m["model/updates"] == 30 and trainer.last_stop_reason == "max_updates"


# ---- the distance table's new parts ----------------------------------------------------
def test_geodesic_map_on_the_u_maze():
    from gymnasium_robotics.envs.maze.maps import U_MAZE

    from latentnn.envs.pointmaze import d4rl_to_xy
    from latentnn.experiments.geodesic import GeodesicMap

    geo = GeodesicMap(U_MAZE, radius=0.1)
    a, b, c = d4rl_to_xy([(0.8, 0.8), (0.8, 1.3), (2.8, 0.8)])
    d = geo.distances(np.stack([a, a, a]), np.stack([b, c, a]))
    assert d[0] == pytest.approx(0.5, abs=1e-9)  # a straight free segment: exact
    assert d[2] == 0.0
    # round the central wall: longer than the 2-cell straight line, shorter than the
    # 6 cell-centre hops, within the grid's 8% of the corner-hugging path (4.71)
    assert 4.6 < d[1] < 5.0 and d[1] > 2 * np.linalg.norm(a - c)
    assert d[0] / d[1] == pytest.approx(0.106, abs=0.005)
    assert geo.free.sum() > 0 and not geo.free[len(geo.ys) // 2, len(geo.xs) // 2]  # centre wall
    # to a set of points: the nearest one's geodesic distance, for many points at once
    to_set = geo.distance_to_set(np.stack([a, c, b]), np.stack([b, c]))
    assert to_set == pytest.approx([0.5, 0.0, 0.0], abs=1e-9)
    rng = np.random.default_rng(0)
    many = rng.uniform(-1.5, 1.5, (10000, 2))  # snapped to their nearest free node
    both = geo.distance_to_set(many, np.stack([b, c]))
    each = [geo.distances(np.repeat(t[None], len(many), 0), many) for t in (b, c)]
    assert both == pytest.approx(np.minimum(*each))


def test_parse_states_refuses_walls_and_bad_text():
    from latentnn.experiments.distance_table import parse_states

    assert parse_states("0.8,0.8; 0.8,1.3; 2.8,0.8") == {
        "a": (0.8, 0.8),
        "b": (0.8, 1.3),
        "c": (2.8, 0.8),
    }
    with pytest.raises(LatentnnError, match=r"state \(1.8, 1.8\) is inside a wall"):
        parse_states("0.8,0.8;1.8,1.8;2.8,0.8")
    with pytest.raises(LatentnnError, match="inside a wall or outside"):
        parse_states("0.8,0.8;0.8,1.3;9,9")
    with pytest.raises(LatentnnError, match="three 'x,y' positions"):
        parse_states("0.8,0.8;0.8,1.3")
    with pytest.raises(LatentnnError, match="three 'x,y' positions"):
        parse_states("a,b;c,d;e,f")


def test_spearman_known_answers():
    from latentnn.experiments.distance_table import spearman

    x = np.arange(10.0)
    assert spearman(x, x**3) == pytest.approx(1.0)
    assert spearman(x, -x) == pytest.approx(-1.0)
    assert math.isnan(spearman(x, np.ones(10)))


def test_mean_image_is_set_once_and_offsets_the_output():
    cfg = make_config(
        "debug", {"env.task": "fake", "latent.mean_image": True, "latent.max_updates": 3}
    ).latent
    torch.manual_seed(0)
    model = LatentModel(cfg, (3, 16, 16), crop_size=16, action_dim=7)
    buf = small_buffer(16)
    assert float(model.image_mean.abs().sum()) == 0.0
    trainer = ModelTrainer(model, cfg, channels_last=False)
    trainer.fit(buf, np.random.default_rng(0))
    valid = np.flatnonzero(buf.valid)
    # the mean over (at most 2048, here all) training frames: the held-out quarter is left out
    train_slots, _ = trainer.split(buf, np.random.default_rng(0))
    want = buf.gather(np.sort(train_slots)).obs.float().mean(0) / 255
    torch.testing.assert_close(model.image_mean, want)
    assert len(train_slots) < len(valid)
    z = torch.zeros(2, cfg.latent_dim)
    torch.testing.assert_close(model.decode(z), model.decoder(z) + want)
    kept = model.image_mean.clone()
    trainer.fit(buf, np.random.default_rng(1))  # a later phase keeps the offset
    torch.testing.assert_close(model.image_mean, kept)
    # saved with the model
    assert "image_mean" in model.state_dict()


def test_fg_weight_counts_what_differs_from_the_mean_image_k_fold():
    cfg = make_config("debug", {"env.task": "fake", "latent.fg_weight": 10.0}).latent
    model = LatentModel(cfg, (6, 16, 16), crop_size=16, action_dim=7)
    model.image_mean.fill_(0.5)
    target = torch.full((1, 6, 16, 16), 0.5)
    target[0, 0:3, 2, 3] = torch.tensor([0.5, 1.0, 0.5])  # a "ball" pixel in camera 1
    w = model.pixel_weights(target)
    assert w.shape == target.shape
    assert torch.all(w[0, 0:3, 2, 3] == 6.0)  # 1 + 10 x 0.5, on all 3 colour channels
    assert torch.all(w[0, 3:6, 2, 3] == 1.0)  # the other camera's pixel is background
    assert float(w.sum()) == 6 * 256 + 3 * 5.0
    # the NLL weights that pixel's error 6-fold; the reported MSE stays unweighted
    pred = target.clone()
    pred[0, 1, 2, 3] = 0.5  # misses the ball's green by 0.5
    nll, mse = model._recon_nll(pred, target)
    assert float(nll) == pytest.approx(0.5 * 6.0 * 0.25)
    assert mse == pytest.approx(0.25 / (6 * 256))
    off = LatentModel(make_config("debug", {"env.task": "fake"}).latent, (6, 16, 16), 16, 7)
    assert off.pixel_weights(target) is None
    assert float(off._recon_nll(pred, target)[0]) == pytest.approx(0.5 * 0.25)
    for bad in (-1, "nan", "inf"):
        with pytest.raises(LatentnnError, match="fg_weight must be finite and >= 0"):
            make_config("debug", {"latent.fg_weight": bad})


def test_fg_weight_sets_the_mean_image_before_the_first_update():
    cfg = make_config(
        "debug", {"env.task": "fake", "latent.fg_weight": 5.0, "latent.max_updates": 2}
    ).latent
    torch.manual_seed(0)
    model = LatentModel(cfg, (3, 16, 16), crop_size=16, action_dim=7)
    buf = small_buffer(16)
    trainer = ModelTrainer(model, cfg, channels_last=False)
    trainer.fit(buf, np.random.default_rng(0))
    train_slots, _ = trainer.split(buf, np.random.default_rng(0))
    want = buf.gather(np.sort(train_slots)).obs.float().mean(0) / 255  # the training frames'
    torch.testing.assert_close(model.image_mean, want)
    z = torch.zeros(2, cfg.latent_dim)  # the mean offsets the output only with mean_image
    torch.testing.assert_close(model.decode(z), model.decoder(z))


def test_kl_free_nats_and_warmup_scale_the_prior_term():
    base = make_config("debug", {"env.task": "fake"}).latent
    torch.manual_seed(0)
    obs = torch.randint(0, 256, (4, 3, 16, 16), dtype=torch.uint8)
    act = torch.zeros(4, 7)

    def loss(cfg, w=1.0, seed=0):
        torch.manual_seed(0)
        model = LatentModel(cfg, (3, 16, 16), crop_size=16, action_dim=7)
        gen = torch.Generator().manual_seed(seed)
        value, m = model.loss(obs, act, obs, gen, kl_weight=w)
        return float(value.detach()), m

    full, m = loss(base)
    free = make_config("debug", {"env.task": "fake", "latent.kl_free_nats": 1e6}).latent
    freed, _ = loss(free)
    # the same recon; the KL term clamped up to the free nats (no gradient below them)
    assert freed - full == pytest.approx(1e6 - m["kl_loss"], rel=1e-6)
    # weight 0: no KL term and no sampling noise (a deterministic autoencoder), so the
    # noise seed no longer matters; weight 1 depends on it
    assert loss(base, 0.0, seed=1)[0] == loss(base, 0.0, seed=2)[0]
    assert loss(base, 1.0, seed=1)[0] != loss(base, 1.0, seed=2)[0]
    cfg = make_config("debug", {"env.task": "fake", "latent.kl_warmup": 10}).latent
    trainer = ModelTrainer(LatentModel(cfg, (3, 16, 16), 16, 7), cfg, channels_last=False)
    weights = []
    for n in (0, 5, 10, 20):
        trainer.total_updates = n
        weights.append(trainer.kl_weight())
    assert weights == [0.0, 0.5, 1.0, 1.0]
    # a hold of 4 updates at exactly 0 before the ramp; a hold alone then steps to 1
    for warmup, want in ((10, [0.0, 0.0, 0.0, 0.1, 0.5, 1.0]), (0, [0.0, 0.0, 1.0, 1.0, 1.0, 1.0])):
        cfg = make_config(
            "debug", {"env.task": "fake", "latent.kl_warmup": warmup, "latent.kl_hold": 4}
        ).latent
        trainer = ModelTrainer(LatentModel(cfg, (3, 16, 16), 16, 7), cfg, channels_last=False)
        got = []
        for n in (0, 3, 4, 5, 9, 20):
            trainer.total_updates = n
            got.append(trainer.kl_weight())
        assert got == pytest.approx(want)


def test_posterior_init_std_sets_the_starting_posterior_std():
    obs = torch.randint(0, 256, (8, 3, 16, 16), dtype=torch.uint8)

    def posterior_std(extra):
        cfg = make_config("debug", {"env.task": "fake", **extra}).latent
        torch.manual_seed(0)
        model = LatentModel(cfg, (3, 16, 16), crop_size=16, action_dim=7)
        _, log_std = model.encode(obs.float() / 255)
        return log_std.exp()

    small = posterior_std({"latent.posterior_init_std": 0.02})
    # the bias sets the level; the weights still let it vary a little from image to image
    assert small.median().item() == pytest.approx(0.02, rel=0.3)
    default = posterior_std({})
    assert 0.5 < default.median().item() < 2.0  # PyTorch's default init: std ~1
    for bad in (-1.0, 1e-4, 100.0):  # outside the log-std clamp the std could never move
        with pytest.raises(LatentnnError, match="posterior_init_std must be 0 .off. or inside"):
            make_config("debug", {"env.task": "fake", "latent.posterior_init_std": bad})


@pytest.mark.parametrize(
    "args, message",
    [
        (["--states", "0.8,0.8;1.8,1.8;2.8,0.8"], "is inside a wall or outside the U-maze"),
        (["--states", "0.8,0.8"], "three 'x,y' positions"),
        (["--max-updates", "0"], "--max-updates must be >= 1, got 0"),
        (["--set", "lr=1e-3"], "--set takes latent.KEY=VALUE"),
        (["--first-seed", "-1"], "first_seed >= 0"),
        (["--checkpoint-every", "0"], "--checkpoint-every must be >= 1, got 0"),
    ],
)
def test_distance_table_cli_refuses_bad_input_in_one_line(args, message, capsys, tmp_path):
    from latentnn.cli import main

    out = tmp_path / "t.csv"
    assert main(["distance-table", "--out", str(out), *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0] and err[0].startswith("latentnn: error:")
    assert not out.exists() and not (tmp_path / "t.csv.ckpt").exists()  # refused before any work


def test_unknown_maze_task_is_one_clear_error():
    with pytest.raises(LatentnnError, match="unknown task 'pointmaze_huge'.*pointmaze_medium"):
        make_config("cpu", {"env.task": "pointmaze_huge"})


def test_broadcast_decoder_shapes_and_coordinates():
    cfg = make_config("debug", {"env.task": "fake", "latent.decoder": "broadcast"}).latent
    model = LatentModel(cfg, (3, 32, 32), crop_size=32)
    dec = model.decoder
    assert type(dec).__name__ == "BroadcastDecoder"
    assert dec(torch.zeros(5, cfg.latent_dim)).shape == (5, 3, 32, 32)
    # the coordinate channels span [-1, 1] along x (columns) and y (rows)
    assert dec.coords.shape == (1, 2, 8, 8)
    assert float(dec.coords[0, 0, 0, 0]) == -1.0 and float(dec.coords[0, 0, 0, -1]) == 1.0
    assert float(dec.coords[0, 1, -1, 0]) == 1.0
    with pytest.raises(LatentnnError, match="latent.decoder must be upsample or broadcast"):
        make_config("debug", {"env.task": "fake", "latent.decoder": "deconv"})


def test_mean_batchnorm_normalises_means_and_embeds_per_image():
    cfg = make_config("debug", {"env.task": "fake", "latent.mean_batchnorm": 0.5}).latent
    torch.manual_seed(0)
    model = LatentModel(cfg, (3, 16, 16), crop_size=16)
    x = torch.rand(64, 3, 16, 16)
    model.train()
    mu, _ = model.encode(x)
    # over the batch: mean 0, std gamma in every latent dimension
    torch.testing.assert_close(mu.mean(0), torch.zeros(cfg.latent_dim), atol=1e-5, rtol=0)
    torch.testing.assert_close(mu.std(0, unbiased=False), torch.full((4,), 0.5), atol=5e-3, rtol=0)
    # embedding uses the running statistics: one image's latent ignores its batch mates
    obs = torch.randint(0, 256, (6, 3, 16, 16), dtype=torch.uint8)
    alone = model.embed(obs[:1])
    together = model.embed(obs)[:1]
    torch.testing.assert_close(alone, together)
    assert model.training  # embed restores the mode it found
