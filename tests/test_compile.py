"""agent.compile: checkpoints keep the eager keys, the update matches eager, and a machine
without a C++ compiler runs eager with a note."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from .helpers import debug_config, fake_buffer, make_agent


def test_without_a_compiler_the_agent_runs_eager_with_a_note(monkeypatch, capsys):
    import shutil

    monkeypatch.setattr(shutil, "which", lambda name: None)
    cfg = debug_config(**{"agent.compile": True})
    agent = make_agent(cfg)
    assert "needs a C++ compiler" in capsys.readouterr().err
    assert agent.encoder._compiled_call_impl is None  # eager
    buf = fake_buffer(cfg, num_steps=40)
    metrics = agent.update(buf.sample(16, 0.5, np.random.default_rng(0)), 0)
    assert np.isfinite(metrics["critic_loss"])


@pytest.mark.slow
def test_compiled_update_matches_eager_and_keeps_state_dict_keys():
    cfg = debug_config()
    eager = make_agent(cfg, seed=0)
    compiled = make_agent(debug_config(**{"agent.compile": True}), seed=0)
    assert compiled.encoder._compiled_call_impl is not None
    assert compiled.state_dict()["encoder"].keys() == eager.state_dict()["encoder"].keys()
    buf = fake_buffer(cfg, num_steps=40)
    for t in range(3):
        batch = buf.sample(16, 0.5, np.random.default_rng(t))
        torch.manual_seed(t)
        a = eager.update(batch, t)
        torch.manual_seed(t)
        b = compiled.update(batch, t)
        assert a["critic_loss"] == pytest.approx(b["critic_loss"], rel=1e-3, abs=1e-4)
