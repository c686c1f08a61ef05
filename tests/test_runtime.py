"""The CPU runtime: glibc keeps freed memory for the next tensors (``train.heap_reuse``)."""

from __future__ import annotations

import platform
import subprocess
import sys

import pytest

# A process makes a 96 MiB tensor, frees it, makes an 84 MiB one and prints the minor page
# faults the second one took. Both are above glibc's own mmap threshold (at most 32 MiB), so
# by default each is mmapped, handed back on free and faulted in anew. (The second is
# smaller so that it fits the freed block even if something was allocated after the first.)
PROBE = """
import resource, sys, torch
from latentnn.config import TrainConfig
from latentnn.runtime import make_runtime
make_runtime(TrainConfig(device="cpu", num_threads=1, heap_reuse=sys.argv[1] == "1"))
n = 24 << 20
x = torch.ones(n)
del x
f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
y = torch.ones(n - n // 8)
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0)
"""


def faults(heap_reuse: bool) -> int:
    out = subprocess.run(
        [sys.executable, "-c", PROBE, str(int(heap_reuse))],
        check=True,
        capture_output=True,
        text=True,
        timeout=120,
    )
    return int(out.stdout.split()[-1])


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="glibc's malloc")
def test_heap_reuse_keeps_a_freed_block_so_the_next_tensor_takes_no_page_faults():
    kept, handed_back = faults(True), faults(False)
    # 84 MiB is 21504 pages of 4 KiB (fewer with transparent huge pages)
    assert kept < 100
    assert handed_back > kept
