"""Task factory: ``make_env(task, image_size=..., seed=...)``.

Simulator-backed tasks are imported lazily so that ``fake`` (and the test
suite) works without MuJoCo or robosuite installed.
"""

from __future__ import annotations

import importlib
from typing import Any

from latentnn.envs.base import PixelTaskEnv, check_image_size
from latentnn.errors import LatentnnError

# task -> (module, class name, max episode length from the paper's appendix)
TASKS: dict[str, tuple[str, str, int]] = {
    "lift": ("latentnn.envs.robosuite_tasks", "LiftEnv", 40),
    "door": ("latentnn.envs.robosuite_tasks", "DoorEnv", 80),
    "stack": ("latentnn.envs.robosuite_tasks", "StackEnv", 80),
    "move_can": ("latentnn.envs.robosuite_tasks", "MoveCanEnv", 120),
    "pointmaze": ("latentnn.envs.pointmaze", "PointMazeEnv", 100),
    # ours, not the paper's: ~1.2 x the scripted policy's median length
    # (latentnn.envs.pointmaze.MEDIUM_MAX_STEPS / LARGE_MAX_STEPS)
    "pointmaze_medium": ("latentnn.envs.pointmaze", "PointMazeMediumEnv", 72),
    "pointmaze_large": ("latentnn.envs.pointmaze", "PointMazeLargeEnv", 122),
    "fake": ("latentnn.envs.fake", "FakeImageEnv", 20),
    # a robot server over the network (latentnn.robot); the paper's real-robot episodes
    # are at most 30 steps (a simulated server's task keeps its own length: set
    # env.max_steps)
    "robot": ("latentnn.robot.env", "RobotEnv", 30),
}


def default_max_steps(task: str) -> int:
    return _lookup(task)[2]


def task_class(task: str) -> type[PixelTaskEnv]:
    """The env class of task ``task`` (imports its module, builds nothing)."""
    module_name, cls_name, _ = _lookup(task)
    return getattr(importlib.import_module(module_name), cls_name)


def used_action_dims(task: str) -> int:
    """How many leading action dims task ``task`` uses (``PixelTaskEnv.used_action_dims``)."""
    return int(task_class(task).used_action_dims)


def _lookup(task: str) -> tuple[str, str, int]:
    if task not in TASKS:
        raise LatentnnError(f"unknown task {task!r}: choose one of {', '.join(TASKS)}")
    return TASKS[task]


def make_env(
    task: str,
    image_size: int = 64,
    seed: int | None = None,
    max_steps: int | None = None,
    r_done: float = 100.0,
    r_live: float = -1.0,
    fixed_length: bool = False,
    min_step_s: float = 0.0,
    **kwargs: Any,
) -> PixelTaskEnv:
    """Build task ``task`` with uint8 ``[6, image_size, image_size]`` observations.

    ``max_steps`` defaults to the paper's episode length for the task;
    ``fixed_length``: success does not end an episode (``PixelTaskEnv.fixed_length``);
    ``min_step_s``: each step lasts at least this long (``PixelTaskEnv.min_step_s``);
    extra ``kwargs`` go to the task class (e.g. rendering options).
    """
    default_len = _lookup(task)[2]
    check_image_size(image_size)
    env = task_class(task)(
        image_size=image_size,
        max_steps=max_steps or default_len,
        r_done=r_done,
        r_live=r_live,
        seed=seed,
        **kwargs,
    )
    env.fixed_length = bool(fixed_length)
    env.min_step_s = float(min_step_s)
    return env


__all__ = ["TASKS", "PixelTaskEnv", "default_max_steps", "make_env", "used_action_dims"]
