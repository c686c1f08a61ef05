"""The training loop, evaluation and checkpoint/resume.

``train`` is wired from objects passed in (env, agent, buffer, logger, and an
optional latent-model stage), so tests drive the real loop with the fake env.
The loop only talks to the agent through ``act`` and ``update``.
"""

from __future__ import annotations

import contextlib
import math
import signal
import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch

from latentnn.checkpoint import save_checkpoint
from latentnn.config import Config, TrainConfig, to_dict
from latentnn.logger import Logger
from latentnn.replay import ReplayBuffer

EVAL_SEED_BASE = 1_000_000
RELEASE_EVAL_SEED_BASE = 5_000_000  # release-protocol evals: other start states
HIGH_TRAIN_SEED_BASE = 1_000_000_000  # training resets of run seeds >= 10 (below)
# a latent-model phase offers its state every this many updates; a checkpoint is written
# from it when train.checkpoint_minutes have passed since the last one
PHASE_OFFER_EVERY = 10


def train_reset_seed(seed: int, episode: int) -> int:
    """The env seed of training episode ``episode`` of run seed ``seed``.

    Run seeds 0-9 keep ``seed * 100_003 + episode`` (under the eval bases for any run of
    fewer than 100k episodes); larger run seeds start at ``HIGH_TRAIN_SEED_BASE``, so that
    their training episodes never replay an evaluation's start states (seed 10 alone
    would otherwise reach EVAL_SEED_BASE + 1000 at its 970th episode)."""
    base = seed * 100_003
    return base + episode if seed < 10 else HIGH_TRAIN_SEED_BASE + base + episode


class Agent(Protocol):
    num_updates: int  # the policy version: SAC updates so far

    pretrain_progress: tuple[int, int]  # (done, total) pre-training updates before RL

    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray: ...
    def begin_episode(self) -> None: ...  # planners and recurrent models reset here
    def acting_modules(self) -> dict[str, torch.nn.Module]: ...
    def update(self, batch: Any, step: int) -> dict[str, float]: ...
    def state_dict(self) -> dict: ...
    def load_state_dict(self, state: dict) -> None: ...


class ModelStage(Protocol):
    """Latent model + exploration reward: retrained on a schedule by the loop."""

    def fit(
        self,
        buffer: ReplayBuffer,
        rng: np.random.Generator,
        progress=None,
        should_stop=None,
        **resumable: Any,
    ) -> dict[str, float]: ...
    def state_dict(self) -> dict: ...
    def load_state_dict(self, state: dict) -> None: ...


@dataclass
class Counters:
    step: int = 0
    episode: int = 0
    num_evals: int = 0
    release_evals: int = 0  # multiples of train.release_eval_every evaluated (or passed)
    last_model_step: int = -1
    model_phases: int = 0  # latent-model phases finished
    last_phase_steps: int = 0  # env steps acted while the last phase ran (async only)
    elapsed: float = 0.0  # wall seconds over all sessions of the run
    last_success_rate: float = float("nan")
    unowed_steps: int = 0  # async: env steps acted during model phases (owed no updates)
    history: dict[str, list] = field(default_factory=lambda: {"eval_step": [], "eval_success": []})


