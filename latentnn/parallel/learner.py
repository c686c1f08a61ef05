"""The asynchronous loop (``train.mode async``): the learner side.

The learner (this process) owns the replay buffer, the agent's networks and
optimizers, the latent model, the logger and the checkpoints; the actor process
(``actor.py``) owns the env. Transitions flow one way, actor -> queue -> buffer;
weights flow the other way through the newest-only ``WeightBoard``.

Processes, not threads, by measurement (benchmarks/results/async_probe.md, Lift, cpu
preset, 2 cores): with two threads the env steps 21.7/s but the learner gets 4.5
updates/s, because robosuite's per-step Python (controller, observables) holds the
GIL; with two processes it is 15.6 env steps/s and 13.4 updates/s, against 6.3 of
each in the sync loop. The cost is one pickled frame per step on a queue (24 KiB at
64 px), which is noise beside a step.

Update-to-data control (``train.updates_per_step``, ``train.max_lag``): the learner
updates while it owes updates (``Trainer.update_target``) and otherwise waits for
transitions; it tells the actor how far it may go (``allowed_step``) so that the lag
never passes ``max_lag`` updates (0: the actor never waits). Steps acted while the
latent model trains are owed no updates (``Counters.unowed_steps``): the actor keeps
acting through a model phase, and catching up afterwards would only move the pause
(``train.pause_for_model`` stops the actor instead, the paper's protocol). The first
phase, on the demonstrations alone, always runs before acting starts.
"""

from __future__ import annotations

import math
import os
import queue
import time
from typing import Any

import torch

from latentnn.errors import LatentnnError
from latentnn.parallel.actor import NO_LIMIT, ActorSpec, Channels, actor_main
from latentnn.parallel.weights import WeightBoard
from latentnn.train import Trainer, _StopFlag, release_eval_due

QUEUE_SIZE = 256  # messages (one per env step): a bounded queue, ~6 MiB at 64 px
DRAIN_MAX = 64  # messages taken in per learner turn, so updates are never starved
WAIT_S = 0.05  # the longest the learner blocks on an empty queue before re-checking
JOIN_TIMEOUT_S = 10.0


class ActorFailed(LatentnnError):
    pass


