"""Paper-size SAC update (batch 128, 6x112x112 crops, the fast path: channels_last, bf16 where
the CPU has it natively) under the update-speed levers: eager, ``agent.mlp_bf16`` (bf16
hidden layers, fp32 outputs), ``agent.compile`` (inductor on the conv encoders: fuses the
norm + ReLU passes), both. Without native bf16 there is no autocast, so the bf16-heads
variants time the same update as their counterparts.

    .venv/bin/python benchmarks/update_compile.py [--repeats 12] [--threads 2]
        [--variants eager,bf16-heads,compiled,compiled+bf16-heads]

All agents start from the same weights; the timed updates alternate between them (two
per turn) so a change in machine load hits all alike. Prints each variant's compile time,
median / min / max ms per update and the largest difference of its critic weights from
eager's after the same updates (the same step, up to bf16 rounding). Run it on an
otherwise idle machine.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from latentnn.config import make_config
from latentnn.experiments.bench import random_batch, sac_agent

VARIANTS = {
    "eager": {},
    "bf16-heads": {"agent.mlp_bf16": True},
    "compiled": {"agent.compile": True},
    "compiled+bf16-heads": {"agent.compile": True, "agent.mlp_bf16": True},
}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=12)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--preset", default="paper", help="the preset whose update is timed")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    dev = torch.device("cpu")
    names = [v for v in args.variants.split(",") if v]
    cfg = make_config(args.preset, {"env.task": "fake"})
    batches = [
        random_batch(cfg.replay.batch_size, cfg.env.image_size, dev, seed=k) for k in range(4)
    ]
    agents, first_s = {}, {}
    for name in names:
        agents[name] = sac_agent(args.preset, dev, fast=True, overrides=VARIANTS[name])
        t0 = time.perf_counter()
        agents[name].update(batches[0], 0)  # a compiled agent compiles here
        first_s[name] = time.perf_counter() - t0
        for i in range(1, 3):
            agents[name].update(batches[i], i)
    times: dict[str, list[float]] = {n: [] for n in names}
    for turn in range((args.repeats + 1) // 2):
        for name in names:
            for i in range(2):
                t = time.perf_counter()
                agents[name].update(batches[(turn * 2 + i) % 4], 3 + turn * 2 + i)
                times[name].append(1000 * (time.perf_counter() - t))
    base = agents[names[0]]
    print(
        f"{args.preset} preset, {args.threads} threads, {args.repeats} timed updates per "
        "variant, interleaved"
    )
    print("| variant | first update s | median ms | min | max | max critic weight diff |")
    print("|---|---|---|---|---|---|")
    for name, ts in times.items():
        diff = max(
            (a - b).abs().max().item()
            for a, b in zip(base.critic.parameters(), agents[name].critic.parameters())
        )
        print(
            f"| {name} | {first_s[name]:.1f} | {statistics.median(ts):.1f} | {min(ts):.1f} | "
            f"{max(ts):.1f} | {diff:.1e} |"
        )


if __name__ == "__main__":
    main()
