"""The pre-training loop that agents with a demo-only phase before RL share
(``coder``: contrastive encoder; ``modem``: behaviour cloning)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

#: ``sample(batch_size, rng)`` -> (uint8 [B, 6, H, W] demo observations, float32 [B, 7] actions)
DemoSampler = Callable[[int, np.random.Generator], tuple[torch.Tensor, torch.Tensor]]
Progress = Callable[[int, dict[str, float]], None]


def pretrain_loop(
    update: Callable[[torch.Tensor, torch.Tensor], dict[str, float]],
    sample: DemoSampler,
    batch_size: int,
    rng: np.random.Generator,
    done: int,
    total: int,
    progress: Progress | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> tuple[int, dict[str, float]]:
    """``update(obs, actions)`` on demo batches from update ``done`` up to ``total``, asking
    ``should_stop()`` before each; returns (updates now done, the last metrics)."""
    metrics: dict[str, float] = {}
    while done < total:
        if should_stop is not None and should_stop():
            break
        metrics = update(*sample(batch_size, rng))
        done += 1
        if progress is not None:
            progress(done, metrics)
    return done, metrics
