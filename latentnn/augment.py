"""Image augmentation (RAD random crop), crops at given offsets and the eval-time
centre crop. Shared by the agent and the latent model (neither imports the other)."""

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
    top, left = random_offsets(b, h, w, size, generator)
    return crop_at(obs, size, top, left, memory_format)


def random_offsets(
    b: int, h: int, w: int, size: int, generator: torch.Generator | None = None
) -> tuple[list[int], list[int]]:
    """The (top, left) offsets ``random_crop`` draws for ``b`` images of ``h x w``: all
    tops, then all lefts, from ``generator`` (nothing is drawn when size == h == w)."""
    if size == h and size == w:
        return [0] * b, [0] * b
    top = torch.randint(0, h - size + 1, (b,), generator=generator).tolist()
    left = torch.randint(0, w - size + 1, (b,), generator=generator).tolist()
    return top, left


def center_offsets(b: int, h: int, w: int, size: int) -> tuple[list[int], list[int]]:
    """The offsets of ``center_crop`` for ``b`` images."""
    return [(h - size) // 2] * b, [(w - size) // 2] * b


def crop_at(
    obs: torch.Tensor,
    size: int,
    top: list[int],
    left: list[int],
    memory_format: torch.memory_format = torch.contiguous_format,
) -> torch.Tensor:
    """Crop image i at rows ``top[i]:top[i] + size`` and columns ``left[i]:left[i] + size``.

    obs: [B, C, H, W] (any dtype), top/left: B ints each -> [B, C, size, size], same
    dtype/device, laid out in ``memory_format``.
    """
    b, c, h, w = obs.shape
    if len(top) != b or len(left) != b:
        raise ValueError(f"need {b} crop offsets, got {len(top)} tops and {len(left)} lefts")
    out = torch.empty(
        (b, c, size, size), dtype=obs.dtype, device=obs.device, memory_format=memory_format
    )
    for i, (y, x) in enumerate(zip(top, left)):
        if not (0 <= y <= h - size and 0 <= x <= w - size):
            raise ValueError(f"crop offset ({y}, {x}) of size {size} leaves the {h}x{w} image")
        out[i] = obs[i, :, y : y + size, x : x + size]
    return out


def center_crop(obs: torch.Tensor, size: int) -> torch.Tensor:
    """Deterministic centre crop used when acting, evaluating and measuring ADM."""
    h, w = obs.shape[-2:]
    if size > h or size > w:
        raise ValueError(f"crop size {size} exceeds image size {h}x{w}")
    top, left = (h - size) // 2, (w - size) // 2
    return obs[..., top : top + size, left : left + size]
