"""Image augmentation (RAD random crop) and the eval-time centre crop."""

from __future__ import annotations

import torch


def random_crop(
    obs: torch.Tensor, size: int, generator: torch.Generator | None = None
) -> torch.Tensor:
    """Independent random ``size x size`` crop per image.

    obs: [B, C, H, W] (any dtype) -> [B, C, size, size], same dtype/device.
    Gathers with one advanced-indexing op instead of a Python loop over the batch.
    """
    b, _, h, w = obs.shape
    if size > h or size > w:
        raise ValueError(f"crop size {size} exceeds image size {h}x{w}")
    if size == h and size == w:
        return obs
    dev = obs.device
    top = torch.randint(0, h - size + 1, (b,), generator=generator, device="cpu").to(dev)
    left = torch.randint(0, w - size + 1, (b,), generator=generator, device="cpu").to(dev)
    ar = torch.arange(size, device=dev)
    rows = (top[:, None] + ar[None, :])[:, None, :, None]  # [B, 1, S, 1]
    cols = (left[:, None] + ar[None, :])[:, None, None, :]  # [B, 1, 1, S]
    bidx = torch.arange(b, device=dev)[:, None, None, None]
    cidx = torch.arange(obs.shape[1], device=dev)[None, :, None, None]
    return obs[bidx, cidx, rows, cols]


def center_crop(obs: torch.Tensor, size: int) -> torch.Tensor:
    """Deterministic centre crop used when acting, evaluating and measuring ADM."""
    h, w = obs.shape[-2:]
    if size > h or size > w:
        raise ValueError(f"crop size {size} exceeds image size {h}x{w}")
    top, left = (h - size) // 2, (w - size) // 2
    return obs[..., top : top + size, left : left + size]
