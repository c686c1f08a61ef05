"""The latent stage of method ``full``: model, its trainer, the ADM index and the
exploration reward, retrained together on the loop's schedule."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from latentnn.config import Config
from latentnn.demos.episode import Episode
from latentnn.explore import ExplorationReward
from latentnn.latent.metric import DemoIndex
from latentnn.latent.model import LatentModel
from latentnn.latent.trainer import ModelTrainer
from latentnn.replay import ReplayBuffer
from latentnn.runtime import Runtime


class LatentStage:
    def __init__(
        self,
        cfg: Config,
        demos: list[Episode],
        obs_shape: tuple[int, int, int],
        runtime: Runtime,
        action_dim: int = 7,
    ) -> None:
        if not demos:
            raise ValueError("the exploration reward needs at least one demonstration")
        crop = cfg.env.crop_size
        self.model = LatentModel(cfg.latent, obs_shape, crop, action_dim)
        self.trainer = ModelTrainer(
            self.model,
            cfg.latent,
            runtime.device,
            autocast_dtype=runtime.autocast_dtype,
            channels_last=runtime.channels_last,
        )
        self.index = DemoIndex(
            self.model,
            demos,
            crop,
            runtime.device,
            squared=cfg.explore.squared,
            match=cfg.explore.match,
        )
        self.reward = ExplorationReward(
            self.model, self.index, cfg.explore, crop, crop_seed=cfg.train.seed,
            gamma=cfg.agent.gamma,
        )  # fmt: skip

    def fit(
        self,
        buffer: ReplayBuffer,
        rng: np.random.Generator,
        progress: Callable[[int, dict[str, float]], None] | None = None,
        should_stop: Callable[[], bool] | None = None,
        **resumable: Any,
    ) -> dict[str, float]:
        """Train the model until its stopping rule, then re-encode the demos so the
        threshold and every later bonus use the new encoder. ``progress(updates,
        metrics)`` is called after every update; ``resumable``: ``checkpoint``,
        ``checkpoint_every`` and ``resume`` (``ModelTrainer.fit``)."""
        metrics = self.trainer.fit(
            buffer, rng, progress=progress, should_stop=should_stop, **resumable
        )
        self._model_changed()
        metrics["model/epsilon"] = float(self.index.epsilon)
        return metrics

    def _model_changed(self) -> None:
        # the model's update count names its version: it grows every phase and a
        # checkpoint keeps it, so a resumed run draws the same release crops
        self.reward.on_model_update(version=self.trainer.total_updates)

    def state_dict(self) -> dict:
        return {
            "model": self.model.state_dict(),
            "optimizer": self.trainer.optimizer.state_dict(),
            "total_updates": self.trainer.total_updates,
        }

    def load_state_dict(self, state: dict) -> None:
        self.model.load_state_dict(state["model"])
        self.trainer.optimizer.load_state_dict(state["optimizer"])
        self.trainer.total_updates = int(state["total_updates"])
        self._model_changed()
