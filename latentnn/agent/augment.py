"""Image augmentation (RAD random crop) and the eval-time centre crop."""

from __future__ import annotations

import torch


def random_crop(
    obs: torch.Tensor,
    size: int,
    generator: torch.Generator | None = None,
    memory_format: torch.memory_format = torch.contiguous_format,
) -> torch.Tensor:
    """Independent random ``size x size`` crop per image.

    obs: [B, C, H, W] (any dtype) -> [B, C, size, size], same dtype/device, laid
    out in ``memory_format`` (the copy does the transpose: no second pass).
    A loop of slice copies: on CPU it is ~12x faster than one advanced-indexing
    gather (2.1 ms vs 25.8 ms for 128 x 6 x 128 x 128 uint8 -> 112).
    """
    b, c, h, w = obs.shape
    if size > h or size > w:
        raise ValueError(f"crop size {size} exceeds image size {h}x{w}")
    if size == h and size == w:
        return obs.contiguous(memory_format=memory_format)
    top = torch.randint(0, h - size + 1, (b,), generator=generator).tolist()
    left = torch.randint(0, w - size + 1, (b,), generator=generator).tolist()
    out = torch.empty(
        (b, c, size, size), dtype=obs.dtype, device=obs.device, memory_format=memory_format
    )
    for i, (y, x) in enumerate(zip(top, left)):
        out[i] = obs[i, :, y : y + size, x : x + size]
    return out


def center_crop(obs: torch.Tensor, size: int) -> torch.Tensor:
    """Deterministic centre crop used when acting, evaluating and measuring ADM."""
    h, w = obs.shape[-2:]
    if size > h or size > w:
        raise ValueError(f"crop size {size} exceeds image size {h}x{w}")
    top, left = (h - size) // 2, (w - size) // 2
    return obs[..., top : top + size, left : left + size]
