"""Build a training run from a config: env, demos, buffer, agent, model stage.

This is the one place that knows how the pieces fit; ``train.Trainer`` only
receives them.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml

from latentnn.checkpoint import find_checkpoint, load_state
from latentnn.config import (
    Config,
    from_dict,
    saved_before,
    sim_task,
    strides,
    to_dict,
    use_exploration,
    value_bounds,
)
from latentnn.errors import LatentnnError
from latentnn.logger import Logger
from latentnn.replay import ReplayBuffer
from latentnn.runtime import Runtime, make_runtime
from latentnn.train import Trainer

ROBOSUITE_TASKS = ("lift", "door", "stack", "move_can")
# keys that may differ between a checkpoint and the run that resumes it
RESUMABLE_KEYS = {
    "train.steps",
    "train.device",
    "train.num_threads",
    "train.log_every",
    "train.checkpoint_every",
    "train.checkpoint_minutes",
    "env.min_step_s",  # how long a step takes, not what it does
    "train.release_eval_every",  # evaluations only: the state they save is the same
    "train.release_eval_episodes",
    "train.video_every_evals",
    "train.video_size",
    "train.fast_cpu",
    "agent.encoder_chunk",  # how the encoder splits a batch: the same update
    "agent.compile",  # the same networks, compiled or not
    # how acting and learning are scheduled; the state they save is the same
    "train.mode",
    "train.max_lag",
    "train.pause_for_model",
    "train.stop_at_success",
    "train.eval_lead",
    # where and how patiently the robot server is reached, not what it does
    "robot.address",
    "robot.timeout_s",
    "robot.reset_timeout_s",
    "robot.connect_timeout_s",
    "robot.recover_timeout_s",
    "preset",
}


def make_task_env(cfg: Config, seed: int):
    from latentnn.envs import make_env

    e = cfg.env
    kwargs: dict[str, Any] = {}
    if e.task in ROBOSUITE_TASKS:
        kwargs = {"shadows": not e.fast_render, "reflections": not e.fast_render}
    elif e.task == "robot":
        kwargs = {"robot": cfg.robot}
    return make_env(
        e.task,
        image_size=e.image_size,
        seed=seed,
        max_steps=e.max_steps,
        r_done=e.r_done,
        r_live=e.r_live,
        fixed_length=e.fixed_length,
        min_step_s=e.min_step_s,
        **kwargs,
    )


def load_run_demos(cfg: Config, path: Path | None):
    episodes = _load_run_demos(cfg, path)
    if cfg.env.fixed_length:
        # demos were recorded ending at the goal; in fixed-length episodes the goal does not
        # terminate, so their last step bootstraps (from the stored final frame) like an
        # online goal step instead of being worth r_done alone
        for ep in episodes:
            ep.terminated = np.zeros_like(ep.terminated)
    return episodes


def _load_run_demos(cfg: Config, path: Path | None):
    if path is None:
        if cfg.train.method != "rad" or use_exploration(cfg):
            raise LatentnnError(
                f"method {cfg.train.method} needs demonstrations: pass --demos FILE "
                f"(make one with `latentnn collect --task {cfg.env.task}`)"
            )
        return []
    from latentnn.demos.io import load_demos

    task = cfg.env.task
    if task == "robot" and cfg.robot.sim_task:
        # a simulated robot renders as the in-process task does: its scripted demos fit
        episodes, meta = load_demos(Path(path), image_size=cfg.env.image_size)
        if meta["task"] not in ("robot", cfg.robot.sim_task):
            raise LatentnnError(
                f"{path} holds {meta['task']} demos, not robot or {cfg.robot.sim_task} ones"
            )
        return episodes
    episodes, _ = load_demos(Path(path), image_size=cfg.env.image_size, task=task)
    return episodes


def config_diff(
    saved: dict[str, Any],
    current: dict[str, Any],
    prefix: str = "",
    defaults: dict[str, Any] | None = None,
) -> list[str]:
    """The fields that differ, as lines. A field the checkpoint's config lacks (written
    before the field existed) counts as what that older run did: its default, or the
    value that run used (``config.saved_before``)."""
    if defaults is None:
        defaults = to_dict(Config())
        for dotted, value in saved_before(saved).items():
            section, key = dotted.split(".")
            defaults[section][key] = value
    out = []
    for key in sorted(set(saved) | set(current)):
        name = f"{prefix}{key}"
        a, b = saved.get(key, defaults.get(key)), current.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            out += config_diff(a, b, f"{name}.", defaults.get(key) or {})
        elif a != b and name not in RESUMABLE_KEYS:
            out.append(f"{name}: checkpoint {a!r} vs now {b!r}")
    return out


def build_model_stage(cfg: Config, demos, obs_shape, runtime: Runtime):
    """The latent model + ADM index + exploration reward (method ``full``)."""
    from latentnn.latent.stage import LatentStage

    return LatentStage(cfg, demos, obs_shape, runtime)


def _used_action_dims(cfg: Config) -> int:
    """The action dims the run's task uses (``config.sim_task``: a real robot or the
    kinematic ``point`` arm use the robot's full action)."""
    from latentnn.envs import used_action_dims

    return used_action_dims(sim_task(cfg))


