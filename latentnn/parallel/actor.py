"""The actor process of the asynchronous loop: it owns the env and steps it.

It acts with the newest weights on the ``WeightBoard``, sends every reset and step to
the learner over a bounded queue (the learner owns the replay buffer: one insert
path), runs the evaluations (deterministic episodes, and their videos) and waits only
where the learner says so (``allowed_step``: the max-lag rule, or a paused model
phase). Every wait is a short sleep or a put with a timeout that re-checks the stop
event and the parent, so the actor never hangs: it ends when the learner sets
``stop``, and on its own when the learner process is gone.

Messages (tuples, first item the kind):
  ("reset", obs)                                    first frame of an episode
  ("step", action, reward, next_obs, terminated, truncated, success, version, env_ms,
   metrics)                                         metrics: the env's info["metrics"] or None
  ("eval_start", num_episodes)                      an evaluation begins
  ("eval_episode", episodes_done)                   during an evaluation (progress)
  ("eval", metrics, averaged)                       after ``train.eval_every`` episodes;
                                                    averaged: the averaged policy on the
                                                    same episodes and weights
                                                    (``train.eval_average_beside``), or None
  ("eval_release", metrics, release_evals)          a release-protocol evaluation
                                                    (``train.release_eval_every``)
  ("done",)                                         the step budget is reached
  ("error", text)                                   the actor failed (traceback)
"""

from __future__ import annotations

import contextlib
import queue
import signal
import sys
import time
import traceback
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from latentnn.config import Config
from latentnn.runtime import watch_parent

PUT_TIMEOUT_S = 0.5
WAIT_POLL_S = 0.002
NO_LIMIT = 2**62


@dataclass
class ActorSpec:
    """What the actor needs to start (or resume) acting."""

    cfg: Config
    run_dir: str
    start_step: int
    start_episode: int
    start_num_evals: int
    parent_pid: int
    start_release_evals: int = 0


@dataclass
class Channels:
    """The shared objects between learner and actor (made by the learner)."""

    transitions: object  # ctx.Queue, bounded
    stop: object  # ctx.Event
    allowed_step: object  # ctx.Value("q"): the actor may act while its step < this
    board: object  # WeightBoard


def pull_weights(board, nets: dict, agent, have: int, step: int) -> int:
    """The newest weights from ``board`` into the actor's networks (``WeightBoard.pull``);
    the agent's update count follows the version it now holds, as the learner's agent's
    did when it published them (an averaged eval policy acts only once there has been an
    update), and a planner's schedules follow the actor's env ``step`` (modem), not the
    learner's, which is behind by the policy lag."""
    version = board.pull(nets, have)
    agent.num_updates = max(version, 0)
    if hasattr(agent, "acting_step"):
        agent.acting_step = step
    return version


class _Sender:
    def __init__(self, ch: Channels) -> None:
        self.q, self.stop = ch.transitions, ch.stop

    def __call__(self, msg: tuple) -> bool:
        """Put ``msg``; False once ``stop`` is set (the learner wants no more)."""
        while not self.stop.is_set():
            try:
                self.q.put(msg, timeout=PUT_TIMEOUT_S)
                return True
            except queue.Full:
                continue
        return False


def actor_main(spec: ActorSpec, ch: Channels) -> None:
    """Entry point of the actor process."""
    # Ctrl-C (and a SIGTERM to the process group) reach both processes: the learner
    # handles them and checkpoints; the actor just stops acting
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, lambda signum, frame: ch.stop.set())
    # the learner gone (kill -9 included): nobody will set stop
    watch_parent(spec.parent_pid, ch.stop.set, grace_s=5.0, poll_s=0.5)
    # at exit, do not wait to flush messages the learner will never read
    ch.transitions.cancel_join_thread()
    send = _Sender(ch)
    try:
        _act(spec, ch, send)
    except Exception:  # noqa: BLE001 - hand any failure to the learner, which reports it
        send(("error", traceback.format_exc()))
        # stay until the learner has read it and set stop (or is gone: the watchdog):
        # exiting now could drop the message still in the queue's feeder thread
        while not ch.stop.wait(timeout=PUT_TIMEOUT_S):
            pass
        sys.exit(1)


