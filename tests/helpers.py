"""Shared builders for tests: a debug-sized agent and a buffer of fake-env data."""

from __future__ import annotations

import numpy as np
import torch

from latentnn.agent.sac import SACAgent
from latentnn.config import make_config, value_bounds
from latentnn.demos.collect import collect_demos
from latentnn.envs import make_env
from latentnn.replay import ReplayBuffer


def debug_config(**overrides):
    return make_config("debug", {"env.task": "fake", "train.method": "rad+is+vc", **overrides})


def make_agent(
    cfg, autocast_dtype=None, channels_last=False, seed=0, cls=SACAgent, **kw
) -> SACAgent:
    torch.manual_seed(seed)
    s = cfg.env.image_size
    return cls(
        cfg.agent,
        (6, s, s),
        7,
        cfg.env.crop_size,
        value_bounds(cfg) if cfg.agent.value_clip else None,
        torch.device("cpu"),
        autocast_dtype=autocast_dtype,
        channels_last=channels_last,
        **kw,
    )


def fake_buffer(cfg, num_steps: int = 200, num_demos: int = 3, seed: int = 0) -> ReplayBuffer:
    """Demos from the scripted fake policy plus random-action experience."""
    demos, _ = collect_demos("fake", num_demos, image_size=cfg.env.image_size, seed=seed)
    env = make_env("fake", image_size=cfg.env.image_size, seed=seed)
    buf = ReplayBuffer(env.observation_space.shape, 7, cfg.replay.capacity, demos)
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    buf.start_episode(obs)
    for _ in range(num_steps):
        a = rng.uniform(-1, 1, 7).astype(np.float32)
        obs, r, term, trunc, _ = env.step(a)
        buf.add(a, r, obs, term)
        if term or trunc:
            obs, _ = env.reset()
            buf.start_episode(obs)
    return buf


def fake_sequences(cfg, batch_size: int, horizon: int, seed: int = 0):
    """A SeqBatch of ``batch_size`` sequences of ``horizon`` steps from ``fake_buffer``
    (frames stacked as the config's method expects: ``modem.frame_stack``)."""
    buf = fake_buffer(cfg, num_steps=100)
    slots = buf.sample_slots(batch_size, 0.5, np.random.default_rng(seed))
    frames = cfg.modem.frame_stack if cfg.train.method == "modem" else 1
    return buf.gather_sequences(slots, horizon, frames)


def train_args(demos, run_dir, *extra: str, method: str = "rad+is+vc") -> list[str]:
    """``latentnn train`` arguments (for ``latentnn.cli.main``): debug preset, fake task,
    no progress bar; ``extra`` flags are appended (a later flag wins)."""
    return [
        *("train", "--preset", "debug", "--task", "fake", "--method", method),
        *("--demos", str(demos), "--run-dir", str(run_dir), "--no-progress", *extra),
    ]


def cli_train_args(demos, run_dir, *extra: str) -> list[str]:
    """``latentnn train`` in a subprocess: debug preset, fake task, rad+is+vc, no bar."""
    import sys

    return [sys.executable, "-m", "latentnn.cli", *train_args(demos, run_dir, *extra)]


def record_pid_and_stop_on_sigterm(path: str, seconds: float = 60.0) -> None:
    """A stand-in sweep run that stops cleanly on SIGTERM (as a training run does, after its
    checkpoint): write this process's pid to ``path``, then sleep until the signal."""
    import os
    import signal
    import time

    from latentnn.experiments.runner import job_running

    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    with job_running():
        with open(path, "w") as f:
            f.write(str(os.getpid()))
        deadline = time.monotonic() + seconds
        while not stop and time.monotonic() < deadline:
            time.sleep(0.05)


def record_pid_and_sleep(path: str, seconds: float = 60.0) -> None:
    """A stand-in sweep job: write this process's pid to ``path``, then sleep."""
    import os
    import time

    with open(path, "w") as f:
        f.write(str(os.getpid()))
    time.sleep(seconds)
