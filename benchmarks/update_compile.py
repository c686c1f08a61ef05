"""Paper-size SAC update (batch 128, 6x112x112 crops, bf16 + channels_last): eager vs the
conv encoders under ``torch.compile`` (inductor; fuses the norm + ReLU passes).

    .venv/bin/python benchmarks/update_compile.py [--repeats 12] [--threads 2]

Both agents start from the same weights; the timed updates alternate between them (two
per turn) so a change in machine load hits both alike. Prints the compile time, median /
min / max ms per update and the largest difference of the critic's weights after the
same updates (the same step, up to bf16 rounding). Run it on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import copy
import statistics
import time

import torch

from latentnn.config import make_config
from latentnn.experiments.bench import random_batch, sac_agent


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=12)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    dev = torch.device("cpu")
    eager = sac_agent("paper", dev, fast=True)
    compiled = copy.deepcopy(eager)
    t0 = time.perf_counter()
    try:
        compiled.encoder = torch.compile(compiled.encoder, dynamic=False)
        if compiled.encoder_target is not None:
            compiled.encoder_target = torch.compile(compiled.encoder_target, dynamic=False)
    except Exception as e:  # noqa: BLE001 - report why and stop
        print(f"torch.compile unavailable here: {e}")
        return
    cfg = make_config("paper", {"env.task": "fake"})
    batches = [
        random_batch(cfg.replay.batch_size, cfg.env.image_size, dev, seed=k) for k in range(4)
    ]
    compiled.update(batches[0], 0)  # compiles on first use
    compile_s = time.perf_counter() - t0
    eager.update(batches[0], 0)
    for i in range(1, 3):
        eager.update(batches[i], i)
        compiled.update(batches[i], i)
    times: dict[str, list[float]] = {"eager": [], "compiled": []}
    for turn in range((args.repeats + 1) // 2):
        for name, agent in (("eager", eager), ("compiled", compiled)):
            for i in range(2):
                t = time.perf_counter()
                agent.update(batches[(turn * 2 + i) % 4], 3 + turn * 2 + i)
                times[name].append(1000 * (time.perf_counter() - t))
    diff = max(
        (a - b).abs().max().item()
        for a, b in zip(eager.critic.parameters(), compiled.critic.parameters())
    )
    print(f"compile (first update included): {compile_s:.1f} s; {args.threads} threads")
    print("| variant | median ms | min | max |")
    print("|---|---|---|---|")
    for name, ts in times.items():
        print(f"| {name} | {statistics.median(ts):.1f} | {min(ts):.1f} | {max(ts):.1f} |")
    print(f"max |critic weight difference| after the same updates: {diff:.2e}")


if __name__ == "__main__":
    main()