class AsyncTrainer(Trainer):
    """``Trainer`` with acting moved to a process; built by ``run.build_trainer``
    (``env`` is None here: the actor builds its own)."""

    _target_hit = False  # an eval reached train.stop_at_success (set per run)

    def run(self) -> dict[str, Any]:
        cfg, c = self.cfg, self.counters
        self._started = time.perf_counter() - c.elapsed
        self._tick = (time.perf_counter(), c.step, self.agent.num_updates)
        self._last_ckpt = (c.step, time.perf_counter())
        # the actor takes one core; by default the learner the rest (an explicit
        # train.num_threads is the learner's own)
        if cfg.train.num_threads == 0:
            torch.set_num_threads(max(1, torch.get_num_threads() - 1))
        with _StopFlag() as stop:  # one flag from pre-training to the last update
            self._stop = stop
            # before acting: the first policy uses the pre-trained encoder; a Ctrl-C /
            # SIGTERM during it ends the run (it checkpoints what it did)
            self._maybe_pretrain()
            if stop.signum is not None:
                self.logger.close()
                return self.summary(True)
            self._start_actor()
            try:
                self._loop()
                interrupted = stop.signum is not None
            except ActorFailed:
                self._shutdown_actor()
                self.checkpoint()  # keep every transition taken in so far
                raise
            finally:
                if self._eval_bar is not None:
                    self._eval_bar.close()
                self._shutdown_actor()
        self._flush()
        self.checkpoint()
        self.logger.close()
        return self.summary(interrupted)

    def _start_actor(self) -> None:
        """The weight board, the channels and the actor process."""
        c, cfg = self.counters, self.cfg
        ctx = torch.multiprocessing.get_context("spawn")
        self._nets = self.agent.acting_modules()
        board = WeightBoard(self._nets, ctx)
        board.publish(self._nets, self.agent.num_updates)
        self._ch = Channels(
            ctx.Queue(maxsize=QUEUE_SIZE), ctx.Event(), ctx.Value("q", 0, lock=False), board
        )
        self._in_model_phase, self._actor_done = False, False
        self._ep_return, self._ep_len, self._episode_ended = 0.0, 0, False
        self._eval_bar, self._eval_total = None, cfg.train.num_eval_episodes
        self._evals_owed, self._checkpoint_wanted = 0, False  # see _loop
        self._target_hit = False
        self._actor_evaluating = False
        self._set_allowed()
        spec = ActorSpec(
            cfg, str(self.run_dir), c.step, c.episode, c.num_evals, os.getpid(), c.release_evals
        )
        self._proc = ctx.Process(target=actor_main, args=(spec, self._ch), name="latentnn-actor")
        self._proc.start()
        # the learner never puts: closing its copy of the write end makes a read from an
        # actor that died half-way through a message fail (EOFError) instead of blocking
        writer = getattr(self._ch.transitions, "_writer", None)
        if writer is not None:
            writer.close()

    def _loop(self) -> None:
        c, t_cfg = self.counters, self.cfg.train
        last_log = c.step // t_cfg.log_every
        self._maybe_fit_model()
        while not self._stop_requested():
            self._drain(block=not self._may_update())
            if self._actor_done and c.step >= t_cfg.steps and self.updates_owed() == 0:
                break
            if self._target_hit:  # train.stop_at_success, checked at each new eval
                break
            if self._may_update():
                t0 = time.perf_counter()
                self._update()
                self._ch.board.publish(self._nets, self.agent.num_updates)
                self._acc["time/update_ms"].append(1000 * (time.perf_counter() - t0))
            self._set_allowed()
            self._maybe_fit_model()
            # at an episode end, once the evaluations the actor runs there are in: a
            # checkpoint before them would have a resumed run evaluate that point again
            if self._episode_ended and self.checkpoint_due():
                self._checkpoint_wanted = True
            self._episode_ended = False
            if self._checkpoint_wanted and self._evals_owed == 0:
                self.checkpoint()
                self._checkpoint_wanted = False
            if c.step // t_cfg.log_every > last_log:  # crossed a multiple of log_every
                self._flush()
                last_log = c.step // t_cfg.log_every
            self.logger.progress(c.step, ep=str(c.episode), success=f"{c.last_success_rate:.2f}")

    # ---- messages from the actor ------------------------------------------------
    def _drain(self, block: bool) -> None:
        """Take in up to ``DRAIN_MAX`` queued messages; if ``block``, wait up to
        ``WAIT_S`` for the first."""
        for i in range(DRAIN_MAX):
            if self._target_hit:
                return  # take in nothing after the eval that ends the run
            try:
                msg = (
                    self._ch.transitions.get(timeout=WAIT_S)
                    if block and i == 0
                    else (self._ch.transitions.get_nowait())
                )
            except (EOFError, OSError):
                if self._stop_requested():
                    return
                raise ActorFailed(
                    f"the actor process ended in the middle of a message (exit code "
                    f"{self._proc.exitcode})"
                ) from None
            except queue.Empty:
                dead = not self._proc.is_alive() and not self._actor_done
                if dead and not self._stop_requested():  # else: stopped with the learner
                    raise ActorFailed(
                        f"the actor process ended unexpectedly (exit code {self._proc.exitcode})"
                    ) from None
                return
            self._handle(msg)

    def _handle(self, msg: tuple) -> None:
        c, kind = self.counters, msg[0]
        if kind == "step":
            action, reward, next_obs, term, trunc, success, version, env_ms, metrics = msg[1:]
            self.buffer.add(action, reward, next_obs, term, version)
            c.step += 1
            if self._in_model_phase:
                c.unowed_steps += 1
            if version >= 0:
                self._acc["time/policy_lag"].append(float(self.agent.num_updates - version))
            self._acc["time/env_ms"].append(env_ms)
            self._record_env_metrics(metrics)
            self._ep_return += reward
            self._ep_len += 1
            if term or trunc:
                self._end_episode(self._ep_return, self._ep_len, bool(success))
                self._episode_ended = True
                t_cfg = self.cfg.train
                self._evals_owed = int(c.episode % t_cfg.eval_every == 0) + int(
                    release_eval_due(t_cfg, c.step, c.release_evals)
                )
        elif kind == "reset":
            self.buffer.start_episode(msg[1])
            self._ep_return, self._ep_len = 0.0, 0
        elif kind == "eval_start":
            self._actor_evaluating, self._eval_total = True, msg[1]
        elif kind == "eval_episode":
            if self._eval_bar is None:
                self._eval_bar = self.logger.sub_bar(self._eval_total, "eval", "ep")
            self._eval_bar.update(msg[1] - self._eval_bar.n)
        elif kind in ("eval", "eval_release"):
            if self._eval_bar is not None:
                self._eval_bar.close()
                self._eval_bar = None
            self._actor_evaluating = False
            self._evals_owed = max(0, self._evals_owed - 1)
            if kind == "eval":
                self._record_eval(msg[1], msg[2])
                self._target_hit = self.reached_target()
            else:
                self._record_release_eval(msg[1], msg[2])
        elif kind == "done":
            self._actor_done = True
        elif kind == "error":
            (self.run_dir / "actor_error.txt").write_text(msg[1])
            last = msg[1].strip().splitlines()[-1]
            raise ActorFailed(f"the actor process failed: {last} (see actor_error.txt)")

    # ---- flow control -------------------------------------------------------------
    def _may_update(self) -> bool:
        """Owed updates, or (while the actor evaluates and its steps pause) up to
        ``train.eval_lead`` updates ahead, which the actor's next steps then use."""
        if self.updates_owed():
            return True
        target = self.update_target()
        lead = self.cfg.train.eval_lead if self._actor_evaluating and target > 0 else 0
        return self.agent.num_updates < target + lead

    def _set_allowed(self) -> None:
        """The env step the actor may reach: unlimited without ``max_lag``, during a
        model phase (unless paused) and otherwise as far as keeps the lag within
        ``max_lag`` updates."""
        c, t_cfg = self.counters, self.cfg.train
        if self.model_stage is not None and c.last_model_step < 0:
            # the first phase (demos only) has no earlier model to act beside: it runs
            # before acting starts, as in the sync loop
            allowed = c.step
        elif self._in_model_phase:
            allowed = c.step if t_cfg.pause_for_model else NO_LIMIT
        elif t_cfg.max_lag == 0:
            allowed = NO_LIMIT
        else:
            owed = self.update_target() - self.agent.num_updates  # < 0: updates banked
            ahead = math.floor((t_cfg.max_lag - owed) / t_cfg.updates_per_step)
            # at least one step when nothing is owed, or a max_lag below
            # updates_per_step would stop both sides
            allowed = c.step + (max(1, ahead) if owed <= 0 else max(0, ahead))
        self._ch.allowed_step.value = allowed

    def _fit_model(self) -> None:
        self._in_model_phase = True
        self._set_allowed()
        try:
            super()._fit_model()
        finally:
            self._in_model_phase = False
            self._set_allowed()

    def _stop_requested(self) -> bool:
        # also ends a model phase once an eval reached train.stop_at_success
        return super()._stop_requested() or self._target_hit

    def _during_model_phase(self) -> None:
        self._drain(block=False)
        self._set_allowed()

    def _may_checkpoint_in_phase(self) -> bool:
        # as in _loop: not while the actor owes evaluations (a resumed run would
        # evaluate that point again)
        return self._evals_owed == 0

    def _shutdown_actor(self) -> None:
        """Stop the actor: ask, then terminate, then kill; each step bounded."""
        self._ch.stop.set()
        self._proc.join(timeout=JOIN_TIMEOUT_S)
        for end in (self._proc.terminate, self._proc.kill):
            if not self._proc.is_alive():
                break
            end()
            self._proc.join(timeout=JOIN_TIMEOUT_S)