def make_agent(
    cfg: Config,
    obs_shape,
    action_dim: int,
    runtime: Runtime,
    reward_hook=None,
    num_demo_steps: int = 0,
):
    """The agent of a run (SAC with value clipping per method, or ``modem``'s world
    model), on the runtime's fast path."""
    from latentnn.agent.sac import SACAgent, identity_reward

    if cfg.train.method == "dreamerv2":
        from latentnn.agent.dreamer import DreamerAgent

        used = _used_action_dims(cfg) if cfg.dreamer.act_used_actions else None
        return DreamerAgent(
            cfg.dreamer, obs_shape, action_dim, cfg.agent.gamma, runtime.device, used
        )
    if cfg.train.method == "modem":
        from latentnn.agent.modem import ModemAgent

        return ModemAgent(
            cfg.modem,
            obs_shape,
            action_dim,
            cfg.env.crop_size,
            strides(cfg.agent.encoder_strides),
            cfg.agent.gamma,
            runtime.device,
            autocast_dtype=runtime.autocast_dtype,
            channels_last=runtime.channels_last,
            num_demo_steps=num_demo_steps,
            used_action_dims=_used_action_dims(cfg) if cfg.modem.plan_used_actions else None,
        )

    cls, extra = SACAgent, {}
    if cfg.train.method == "coder":
        from latentnn.agent.coder import CoderAgent

        cls, extra = CoderAgent, {"coder": cfg.coder}
    agent = cls(
        cfg.agent,
        obs_shape,
        action_dim,
        cfg.env.crop_size,
        value_bounds(cfg) if cfg.agent.value_clip else None,
        runtime.device,
        autocast_dtype=runtime.autocast_dtype,
        channels_last=runtime.channels_last,
        reward_hook=reward_hook or identity_reward,
        used_action_dims=_used_action_dims(cfg) if cfg.agent.act_used_actions else None,
        **extra,
    )
    # the run's own evaluations act online when the averaged policy is evaluated beside
    agent.eval_averaged = not cfg.train.eval_average_beside
    return agent


def build_trainer(
    cfg: Config, demos_path: Path | None, run_dir: Path, resume: bool = False, progress: bool = True
) -> Trainer:
    run_dir = Path(run_dir)
    ckpt = find_checkpoint(run_dir)
    if ckpt is not None and not resume:
        raise LatentnnError(
            f"{run_dir} already holds a run: pass --resume to continue it or "
            f"choose another --run-dir"
        )
    state = None
    if ckpt is not None:
        state = load_state(ckpt)
        diff = config_diff(state["config"], to_dict(cfg))
        if diff:
            raise LatentnnError(
                f"checkpoint in {run_dir} is from another config ({'; '.join(diff)})"
                f"; resume with the same options or use a new --run-dir"
            )
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.yaml").write_text(yaml.safe_dump(to_dict(cfg), sort_keys=False))

    seed = cfg.train.seed
    torch.manual_seed(seed)
    np.random.seed(seed)
    runtime = make_runtime(cfg.train)
    demos = load_run_demos(cfg, demos_path)
    (run_dir / "demos.json").write_text(
        json.dumps(
            {
                "demo_file": str(demos_path) if demos_path else None,
                "num_demos": len(demos),
                "demo_steps": sum(ep.length for ep in demos),
            }
        )
    )
    env = make_task_env(cfg, seed)
    obs_shape = env.observation_space.shape
    action_dim = env.action_space.shape[0]
    buffer = ReplayBuffer(obs_shape, action_dim, cfg.replay.capacity, demos)
    model_stage = (
        build_model_stage(cfg, demos, obs_shape, runtime) if use_exploration(cfg) else None
    )
    agent = make_agent(
        cfg,
        obs_shape,
        action_dim,
        runtime,
        model_stage.reward if model_stage else None,
        buffer.num_demo_transitions,
    )
    logger = Logger(run_dir, cfg.train.steps, progress=progress)
    if cfg.train.mode == "async":
        from latentnn.parallel.learner import AsyncTrainer

        env.close()  # the actor process builds its own
        trainer = AsyncTrainer(cfg, None, agent, buffer, logger, run_dir, model_stage)
    else:
        trainer = Trainer(cfg, env, agent, buffer, logger, run_dir, model_stage)
    if state is not None:
        try:
            buffer.load(ckpt, state["replay"])
        except (OSError, ValueError) as e:
            raise LatentnnError(
                f"checkpoint replay in {ckpt} does not fit this run ({e})"
            ) from None
        trainer.load_state_dict(state)
        logger.truncate_after(
            trainer.counters.step, also_at=("model",) if trainer.phase_pending else ()
        )
        logger.message(f"resumed {run_dir} at step {trainer.counters.step}")
    logger.message(
        f"latentnn: {cfg.env.task} {cfg.train.method} preset={cfg.preset} "
        f"seed={seed} on {runtime.describe()}; {len(demos)} demos "
        f"({buffer.num_demo_transitions} steps); replay "
        f"{buffer.bytes_per_transition() / 1024:.1f} KiB/transition"
    )
    return trainer


def load_run_config(run_dir: Path) -> Config:
    path = Path(run_dir) / "config.yaml"
    if not path.exists():
        raise LatentnnError(f"{run_dir} is not a run folder (no config.yaml)")
    return from_dict(yaml.safe_load(path.read_text()))
