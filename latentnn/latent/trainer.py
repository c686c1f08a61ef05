"""Train the latent model on replay transitions "until convergence" (DESIGN.md).

Two stopping rules (tested), chosen by ``cfg.stop_mse``:

* ``stop_mse > 0`` (the authors' release): stop at the first update whose own
  batch has ``0.5 MSE(o) + 0.5 MSE(o') < stop_mse`` ("mse"). After the first
  phase a model that still fits the data stops within a few updates, so phases
  every 300 env steps stay cheap.
* ``stop_mse == 0`` (plateau): every ``eval_every`` updates the loss on a
  held-out set of transitions is measured with fixed crops and fixed noise. An
  evaluation that does not beat the best so far by ``min_improvement``
  (relative) is a miss; after ``min_updates`` updates, ``patience`` consecutive
  misses stop the phase ("plateau"). When the schedule leaves the rule no chance to
  fire (fewer than ``patience + 1`` evaluations in ``max_updates``, or ``max_updates <
  min_updates``: the cpu preset's 225 updates with evaluations every 100), the held-out
  loss is measured once, at the end, for the log: the skipped evaluations cost ~5% of a
  Lift phase at 10k env steps (988 held-out transitions = 6 updates each).

``max_updates`` caps every phase ("max_updates").

A phase can be resumed: ``fit(checkpoint=f, checkpoint_every=k)`` hands ``f`` a
state dict every ``k`` updates (model, optimizer, counters, the phase's split and
stopping state, the numpy and torch RNG states; its tensors are the live ones, so
save or copy it during the call), and ``fit(resume=state)`` on a
trainer over a fresh model continues from it exactly as if never stopped (tested). An
interrupted phase hands ``f`` its state once more, after the update it stopped at (and
that update's stopping checks), so it can go on from there.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from latentnn.config import LatentConfig
from latentnn.errors import LatentnnError
from latentnn.latent.model import LatentModel
from latentnn.replay import ReplayBuffer

#: ``model/stop_reason`` is logged as the index into this tuple
STOP_REASONS = ("max_updates", "plateau", "mse", "interrupted")
# Held-out noise/crops are drawn from this seed at every evaluation, so two
# evaluations differ only by the model.
VAL_SEED = 12345


def plateau_can_stop(cfg: LatentConfig) -> bool:
    """Whether the plateau rule can end a phase before ``max_updates``: it needs the
    first evaluation (the best so far) and ``patience`` misses after it, the last of them
    at or after ``min_updates``."""
    evals = math.ceil(cfg.max_updates / cfg.eval_every)
    return cfg.stop_mse <= 0 and evals >= cfg.patience + 1 and cfg.max_updates >= cfg.min_updates


class ModelTrainer:
    """Adam on ``LatentModel.loss`` over replay transitions (demos included).

    autocast_dtype: e.g. ``torch.bfloat16`` to run the forward pass under CPU/CUDA
    autocast (the loss terms themselves are computed in float32), or None. On the
    2-core AMX CPU, bf16 + channels_last was the fastest (149 vs 434 ms fp32 for a
    cpu-preset update) with a 4e-5 relative loss change; pass it when
    ``train.fast_cpu`` is on.
    channels_last: channels_last memory format for the convs; on by default since
    fp32 with the default layout was 8x slower (3.5 s vs 434 ms) there.
    See benchmarks/results/latent_speed.md.
    """

    def __init__(
        self,
        model: LatentModel,
        cfg: LatentConfig,
        device: str | torch.device = "cpu",
        autocast_dtype: torch.dtype | None = None,
        channels_last: bool = True,
    ) -> None:
        self.device = torch.device(device)
        self.model = model.to(self.device)
        if channels_last:
            self.model.set_channels_last(True)
        self.cfg = cfg
        self.autocast_dtype = autocast_dtype
        # fused Adam: one kernel for all parameters instead of a loop of small ops
        fused = self.device.type in ("cpu", "cuda")
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=cfg.lr, fused=fused)
        self.total_updates = 0
        self.last_stop_reason = ""

    # ---- pieces -------------------------------------------------------------
    def _autocast(self):
        if self.autocast_dtype is None:
            return contextlib.nullcontext()
        return torch.autocast(self.device.type, dtype=self.autocast_dtype)

    def _tensors(self, buffer: ReplayBuffer, slots: np.ndarray):
        b = buffer.gather(slots)
        dev = self.device
        return b.obs.to(dev), b.action.to(dev), b.next_obs.to(dev)

    def update(
        self, buffer: ReplayBuffer, slots: np.ndarray, generator: torch.Generator | None = None
    ) -> dict[str, float]:
        """One gradient step on the transitions at ``slots``."""
        self.model.train()
        obs, action, next_obs = self._tensors(buffer, slots)
        with self._autocast():
            loss, metrics = self.model.loss(
                obs, action, next_obs, generator, kl_weight=self.kl_weight()
            )
        if not math.isfinite(metrics["loss"]):
            raise LatentnnError(
                f"latent model loss became {metrics['loss']} after {self.total_updates} "
                "updates: lower latent.lr or check the observations"
            )
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        self.total_updates += 1
        return metrics

    def kl_weight(self) -> float:
        """Weight of the prior KL (and of the sampling noise) at the next update: 0 for
        the model's first ``cfg.kl_hold`` updates (all phases together), then linear from
        0 to 1 over ``cfg.kl_warmup`` updates, then 1."""
        t = self.total_updates - self.cfg.kl_hold
        if t < 0:
            return 0.0
        warm = self.cfg.kl_warmup
        return 1.0 if warm <= 0 else min(1.0, t / warm)

    @torch.no_grad()
    def evaluate(self, buffer: ReplayBuffer, slots: np.ndarray) -> float:
        """Mean loss over ``slots`` with fixed crops and noise (comparable across calls)."""
        self.model.eval()
        gen = torch.Generator().manual_seed(VAL_SEED)
        total, count = 0.0, 0
        bs = self.cfg.batch_size
        for start in range(0, len(slots), bs):
            chunk = slots[start : start + bs]
            obs, action, next_obs = self._tensors(buffer, chunk)
            with self._autocast():
                _, metrics = self.model.loss(obs, action, next_obs, gen)
            total += metrics["loss"] * len(chunk)
            count += len(chunk)
        return total / max(count, 1)

    def split(self, buffer: ReplayBuffer, rng: np.random.Generator):
        """(train_slots, val_slots) over the buffer's valid transitions.

        Held out: ``max(val_fraction * N, min_val)`` transitions, at most N // 4; with
        fewer than 4 transitions the training slots double as the held-out set.
        """
        valid = np.flatnonzero(buffer.valid)  # unwritten slots are never valid
        if len(valid) == 0:
            raise LatentnnError("cannot train the latent model: the replay buffer is empty")
        perm = rng.permutation(valid)
        n_val = min(
            max(math.ceil(self.cfg.val_fraction * len(perm)), self.cfg.min_val), len(perm) // 4
        )
        if n_val == 0:
            return perm, perm
        return perm[n_val:], np.sort(perm[:n_val])

    # ---- a training phase ---------------------------------------------------------
    def fit(
        self,
        buffer: ReplayBuffer,
        rng: np.random.Generator,
        progress: Callable[[int, dict[str, float]], None] | None = None,
        should_stop: Callable[[], bool] | None = None,
        *,
        checkpoint: Callable[[dict[str, Any]], None] | None = None,
        checkpoint_every: int = 0,
        resume: dict[str, Any] | None = None,
    ) -> dict[str, float]:
        """Train until the stopping rule (module docstring) or ``max_updates``; returns
        ``model/*`` metrics (``model/stop_reason`` = index into ``STOP_REASONS``; the name
        is in ``self.last_stop_reason``). ``progress(updates, metrics)`` is called after
        every update (e.g. a progress bar); it must not touch the model. ``should_stop()``
        is asked after every update: True ends the phase at once ("interrupted"; Ctrl-C or
        SIGTERM must not wait for a phase of thousands of updates). ``checkpoint`` and
        ``resume``: module docstring; the torch RNG is the global one (the model's noise
        and crops are drawn from it)."""
        cfg = self.cfg
        start = time.perf_counter()
        if resume is None:
            train_slots, val_slots = self.split(buffer, rng)
            if (cfg.mean_image or cfg.fg_weight > 0) and self.total_updates == 0:
                # once, before the first update (later phases keep it: the decoder has
                # learned relative to it); from at most 2048 training frames
                pick = train_slots[rng.permutation(len(train_slots))[:2048]]
                self.model.set_image_mean(buffer.gather(np.sort(pick)).obs)
            best, misses, updates, val_loss, spent = math.inf, 0, 0, math.nan, 0.0
            window: list[dict[str, float]] = []
        else:
            self.model.load_state_dict(resume["model"])
            self.optimizer.load_state_dict(resume["optimizer"])
            self.total_updates = resume["total_updates"]
            torch.set_rng_state(resume["torch_rng"])
            rng.bit_generator.state = resume["numpy_rng"]
            phase = resume["phase"]
            train_slots, val_slots = phase["train_slots"], phase["val_slots"]
            best, misses, updates = phase["best"], phase["misses"], phase["updates"]
            val_loss, spent, window = phase["val_loss"], phase["seconds"], list(phase["window"])
        reason = "max_updates"
        plateau = plateau_can_stop(cfg)

        def state() -> dict[str, Any]:
            return {
                "model": self.model.state_dict(),
                "optimizer": self.optimizer.state_dict(),
                "total_updates": self.total_updates,
                "torch_rng": torch.get_rng_state(),
                "numpy_rng": rng.bit_generator.state,
                "phase": {
                    "train_slots": train_slots, "val_slots": val_slots,
                    "best": best, "misses": misses, "updates": updates,
                    "val_loss": val_loss, "window": list(window),
                    "seconds": spent + time.perf_counter() - start,
                },
            }  # fmt: skip

        while updates < cfg.max_updates:
            slots = train_slots[rng.integers(0, len(train_slots), cfg.batch_size)]
            metrics = self.update(buffer, slots)
            window.append(metrics)
            window = window[-cfg.eval_every :]
            updates += 1
            if progress is not None:
                progress(updates, metrics)
            if cfg.stop_mse > 0:
                if metrics["mse"] < cfg.stop_mse:
                    reason = "mse"
                    break
            elif updates == cfg.max_updates or (plateau and updates % cfg.eval_every == 0):
                val_loss = self.evaluate(buffer, val_slots)
                if not math.isfinite(best) or val_loss < best - cfg.min_improvement * abs(best):
                    best, misses = val_loss, 0
                else:
                    misses += 1
                if updates >= cfg.min_updates and misses >= cfg.patience:
                    reason = "plateau"
                    break
            if checkpoint is not None and checkpoint_every > 0 and updates % checkpoint_every == 0:
                checkpoint(state())
            # last, so that a phase interrupted here goes on exactly: this update's
            # stopping checks are done
            if should_stop is not None and should_stop() and updates < cfg.max_updates:
                reason = "interrupted"
                if checkpoint is not None:
                    checkpoint(state())
                break
        if cfg.stop_mse > 0 or reason == "interrupted":  # the held-out loss once, for the log
            val_loss = best = self.evaluate(buffer, val_slots)
        self.last_stop_reason = reason
        metrics = {
            "model/updates": float(updates),
            "model/val_loss": float(val_loss),
            "model/best_val_loss": float(best),
            "model/stop_reason": float(STOP_REASONS.index(reason)),
            "model/num_train": float(len(train_slots)),
            "model/num_val": float(len(val_slots)),
            "model/seconds": spent + time.perf_counter() - start,
        }
        # training metrics averaged over the last eval_every updates
        for key in window[0] if window else ():
            name = "train_loss" if key == "loss" else key
            metrics[f"model/{name}"] = float(np.mean([m[key] for m in window]))
        return metrics
