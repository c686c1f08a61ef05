"""Settings of ``latentnn bench``: defaults, the ``--quick`` values, validation."""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, replace

from latentnn.config import LADDER, METHODS, PRESETS
from latentnn.envs import TASKS
from latentnn.errors import LatentnnError

SECTIONS = ("env", "sac", "latent", "explore", "replay", "loop", "baselines")
ENV_TASKS = ("lift", "door", "stack", "move_can", "pointmaze")


@dataclass
class BenchSettings:
    sections: tuple[str, ...] = SECTIONS
    """Sections to run, in this order."""
    quick: bool = False
    """Tiny repeats and budgets (smoke test; not for reporting)."""
    repeats: int = 5
    """Measurements per figure."""
    threads: int = 0
    """torch threads; 0 = all usable cores."""
    presets: tuple[str, ...] = ("paper", "cpu")
    """Presets of the sac, latent and replay sections."""
    explore_preset: str = "cpu"
    """Preset (batch, latent size, model) of the explore section."""
    env_tasks: tuple[str, ...] = ENV_TASKS
    """Tasks of the env section."""
    image_sizes: tuple[int, ...] = (64, 128)
    """Image sizes of the env section."""
    env_steps: int = 20
    """Env steps per timed repeat."""
    updates_per_repeat: int = 5
    """SAC updates per timed repeat."""
    latent_buffer: int = 512
    """Random transitions the latent-model updates sample from."""
    demo_states: tuple[int, ...] = (100, 1_000, 10_000, 100_000)
    """Demo-set sizes of the explore section."""
    loop_task: str = "lift"
    """Task of the loop section."""
    loop_preset: str = "cpu"
    """Preset of the loop section."""
    loop_steps: int = 300
    """Env steps per loop run (kept below latent.model_every: one model fit per run)."""
    loop_demos: str | None = None
    """Demo file for the loop; default demos/<task>.hdf5, else a few scripted demos."""
    methods: tuple[str, ...] = LADDER
    """Methods of the loop section."""


QUICK = {
    "repeats": 3,
    "env_steps": 3,
    "updates_per_repeat": 1,
    "latent_buffer": 64,
    "loop_task": "fake",
    "loop_preset": "debug",
    "loop_steps": 40,
}


def make_settings(quick: bool = False, **given) -> BenchSettings:
    """Defaults, then the --quick values, then every ``given`` value that is not None."""
    base = BenchSettings(quick=quick, **(QUICK if quick else {}))
    s = replace(base, **{k: v for k, v in given.items() if v is not None})
    if s.threads == 0:
        s = replace(s, threads=len(os.sched_getaffinity(0)))
    _check(s)
    return s


def _check(s: BenchSettings) -> None:
    def known(kind: str, values: Sequence, allowed: Sequence) -> None:
        bad = [v for v in values if v not in allowed]
        if bad:
            raise LatentnnError(
                f"unknown {kind} {', '.join(map(str, bad))}: use {', '.join(map(str, allowed))}"
            )

    known("section", s.sections, SECTIONS)
    known("preset", [*s.presets, s.explore_preset, s.loop_preset], tuple(PRESETS))
    known("task", [*s.env_tasks, s.loop_task], tuple(TASKS))
    known("method", s.methods, METHODS)
    for name in ("repeats", "threads", "env_steps", "updates_per_repeat", "loop_steps"):
        if getattr(s, name) < 1:
            raise LatentnnError(f"bench: {name} must be >= 1, got {getattr(s, name)}")
