"""Method ``coder``: the contrastive loss falls on a fixed batch, pre-training changes the
encoder before RL, the auxiliary loss runs during RL, and a run resumes."""

from __future__ import annotations

import csv

import torch

from latentnn.checkpoint import find_checkpoint, load_state
from latentnn.cli import main
from latentnn.config import make_config

from .helpers import fake_buffer, make_agent, train_args


def coder_agent(cfg, seed=0, autocast_dtype=None):
    from latentnn.agent.coder import CoderAgent

    return make_agent(cfg, autocast_dtype, seed=seed, cls=CoderAgent, coder=cfg.coder)


def test_contrastive_loss_falls_on_a_fixed_batch():
    cfg = make_config("debug", {"env.task": "fake", "train.method": "coder"})
    buf = fake_buffer(cfg, num_steps=100)
    obs = buf.sample(32, 0.5, __import__("numpy").random.default_rng(0)).obs
    agent = coder_agent(cfg)
    history = [agent.contrastive_update(obs) for _ in range(120)]
    loss = [m["coder/contrastive_loss"] for m in history]
    acc = [m["coder/contrastive_accuracy"] for m in history]
    # log(32) = 3.47 at chance; the fake env's frames differ little, so it falls slowly
    assert abs(loss[0] - 3.47) < 0.1
    assert sum(loss[-10:]) / 10 < loss[0] - 0.3
    assert sum(acc[-10:]) / 10 > 3 / 32  # chance is 1/32


def test_pretraining_moves_the_encoder_and_counts_its_updates():
    import numpy as np

    cfg = make_config(
        "debug",
        {
            "env.task": "fake",
            "train.method": "coder",
            "coder.pretrain_updates": 15,
            "coder.batch_size": 16,
        },
    )
    buf = fake_buffer(cfg, num_steps=50)
    agent = coder_agent(cfg)
    before = [p.detach().clone() for p in agent.encoder.parameters()]
    key_before = [p.detach().clone() for p in agent.key_encoder.parameters()]
    seen = []
    agent.pretrain(
        lambda n, rng: buf.sample_steps(n, 1.0, rng),
        np.random.default_rng(0),
        lambda done, m: seen.append(done),
    )
    assert agent.pretrain_done == 15 and seen == list(range(1, 16))
    assert any(not torch.equal(a, b) for a, b in zip(before, agent.encoder.parameters()))
    assert any(not torch.equal(a, b) for a, b in zip(key_before, agent.key_encoder.parameters()))
    assert agent.num_updates == 0  # no SAC update yet
    agent.pretrain(lambda n, rng: buf.sample_steps(n, 1.0, rng), np.random.default_rng(0))
    assert agent.pretrain_done == 15  # done: nothing more


def test_coder_trains_with_the_auxiliary_loss_and_resumes(tmp_path, fake_demos):
    run = tmp_path / "run"
    extra = ("--coder.pretrain-updates", "20", "--coder.batch-size", "16")
    args = train_args(fake_demos, run, *extra, "--train.log-every", "50", method="coder")
    assert main([*args, "--steps", "150"]) == 0
    pre = list(csv.DictReader(open(run / "pretrain.csv")))
    assert float(pre[0]["pretrain/updates"]) == 20 and int(pre[0]["step"]) == 0
    rows = list(csv.DictReader(open(run / "coder.csv")))
    assert rows and all(float(r["coder/contrastive_loss"]) > 0 for r in rows)
    state = load_state(find_checkpoint(run))
    assert state["counters"]["step"] == 150 and state["agent"]["coder"]["pretrain_done"] == 20
    updates = state["agent"]["num_updates"]
    assert main([*args, "--steps", "250", "--resume"]) == 0
    state = load_state(find_checkpoint(run))
    assert state["counters"]["step"] == 250 and state["agent"]["num_updates"] > updates
    assert len(list(csv.DictReader(open(run / "pretrain.csv")))) == 1  # not pre-trained again


def test_scores_in_fp32_under_bf16_and_aux_every_schedules_the_updates():
    import numpy as np

    cfg = make_config("debug", {"env.task": "fake", "train.method": "coder", "coder.aux_every": 2})
    agent = coder_agent(cfg, autocast_dtype=torch.bfloat16)
    dtypes = []
    agent.score.register_forward_hook(lambda m, i, out: dtypes.append(out.dtype))
    buf = fake_buffer(cfg, num_steps=60)
    rng = np.random.default_rng(0)
    got = [
        ("coder/contrastive_loss" in agent.update(buf.sample(16, 0.5, rng), t)) for t in range(4)
    ]
    assert got == [True, False, True, False]
    assert dtypes == [torch.float32, torch.float32]
