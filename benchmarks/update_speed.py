"""SAC update time per preset, fp32 vs the CPU fast path (channels_last + bf16).

    .venv/bin/python benchmarks/update_speed.py [--presets paper,cpu] [--repeats 5]

Prints median / min / max ms per update (batch from the preset) and writes
benchmarks/results/update_speed.{csv,md}. Run it on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

from latentnn.agent.sac import SACAgent
from latentnn.config import make_config, value_bounds
from latentnn.experiments.bench_output import write_dict_rows
from latentnn.replay import ReplayBuffer
from latentnn.runtime import cpu_supports_bf16

OUT = Path(__file__).parent / "results"


def time_updates(preset: str, fast: bool, repeats: int, threads: int) -> list[float]:
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    cfg = make_config(preset, {"env.task": "fake", "train.method": "rad+is+vc"})
    s = cfg.env.image_size
    dev = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    agent = SACAgent(
        cfg.agent,
        (6, s, s),
        7,
        cfg.env.crop_size,
        value_bounds(cfg),
        dev,
        autocast_dtype=torch.bfloat16 if fast else None,
        channels_last=fast,
    )
    rng = np.random.default_rng(0)
    buf = ReplayBuffer((6, s, s), 7, 600, device=dev)
    buf.start_episode(rng.integers(0, 256, (6, s, s), dtype=np.uint8))
    for _ in range(500):
        buf.add(rng.uniform(-1, 1, 7), -1.0, rng.integers(0, 256, (6, s, s), dtype=np.uint8), False)
    batches = [buf.sample(cfg.replay.batch_size, 0.0, rng) for _ in range(4)]
    for i in range(3):  # warm-up (oneDNN picks kernels on first use)
        agent.update(batches[i % 4], i)
    out = []
    for i in range(repeats):
        if dev.type == "cuda":
            torch.cuda.synchronize()
        t = time.perf_counter()
        agent.update(batches[i % 4], i)
        if dev.type == "cuda":
            torch.cuda.synchronize()
        out.append(1000 * (time.perf_counter() - t))
    return out


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--presets", default="paper,cpu")
    p.add_argument("--repeats", type=int, default=7)
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args()
    rows = []
    for preset in args.presets.split(","):
        for fast in (False, True):
            if fast and not cpu_supports_bf16() and not torch.cuda.is_available():
                continue
            ms = time_updates(preset, fast, args.repeats, args.threads)
            row = {
                "preset": preset,
                "path": "bf16+channels_last" if fast else "fp32",
                "median_ms": round(float(np.median(ms)), 1),
                "min_ms": round(min(ms), 1),
                "max_ms": round(max(ms), 1),
                "updates_per_s": round(1000 / np.median(ms), 2),
            }
            rows.append(row)
            print(row, flush=True)
    write_dict_rows(OUT / "update_speed.csv", rows)
    lines = [
        "# SAC update speed",
        "",
        f"Command: `{' '.join(['.venv/bin/python', *sys.argv])}`",
        "",
        f"Machine: {platform.processor() or platform.machine()}, torch {torch.__version__}, "
        f"{args.threads} threads, {args.repeats} timed updates after 3 warm-up.",
        "",
        "| preset | path | median ms | min | max | updates/s |",
        "|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {r['preset']} | {r['path']} | {r['median_ms']} | {r['min_ms']} | {r['max_ms']} "
        f"| {r['updates_per_s']} |"
        for r in rows
    ]
    (OUT / "update_speed.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
