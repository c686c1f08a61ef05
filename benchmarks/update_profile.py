"""Where the time of one SAC update goes: torch.profiler over a few updates, the operators'
self time summed by kind (convolution, group norm, ReLU, copies and casts, linear layers,
the optimiser, the rest), per update and as a share.

    .venv/bin/python benchmarks/update_profile.py [--preset paper] [--threads 1]
        [--updates 3] [--set agent.compile=true]

The kinds tell which lever can pay: the norm, ReLU and copy passes are memory traffic that
fusing (``agent.compile``) can shorten; the convolutions and matrix products are what a
faster kernel or fewer FLOPs would have to cut.
"""

from __future__ import annotations

import argparse
from collections import defaultdict

import torch
from torch.profiler import ProfilerActivity, profile

from latentnn.config import make_config
from latentnn.experiments.bench import random_batch, sac_agent

KINDS = (  # first match wins
    ("convolution", ("convolution", "conv2d")),
    ("group norm", ("group_norm",)),
    ("ReLU", ("relu", "clamp_min", "threshold_backward")),
    ("copies and casts", ("copy_", "_to_copy", "aten::cat", "clone")),
    ("linear layers", ("::mm", "addmm", "bmm", "linear")),
    ("optimiser", ("adam", "lerp", "zero_grad", "_foreach")),
    ("compiled kernels", ("compiled", "inductor", "graph_")),
)


def kind(name: str) -> str:
    low = name.lower()
    for label, keys in KINDS:
        if any(k in low for k in keys):
            return label
    return "other"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--updates", type=int, default=3)
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    dev = torch.device("cpu")
    if any("=" not in kv for kv in args.set):
        ap.error("--set takes FIELD=VALUE")
    overrides = dict(kv.split("=", 1) for kv in args.set)
    cfg = make_config(args.preset, {"env.task": "fake", **overrides})
    batch = random_batch(cfg.replay.batch_size, cfg.env.image_size, dev, seed=0)
    agent = sac_agent(args.preset, dev, fast=True, overrides=overrides)
    for i in range(3):  # warm-up (and compile, with agent.compile)
        agent.update(batch, i)
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for i in range(args.updates):
            agent.update(batch, 3 + i)
    totals: dict[str, float] = defaultdict(float)
    for ev in prof.key_averages():
        totals[kind(ev.key)] += ev.self_cpu_time_total / 1000 / args.updates
    whole = sum(totals.values())
    print(f"{args.preset} preset, {args.threads} thread(s), {args.updates} profiled updates")
    print("| kind | ms per update | share |")
    print("|---|---|---|")
    for label, ms in sorted(totals.items(), key=lambda kv: -kv[1]):
        print(f"| {label} | {ms:.1f} | {100 * ms / whole:.0f}% |")
    print(f"| all | {whole:.1f} | 100% |")


if __name__ == "__main__":
    main()
