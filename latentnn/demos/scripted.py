"""Registry of scripted (ground-truth state) policies, one per task.

A policy is an object with ``reset(info)`` and ``__call__(obs, info) -> action``
(float32 [7] in [-1, 1]); it reads only ``info["gt"]``, never pixels.
"""

from __future__ import annotations

import importlib
from typing import Any, Protocol

import numpy as np

from latentnn.errors import LatentnnError


class ScriptedPolicy(Protocol):
    def reset(self, info: dict[str, Any]) -> None: ...

    def __call__(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray: ...


class FakeGoalPolicy:
    """Moves the fake env's point straight at the goal, with small noise."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng

    def reset(self, info: dict[str, Any]) -> None:
        pass

    def __call__(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        gt = info["gt"]
        delta = (gt["goal"] - gt["pos"]) / 0.25
        action = np.zeros(7, dtype=np.float32)
        action[:2] = np.clip(delta + self.rng.normal(0, 0.1, 2), -1, 1)
        return action


# task -> (module, factory name); factories take (env, rng)
_POLICIES: dict[str, tuple[str, str]] = {
    "lift": ("latentnn.demos.scripted_robosuite", "LiftPolicy"),
    "door": ("latentnn.demos.scripted_robosuite", "DoorPolicy"),
    "stack": ("latentnn.demos.scripted_robosuite", "StackPolicy"),
    "move_can": ("latentnn.demos.scripted_robosuite", "MoveCanPolicy"),
    "pointmaze": ("latentnn.demos.scripted_pointmaze", "PointMazePolicy"),
    "pointmaze_medium": ("latentnn.demos.scripted_pointmaze", "PointMazePolicy"),
    "pointmaze_large": ("latentnn.demos.scripted_pointmaze", "PointMazePolicy"),
}


def make_scripted_policy(task: str, env: Any, rng: np.random.Generator) -> ScriptedPolicy:
    """The scripted policy for ``task`` acting in ``env`` (noise drawn from ``rng``)."""
    if task == "fake":
        return FakeGoalPolicy(rng)
    if task not in _POLICIES:
        raise LatentnnError(f"no scripted policy for task {task!r}")
    module_name, name = _POLICIES[task]
    return getattr(importlib.import_module(module_name), name)(env, rng)