def _act(spec: ActorSpec, ch: Channels, send: _Sender) -> None:
    from latentnn.run import make_agent, make_task_env
    from latentnn.runtime import make_runtime
    from latentnn.train import (
        EVAL_SEED_BASE,
        RELEASE_EVAL_SEED_BASE,
        averaged_policy,
        episode_success,
        evaluate,
        release_eval_due,
        train_reset_seed,
    )

    cfg, t_cfg = spec.cfg, spec.cfg.train
    runtime = make_runtime(replace(t_cfg, num_threads=1))
    env = make_task_env(cfg, t_cfg.seed)  # every reset is seeded below, as in sync mode
    # the actor only acts (batch 1): compiling its encoder would cost ~45 s for nothing
    acting = replace(cfg, agent=replace(cfg.agent, compile=False))
    agent = make_agent(acting, env.observation_space.shape, env.action_space.shape[0], runtime)
    nets = agent.acting_modules()
    torch.manual_seed(t_cfg.seed * 1_000_003 + spec.start_step)
    rng = np.random.default_rng([t_cfg.seed, spec.start_step])
    step, episode, num_evals = spec.start_step, spec.start_episode, spec.start_num_evals
    version = pull_weights(ch.board, nets, agent, -1, step)
    release_evals = spec.start_release_evals

    def reset() -> np.ndarray:
        obs, _ = env.reset(seed=train_reset_seed(t_cfg.seed, episode))
        agent.begin_episode()
        send(("reset", obs))
        return obs

    def run_eval(
        n: int, seed: int, video: Path | None = None, averaged_too: bool = False
    ) -> tuple[dict[str, float] | None, dict[str, float] | None]:
        """n deterministic episodes with the newest weights, and (``averaged_too``) the
        same episodes by the averaged networks of those weights; (None, None): stopped
        meanwhile."""
        nonlocal version
        version = pull_weights(ch.board, nets, agent, version, step)
        send(("eval_start", n * (1 + averaged_too)))

        def play(averaged: bool) -> dict[str, float] | None:
            before = n * averaged  # episodes already played in this evaluation
            with averaged_policy(agent) if averaged else contextlib.nullcontext():
                metrics = evaluate(
                    env, agent, n, seed, None if averaged else video,
                    lambda done: send(("eval_episode", before + done)), ch.stop.is_set,
                    t_cfg.video_size,
                )  # fmt: skip
            if metrics is not None:
                metrics["eval/policy_version"] = float(version)
            return metrics

        metrics = play(False)
        averaged = play(True) if metrics is not None and averaged_too else None
        if metrics is None or (averaged_too and averaged is None):
            return None, None
        return metrics, averaged

    obs = reset()
    while step < t_cfg.steps and not ch.stop.is_set():
        while step >= ch.allowed_step.value and not ch.stop.is_set():
            time.sleep(WAIT_POLL_S)  # the learner is max_lag behind, or a paused phase
        if ch.stop.is_set():
            break
        version = pull_weights(ch.board, nets, agent, version, step)
        t0 = time.perf_counter()
        if step < t_cfg.num_seed_steps:
            action, acted_by = rng.uniform(-1, 1, env.action_space.shape).astype(np.float32), -1
        else:
            action, acted_by = agent.act(obs), version
        next_obs, reward, term, trunc, info = env.step(action)
        env_ms = 1000 * (time.perf_counter() - t0)
        step += 1
        done = term or trunc
        success = float(episode_success(info))
        metrics = info.get("metrics") or None
        step_msg = (
            "step",
            action,
            reward,
            next_obs,
            term,
            trunc,
            success,
            acted_by,
            env_ms,
            metrics,
        )
        if not send(step_msg):
            break
        obs = next_obs
        if done:
            episode += 1
            if episode % t_cfg.eval_every == 0:
                video = None
                if t_cfg.video_every_evals and num_evals % t_cfg.video_every_evals == 0:
                    video = Path(spec.run_dir) / "videos" / f"eval_{step:07d}.mp4"
                seed = EVAL_SEED_BASE + 1000 * num_evals
                metrics, averaged = run_eval(
                    t_cfg.num_eval_episodes, seed, video, t_cfg.eval_average_beside
                )
                if metrics is None:  # stopped during the evaluation
                    break
                num_evals += 1
                send(("eval", metrics, averaged))
            if release_eval_due(t_cfg, step, release_evals):
                release_evals = step // t_cfg.release_eval_every
                seed = RELEASE_EVAL_SEED_BASE + 1000 * release_evals
                metrics, _ = run_eval(t_cfg.release_eval_episodes, seed)
                if metrics is None:
                    break
                send(("eval_release", metrics, release_evals))
            obs = reset()
    send(("done",))
    while not ch.stop.wait(timeout=PUT_TIMEOUT_S):
        pass  # the learner reads what is queued, then sets stop
    env.close()
