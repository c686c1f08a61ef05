"""``coder``: RAD-SAC with a contrastive image encoder (CoDER, the paper's model-free baseline).

1. Before any RL, the encoder is pre-trained with InfoNCE (``contrastive.py``)
   on the demonstration observations for ``coder.pretrain_updates`` updates.
2. During RL, every ``coder.aux_every``-th SAC update is followed by one contrastive
   update on the same batch's observations (an auxiliary loss with its own Adam, as
   CURL's).

Otherwise the ``rad+is+vc`` agent (demo over-sampling, value clipping). The key
encoder is the SAC target encoder (a momentum copy, as in CURL) when the agent
has one, else an EMA copy of its own; during pre-training it follows the online
encoder at ``coder.key_tau`` per update.
"""

from __future__ import annotations

import copy
from collections.abc import Callable

import numpy as np
import torch

from latentnn.agent.contrastive import BilinearScore, info_nce
from latentnn.agent.pretrain import DemoSampler, Progress, pretrain_loop
from latentnn.agent.sac import SACAgent, soft_update
from latentnn.config import CoderConfig


class CoderAgent(SACAgent):
    def __init__(self, *args, coder: CoderConfig, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.coder = coder
        self.key_encoder = self.encoder_target
        if self.key_encoder is None:
            self.key_encoder = copy.deepcopy(self.encoder).requires_grad_(False)
        self.score = BilinearScore(self.cfg.feature_dim).to(self.device)
        fused = self.device.type in ("cpu", "cuda")
        self.contrastive_opt = torch.optim.Adam(
            [*self.encoder.parameters(), *self.score.parameters()], lr=coder.lr, fused=fused
        )
        self.pretrain_done = 0

    @property
    def pretrain_progress(self) -> tuple[int, int]:
        return self.pretrain_done, self.coder.pretrain_updates

    # ---- one contrastive update -------------------------------------------------------
    def contrastive_update(self, obs_u8: torch.Tensor) -> dict[str, float]:
        with self._autocast():
            loss, acc = info_nce(
                self.encoder,
                self.key_encoder,
                self.score,
                obs_u8,
                self.crop_size,
                self.memory_format,
            )
        self.contrastive_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.contrastive_opt.step()
        return {"coder/contrastive_loss": loss.item(), "coder/contrastive_accuracy": acc}

    def _follow_key(self) -> None:
        soft_update(self.encoder, self.key_encoder, self.coder.key_tau)

    # ---- pre-training on demonstrations -----------------------------------------------
    def pretrain(
        self,
        sample_demos: DemoSampler,
        rng: np.random.Generator,
        progress: Progress | None = None,
        should_stop: Callable[[], bool] | None = None,
    ) -> dict[str, float]:
        """Up to ``coder.pretrain_updates`` InfoNCE updates on demo observations (the
        actions ``sample_demos`` returns are unused). Resumable: it counts what is done
        (``pretrain_done``, checkpointed). Returns the last metrics."""

        def update(obs: torch.Tensor, _actions: torch.Tensor) -> dict[str, float]:
            metrics = self.contrastive_update(obs)
            self._follow_key()
            return metrics

        self.pretrain_done, metrics = pretrain_loop(
            update,
            sample_demos,
            self.coder.batch_size,
            rng,
            self.pretrain_done,
            self.coder.pretrain_updates,
            progress,
            should_stop,
        )
        return metrics

    # ---- RL with the auxiliary loss ---------------------------------------------------
    def update(self, batch, step: int) -> dict[str, float]:
        metrics = super().update(batch, step)
        every = self.coder.aux_every
        if every > 0 and (self.num_updates - 1) % every == 0:
            metrics.update(self.contrastive_update(batch.obs))
            if self.key_encoder is not self.encoder_target:
                self._follow_key()  # the SAC target encoder follows in _soft_update
        return metrics

    # ---- checkpointing ----------------------------------------------------------------
    def state_dict(self) -> dict:
        state = super().state_dict()
        state["coder"] = {
            "score": self.score.state_dict(),
            "contrastive_opt": self.contrastive_opt.state_dict(),
            "pretrain_done": self.pretrain_done,
            "key_encoder": (
                None if self.key_encoder is self.encoder_target else self.key_encoder.state_dict()
            ),
        }
        return state

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        c = state["coder"]
        self.score.load_state_dict(c["score"])
        self.contrastive_opt.load_state_dict(c["contrastive_opt"])
        self.pretrain_done = int(c["pretrain_done"])
        if c["key_encoder"] is not None:
            self.key_encoder.load_state_dict(c["key_encoder"])
