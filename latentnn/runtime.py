"""Device, threads and the CPU fast path (channels_last + bf16 autocast)."""

from __future__ import annotations

import ctypes
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import torch

from latentnn.config import TrainConfig
from latentnn.errors import LatentnnError


@dataclass
class Runtime:
    device: torch.device
    autocast_dtype: torch.dtype | None
    channels_last: bool

    def describe(self) -> str:
        amp = str(self.autocast_dtype).replace("torch.", "") if self.autocast_dtype else "fp32"
        return f"{self.device.type} {amp}{' channels_last' if self.channels_last else ''}"


def cpu_supports_bf16() -> bool:
    """True where the CPU computes bf16 natively (AVX-512 BF16 or AMX). oneDNN's own test
    (``torch.ops.mkldnn._is_mkldnn_bf16_supported``) also says yes on plain AVX-512, where
    it emulates bf16: on a 2-core Xeon with AVX-512 but neither, bf16 + channels_last took
    388 ms per cpu-preset SAC update against 260 ms in fp32, and ~640 vs 361-406 ms
    per latent-model update (benchmarks/results/update_speed_avx512.md)."""
    try:
        return bool(torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported())
    except (AttributeError, RuntimeError):
        return False


def make_runtime(cfg: TrainConfig) -> Runtime:
    if cfg.device == "cuda" and not torch.cuda.is_available():
        raise LatentnnError(
            "train.device=cuda but no CUDA device is visible; use --train.device cpu"
        )
    use_cuda = cfg.device == "cuda" or (cfg.device == "auto" and torch.cuda.is_available())
    device = torch.device("cuda" if use_cuda else "cpu")
    if not use_cuda:
        torch.set_num_threads(cfg.num_threads or len(os.sched_getaffinity(0)))
        if cfg.heap_reuse:
            keep_heap()
    return Runtime(device, autocast_dtype(device, cfg.fast_cpu), cfg.fast_cpu)


# glibc mallopt parameters (malloc.h) and the values keep_heap sets
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
#: blocks up to this size come from the heap (reused) instead of their own mmap (returned
#: to the kernel when freed): above the largest tensor of a paper-preset update (a batch
#: of 128 float 6 x 128 x 128 images is 50 MB)
HEAP_MMAP_BYTES = 256 << 20
#: freed memory at the top of the heap is handed back only above this much
HEAP_TRIM_BYTES = 512 << 20


def keep_heap() -> bool:
    """Have glibc's malloc keep freed memory for reuse (see ``TrainConfig.heap_reuse``):
    large blocks come from the heap instead of their own mmap, and the heap is trimmed only
    above ``HEAP_TRIM_BYTES``. Setting the thresholds also ends glibc's own adjustment of
    them. Process-wide; True if set, False where the C library is not glibc (nothing
    changes there)."""
    try:
        libc = ctypes.CDLL(None)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    return bool(
        mallopt(_M_MMAP_THRESHOLD, HEAP_MMAP_BYTES) and mallopt(_M_TRIM_THRESHOLD, HEAP_TRIM_BYTES)
    )


def autocast_dtype(device: torch.device, fast: bool = True) -> torch.dtype | None:
    """The fast path's autocast dtype on ``device``: bf16 where the device computes it
    natively, else None (fp32). Training and ``latentnn bench`` both ask here."""
    if device.type == "cuda":
        return (
            torch.bfloat16
            if fast and torch.cuda.is_bf16_supported(including_emulation=False)
            else None
        )
    return cpu_autocast_dtype(fast)


def cpu_autocast_dtype(fast: bool = True) -> torch.dtype | None:
    """bf16 where the CPU computes it natively, else None (fp32). Emulated bf16 is far
    slower than fp32: on a 2-core AVX2 EPYC without AVX-512 BF16 a cpu-preset latent-model
    update took 16.9 s under bf16 + channels_last against 1.9 s in fp32 + channels_last,
    and channels_last pays in fp32 too (benchmarks/results/update_speed_avx2.md and
    latent_speed_avx2.md), so ``make_runtime`` keeps it either way."""
    return torch.bfloat16 if fast and cpu_supports_bf16() else None


def watch_parent(
    parent_pid: int,
    on_orphan: Callable[[], None],
    grace_s: float,
    poll_s: float = 1.0,
    busy: Callable[[], bool] | None = None,
):
    """A daemon thread that calls ``on_orphan()`` once the parent process ``parent_pid`` is
    gone (kill -9 included), then ends this process ``grace_s`` seconds later, or as soon
    as ``busy()`` says its work has stopped: a child (sweep worker, async actor) never
    outlives the process that would read its results, and does not wait out the grace
    once there is nothing left to save."""

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(poll_s)
        on_orphan()
        deadline = time.monotonic() + grace_s
        while time.monotonic() < deadline and (busy is None or busy()):
            time.sleep(min(poll_s, max(0.0, deadline - time.monotonic())))
        os._exit(3)

    thread = threading.Thread(target=watch, name="parent-watchdog", daemon=True)
    thread.start()
    return thread