class _StopFlag:
    """Turns SIGINT/SIGTERM into a flag the loop checks between steps."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._old: dict[int, Any] = {}

    def __enter__(self) -> _StopFlag:
        for s in (signal.SIGINT, signal.SIGTERM):
            try:
                self._old[s] = signal.signal(s, self._handle)
            except ValueError:  # not the main thread: leave signals alone
                pass
        return self

    def _handle(self, signum, frame) -> None:
        self.signum = signum

    def __exit__(self, *exc) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)


def evaluate(
    env,
    agent: Agent,
    num_episodes: int,
    seed: int,
    video_path: Path | None = None,
    progress: Callable[[int], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
    video_size: int = 0,
) -> dict[str, float] | None:
    """Deterministic-action episodes; optional mp4 of the first (both cameras).
    ``progress(episodes_done)`` is called after each episode. ``should_stop()`` is asked
    before each episode: True abandons the evaluation (Ctrl-C must not wait for tens of
    episodes) and returns None, since a part of the episodes is not the eval.
    ``video_size``: camera side of the video frames in pixels (0 = the observation's).
    Runs on a fork of torch's random state: a planner's or a recurrent model's sampling
    during evaluation leaves training's random stream as it was."""
    with torch.random.fork_rng(devices=list(range(torch.cuda.device_count()))):
        return _episodes(
            env, agent, num_episodes, seed, video_path, progress, should_stop, video_size
        )


def _episodes(env, agent, num_episodes, seed, video_path, progress, should_stop, video_size):
    """``evaluate``'s episodes (its arguments)."""
    returns, successes, lengths, frames = [], [], [], []
    for i in range(num_episodes):
        if should_stop is not None and should_stop():
            return None
        obs, info = env.reset(seed=seed + i)
        agent.begin_episode()
        done, ret, n = False, 0.0, 0
        if video_path is not None and i == 0:
            frames.append(env.render(video_size or None))
        while not done:
            obs, r, term, trunc, info = env.step(agent.act(obs, deterministic=True))
            ret, n, done = ret + r, n + 1, term or trunc
            if video_path is not None and i == 0:
                frames.append(env.render(video_size or None))
        returns.append(ret)
        successes.append(float(episode_success(info)))
        lengths.append(n)
        if progress is not None:
            progress(i + 1)
    if frames:
        write_video(video_path, frames)
    return {
        "eval/success_rate": float(np.mean(successes)),
        "eval/return": float(np.mean(returns)),
        "eval/episode_length": float(np.mean(lengths)),
    }


def release_eval_due(t_cfg: TrainConfig, step: int, release_evals: int) -> bool:
    """A release-protocol evaluation is due at an episode end at ``step`` when a multiple of
    ``release_eval_every`` has been reached since the last (``release_evals`` of them)."""
    every = t_cfg.release_eval_every
    return every > 0 and step // every > release_evals


def as_eval(metrics: dict[str, float], ns: str) -> dict[str, float]:
    """``eval/*`` keys renamed ``<ns>/*`` (logged to <ns>.csv: ``eval_release``,
    ``eval_average``)."""
    return {k.replace("eval/", f"{ns}/", 1): v for k, v in metrics.items()}


@contextlib.contextmanager
def averaged_policy(agent: Agent):
    """Deterministic acts inside use the averaged networks (``agent.eval_average_tau``),
    also where the run's own evaluations act online (``train.eval_average_beside``)."""
    old, agent.eval_averaged = agent.eval_averaged, True
    try:
        yield
    finally:
        agent.eval_averaged = old


def episode_success(info: dict) -> bool:
    """Whether the episode that ``info`` ends succeeded: its last step, or any step of a
    fixed-length episode (``env.fixed_length``)."""
    return bool(info["episode_success"])


def write_video(path: Path, frames: list[np.ndarray], fps: int = 10) -> None:
    import imageio.v2 as imageio

    path.parent.mkdir(parents=True, exist_ok=True)
    # macro_block_size=1 keeps odd sizes like 64 x 128 without resizing
    imageio.mimsave(path, frames, fps=fps, macro_block_size=1)


class Trainer:
    def __init__(
        self,
        cfg: Config,
        env,
        agent: Agent,
        buffer: ReplayBuffer,
        logger: Logger,
        run_dir: Path,
        model_stage: ModelStage | None = None,
    ) -> None:
        self.cfg, self.env, self.agent, self.buffer = cfg, env, agent, buffer
        self.logger, self.run_dir, self.model_stage = logger, Path(run_dir), model_stage
        # an n-step batch carries its steps one by one when a per-transition bonus is
        # added to its rewards (the exploration bonus of each step it sums)
        self.step_windows = model_stage is not None and cfg.replay.n_step > 1
        self.counters = Counters()
        self._started = time.perf_counter()  # reset by run(), less the elapsed of a resume
        self.rng = np.random.default_rng(cfg.train.seed)
        self._acc: dict[str, list[float]] = defaultdict(list)
        self._stop: _StopFlag | None = None  # set while run() is running
        self._tick = (time.perf_counter(), 0, 0)  # (time, step, updates) of the last flush
        self._last_ckpt = (0, time.perf_counter())  # (step, time) of the last checkpoint
        # the latent-model phase's resumable state (ModelTrainer.fit) while one runs, or
        # after one was interrupted: a checkpoint keeps it and a resumed run goes on with it
        self._phase: dict[str, Any] | None = None

    # ---- checkpoint -------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {
            "config": to_dict(self.cfg),
            "counters": self.counters.__dict__.copy(),
            "agent": self.agent.state_dict(),
            "model": self.model_stage.state_dict() if self.model_stage else None,
            "latent_phase": self._phase,
            "numpy_rng": self.rng.bit_generator.state,
            "torch_rng": torch.get_rng_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.counters = Counters(**state["counters"])
        self.agent.load_state_dict(state["agent"])
        if self.model_stage is not None and state.get("model") is not None:
            self.model_stage.load_state_dict(state["model"])
            self._phase = state.get("latent_phase")
        self.rng.bit_generator.state = state["numpy_rng"]
        torch.set_rng_state(state["torch_rng"])

    @property
    def phase_pending(self) -> bool:
        """Whether the checkpoint this trainer resumed from left a latent-model phase
        unfinished (the run goes on with it first)."""
        return self._phase is not None

    def checkpoint(self) -> None:
        self.counters.elapsed = time.perf_counter() - self._started
        save_checkpoint(self.run_dir, self.state_dict(), self.buffer)
        self._last_ckpt = (self.counters.step, time.perf_counter())

    def checkpoint_due(self) -> bool:
        """``train.checkpoint_every`` env steps or ``train.checkpoint_minutes`` of wall
        clock since the last checkpoint (or since this process started the run)."""
        t_cfg, (step, at) = self.cfg.train, self._last_ckpt
        minutes = (time.perf_counter() - at) / 60
        return self.counters.step - step >= t_cfg.checkpoint_every or (
            0 < t_cfg.checkpoint_minutes <= minutes
        )

    # ---- loop ---------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        """Train until ``train.steps`` env steps; returns a summary dict."""
        cfg, c = self.cfg, self.counters
        t_cfg = cfg.train
        self._started = time.perf_counter() - c.elapsed
        self._tick = (time.perf_counter(), c.step, self.agent.num_updates)
        self._last_ckpt = (c.step, time.perf_counter())
        with _StopFlag() as stop:
            self._stop = stop
            self._maybe_pretrain()
            self._maybe_fit_model()
            obs = self._start_episode()
            ep_return, ep_len = 0.0, 0
            while c.step < t_cfg.steps and stop.signum is None:
                t0 = time.perf_counter()
                if c.step < t_cfg.num_seed_steps:
                    action = self.rng.uniform(-1, 1, self.env.action_space.shape).astype(np.float32)
                    version = -1
                else:
                    action, version = self.agent.act(obs), self.agent.num_updates
                next_obs, reward, term, trunc, info = self.env.step(action)
                self.buffer.add(action, reward, next_obs, term, version)
                c.step += 1
                ep_return, ep_len, obs = ep_return + reward, ep_len + 1, next_obs
                t1 = time.perf_counter()
                self._acc["time/env_ms"].append(1000 * (t1 - t0))
                self._record_env_metrics(info.get("metrics"))
                if self.updates_owed():
                    self._acc["time/policy_lag"].append(0.0)
                    while self.updates_owed():
                        self._update()
                    self._acc["time/update_ms"].append(1000 * (time.perf_counter() - t1))
                if term or trunc:
                    self._end_episode(ep_return, ep_len, episode_success(info))
                    if c.episode % t_cfg.eval_every == 0:
                        self._evaluate()
                        if self.reached_target():
                            break
                    if release_eval_due(t_cfg, c.step, c.release_evals):
                        self._evaluate_release()
                    if self.checkpoint_due():
                        self.checkpoint()
                    obs, ep_return, ep_len = self._start_episode(), 0.0, 0
                # after the episode's end is recorded: a checkpoint written in the phase
                # must not leave it out
                self._maybe_fit_model()
                if c.step % t_cfg.log_every == 0:
                    self._flush()
                self.logger.progress(
                    c.step, ep=str(c.episode), success=f"{c.last_success_rate:.2f}"
                )
            self._flush()
            self.checkpoint()
            interrupted = stop.signum is not None
        self.logger.close()
        return self.summary(interrupted)

    def reached_target(self) -> bool:
        """``train.stop_at_success``: the last eval reached it (the run ends there)."""
        target = self.cfg.train.stop_at_success
        return target > 0 and self.counters.last_success_rate >= target

    def summary(self, interrupted: bool) -> dict[str, Any]:
        c = self.counters
        return {
            "reached_target": self.reached_target(),
            "step": c.step,
            "episode": c.episode,
            "interrupted": interrupted,
            "last_success_rate": c.last_success_rate,
            "elapsed": c.elapsed,
            "eval_step": list(c.history["eval_step"]),
            "eval_success": list(c.history["eval_success"]),
        }

    # ---- pieces shared with the asynchronous learner (latentnn/parallel) -----------
    def update_target(self) -> int:
        """SAC updates the run should have done by now: updates_per_step x the env steps
        after ``update_after`` (less the steps acted during async model phases)."""
        t_cfg = self.cfg.train
        steps = self.counters.step - self.counters.unowed_steps
        if not (t_cfg.update_burst and self.counters.step >= t_cfg.update_after):
            steps -= t_cfg.update_after
        return math.floor(max(0, steps) * t_cfg.updates_per_step + 1e-9)

    def updates_owed(self) -> int:
        return max(0, self.update_target() - self.agent.num_updates)

    def _update(self) -> None:
        r, step = self.cfg.replay, self.counters.step
        frac = r.demo_fraction_at(step)
        horizon = getattr(self.agent, "sequence_horizon", 0)
        if horizon:  # a world model learns from sequences
            if getattr(self.agent, "whole_windows", False):
                slots = self.buffer.sample_sequence_slots(r.batch_size, frac, self.rng, horizon)
            else:
                slots = self.buffer.sample_slots(r.batch_size, frac, self.rng)
            batch = self.buffer.gather_sequences(
                slots, horizon, getattr(self.agent, "frame_stack", 1)
            )
        else:
            batch = self.buffer.sample(
                r.batch_size, frac, self.rng, r.n_step, self.cfg.agent.gamma, self.step_windows
            )
        for k, v in self.agent.update(batch, step).items():
            self._acc[k if "/" in k else f"train/{k}"].append(v)

    def _record_env_metrics(self, metrics: dict[str, float] | None) -> None:
        """Per-step figures an env reports in ``info["metrics"]`` (e.g. ``robot/`` keys)."""
        for k, v in (metrics or {}).items():
            self._acc[k].append(float(v))

    def _end_episode(self, ep_return: float, ep_len: int, success: bool) -> None:
        self.counters.episode += 1
        self._acc["train/episode_return"].append(ep_return)
        self._acc["train/episode_length"].append(ep_len)
        self._acc["train/success"].append(float(success))

    def _start_episode(self) -> np.ndarray:
        obs, _ = self.env.reset(seed=train_reset_seed(self.cfg.train.seed, self.counters.episode))
        self.agent.begin_episode()
        self.buffer.start_episode(obs)
        return obs

    def _stop_requested(self) -> bool:
        return self._signalled()

    def _signalled(self) -> bool:
        """Ctrl-C or SIGTERM came."""
        return self._stop is not None and self._stop.signum is not None

    def _maybe_pretrain(self) -> None:
        """An agent's pre-training on the demonstrations before RL (``coder``: its
        encoder; ``modem``: behaviour cloning), once."""
        done, total = self.agent.pretrain_progress
        if done >= total or not self.buffer.num_demo_transitions:
            return
        bar = self.logger.sub_bar(total, f"pre-training ({self.cfg.train.method})", unit="upd")
        bar.update(done)
        t0 = time.perf_counter()

        def progress(done: int, metrics: dict[str, float]) -> None:
            bar.update(1)
            if done % 50 == 0 and metrics:
                bar.set_postfix(loss=f"{next(iter(metrics.values())):.3f}")

        metrics = self.agent.pretrain(
            lambda n, rng: self.buffer.sample_steps(
                n, 1.0, rng, getattr(self.agent, "frame_stack", 1)
            ),
            self.rng,
            progress,
            self._stop_requested,
        )
        bar.close()
        self.logger.log(
            {
                **{f"pretrain/{k.partition('/')[2]}": v for k, v in metrics.items()},
                "pretrain/updates": float(self.agent.pretrain_progress[0]),
                "pretrain/seconds": time.perf_counter() - t0,
            },
            self.counters.step,
        )
        self.checkpoint()

    def _maybe_fit_model(self) -> None:
        c = self.counters
        if self.model_stage is None:
            return
        l_cfg = self.cfg.latent
        gap = l_cfg.model_every
        if c.model_phases == 1 and l_cfg.second_phase_after > 0:
            gap = l_cfg.second_phase_after
        due = c.last_model_step < 0 or c.step - c.last_model_step >= gap
        # a phase that would end at or after the budget's end trains a model nothing uses:
        # in the async loop the actor goes on acting while it runs, about as many steps as
        # in the last phase (a resumed run with a larger budget still gets it:
        # last_model_step is unchanged)
        ends_in_budget = c.step + c.last_phase_steps < self.cfg.train.steps
        if self._phase is not None or (due and ends_in_budget):
            self._fit_model()  # (a phase a checkpoint left unfinished goes on first)

    def _fit_model(self) -> None:
        c = self.counters
        resume, self._phase = self._phase, None
        # a resumed phase keeps the step it started at (its span counts from there)
        step_at_start = c.step if resume is None else resume.get("step_at_start", c.step)
        self.logger.message(
            f"step {c.step}: training the latent model on {len(self.buffer)} transitions"
        )
        from latentnn.latent.trainer import STOP_REASONS

        bar = self.logger.sub_bar(self.cfg.latent.max_updates, "latent model", "upd")

        def progress(updates: int, m: dict[str, float]) -> None:
            self._during_model_phase()
            if bar.disable:
                return
            bar.set_postfix(
                loss=f"{m.get('loss', float('nan')):.4g}",
                mse=f"{m.get('mse', float('nan')):.4f}",
                refresh=False,
            )
            bar.update(updates - bar.n)

        def offer(state: dict[str, Any]) -> None:
            # its tensors are the live ones: kept only while a checkpoint is written from
            # it, or once the phase has stopped for a signal (no update comes after that)
            state = {**state, "step_at_start": step_at_start}
            if self._signalled():
                self._phase = state
                return
            minutes = (time.perf_counter() - self._last_ckpt[1]) / 60
            if 0 < self.cfg.train.checkpoint_minutes <= minutes and self._may_checkpoint_in_phase():
                self._phase = state
                self.checkpoint()
                self._phase = None

        if resume is not None:
            self.logger.message(
                f"step {c.step}: the latent-model phase goes on from update "
                f"{resume['phase']['updates']}"
            )
        try:
            metrics = self.model_stage.fit(
                self.buffer,
                self.rng,
                progress=progress,
                should_stop=self._stop_requested,
                checkpoint=offer,
                checkpoint_every=PHASE_OFFER_EVERY,
                resume=resume,
            )
            code = metrics.get("model/stop_reason")
            reason = STOP_REASONS[int(code)] if code is not None else "?"
            if not bar.disable:
                bar.set_postfix_str(", ".join(filter(None, (bar.postfix, f"stop={reason}"))))
        finally:
            bar.close()
        if reason == "interrupted" and self._signalled():
            # self._phase holds where it stopped: the checkpoint at the end keeps it and
            # --resume goes on from there (its model.csv row is written when it ends)
            self.logger.message(
                f"step {c.step}: latent model interrupted after "
                f"{int(metrics.get('model/updates', 0))} updates"
            )
            return
        self._phase = None
        if reason != "interrupted":  # (stopped by train.stop_at_success: the run ends)
            # counted from the phase's end: in async mode the actor acts during a phase,
            # and a phase that spans model_every steps must not start the next at once
            c.last_phase_steps = c.step - step_at_start
            c.last_model_step = c.step
            c.model_phases += 1
        self.logger.log(metrics, c.step)
        self.logger.message(
            f"step {c.step}: latent model {int(metrics.get('model/updates', 0))} updates in "
            f"{metrics.get('model/seconds', 0.0):.0f} s (stop: {reason}), held-out loss "
            f"{metrics.get('model/val_loss', float('nan')):.1f}, epsilon "
            f"{metrics.get('model/epsilon', float('nan')):.3g}"
        )

    def _during_model_phase(self) -> None:
        """Called after every latent-model update (the async learner takes in the
        actor's transitions here)."""

    def _may_checkpoint_in_phase(self) -> bool:
        """Whether a checkpoint may be written now, in a latent-model phase."""
        return True

    def _evaluate(self) -> None:
        c, t_cfg = self.counters, self.cfg.train
        video = None
        if t_cfg.video_every_evals and c.num_evals % t_cfg.video_every_evals == 0:
            video = self.run_dir / "videos" / f"eval_{c.step:07d}.mp4"
        seed, n = EVAL_SEED_BASE + 1000 * c.num_evals, t_cfg.num_eval_episodes
        metrics = self._play(n, seed, "eval", video)
        averaged = None
        if metrics is not None and t_cfg.eval_average_beside:
            # the same episodes by the averaged policy; both are recorded or neither, so
            # a resumed run's eval.csv and eval_average.csv stay paired row by row
            averaged = self._play(n, seed, "eval (averaged policy)", averaged=True)
        if metrics is None or (t_cfg.eval_average_beside and averaged is None):
            return  # abandoned on Ctrl-C / SIGTERM
        self._record_eval(metrics, averaged)

    def _evaluate_release(self) -> None:
        """``train.release_eval_every``: the authors' protocol, beside the run's own eval."""
        c, t_cfg = self.counters, self.cfg.train
        seed = RELEASE_EVAL_SEED_BASE + 1000 * (c.step // t_cfg.release_eval_every)
        metrics = self._play(t_cfg.release_eval_episodes, seed, "eval (release protocol)")
        if metrics is not None:
            self._record_release_eval(metrics, c.step // t_cfg.release_eval_every)

    def _play(
        self, n: int, seed: int, label: str, video: Path | None = None, averaged: bool = False
    ) -> dict[str, float] | None:
        """``n`` evaluation episodes from ``seed`` under a progress bar, with the averaged
        networks if ``averaged``; None if abandoned."""
        bar = self.logger.sub_bar(n, label, "ep")
        try:
            with averaged_policy(self.agent) if averaged else contextlib.nullcontext():
                return evaluate(
                    self.env, self.agent, n, seed, video, bar.update, self._stop_requested,
                    self.cfg.train.video_size,
                )  # fmt: skip
        finally:
            bar.close()

    def _record_release_eval(self, metrics: dict[str, float], release_evals: int) -> None:
        self.counters.release_evals = release_evals
        self._log_side_eval(metrics, "eval_release", "release-protocol")

    def _log_side_eval(self, metrics: dict[str, float], ns: str, what: str) -> None:
        """Log an evaluation beside the run's own to ``<ns>.csv``."""
        c = self.counters
        metrics = {**as_eval(metrics, ns), f"{ns}/episode": c.episode}
        metrics[f"{ns}/wall_clock_s"] = time.perf_counter() - self._started
        self.logger.log(metrics, c.step)
        self.logger.message(
            f"step {c.step}: {what} eval success {metrics[f'{ns}/success_rate']:.2f}"
        )

    def _record_eval(
        self, metrics: dict[str, float], averaged: dict[str, float] | None = None
    ) -> None:
        """The run's own evaluation, and the averaged policy's on the same episodes
        (``train.eval_average_beside``)."""
        c = self.counters
        c.num_evals += 1
        c.last_success_rate = metrics["eval/success_rate"]
        c.history["eval_step"].append(c.step)
        c.history["eval_success"].append(c.last_success_rate)
        metrics["eval/episode"] = c.episode
        # wall seconds of the run so far (all sessions, this eval included)
        metrics["eval/wall_clock_s"] = time.perf_counter() - self._started
        self.logger.log(metrics, c.step)
        self.logger.message(
            f"step {c.step}: eval success {c.last_success_rate:.2f} "
            f"return {metrics['eval/return']:.1f} ({metrics['eval/wall_clock_s'] / 60:.1f} min)"
        )
        if averaged is not None:
            self._log_side_eval(averaged, "eval_average", "averaged-policy")

    def _flush(self) -> None:
        """Log the means of what accumulated since the last flush, with the env steps/s
        and the realised SAC updates per env step over that window."""
        now, step, updates = time.perf_counter(), self.counters.step, self.agent.num_updates
        t, s, u = self._tick
        if step > s:
            self._acc["time/steps_per_sec"].append((step - s) / max(now - t, 1e-9))
            self._acc["time/updates_per_step"].append((updates - u) / (step - s))
        self._tick = (now, step, updates)
        if torch.cuda.is_available() and torch.cuda.max_memory_allocated() > 0:
            # the learner's peak GPU memory so far (the paper preset's footprint)
            self._acc["time/gpu_peak_gib"].append(torch.cuda.max_memory_allocated() / 2**30)
        if self._acc:
            self.logger.log(
                {k: float(np.mean(v)) for k, v in self._acc.items()}, self.counters.step
            )
            self._acc.clear()
