"""SAC update time per preset: fp32 vs the CPU fast path (channels_last, with bf16 where the
CPU has native bf16), and the encoder's block size (``agent.encoder_chunk``).

    .venv/bin/python benchmarks/update_speed.py [--presets paper,cpu] [--blocks 0,128]
        [--repeats 7] [--threads 2] [--out update_speed]

Every setting of a preset gets its own agent; the timed updates go round-robin over the
settings (two per turn), so a change in machine load hits all of them alike. Prints median /
min / max ms per update (batch from the preset) and writes benchmarks/results/<out>.{csv,md}.
Block 0 is the default (auto: 64 rows on CPU); block = batch size is one encoder pass.
Run it on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

from latentnn.config import make_config
from latentnn.experiments.bench import random_batch, sac_agent
from latentnn.experiments.bench_output import write_dict_rows
from latentnn.runtime import autocast_dtype

OUT = Path(__file__).parent / "results"


def time_settings(
    preset: str, settings: list[tuple[bool, int]], repeats: int, dev: torch.device
) -> dict[tuple[bool, int], list[float]]:
    """ms per update of each (fast, block) setting, ``repeats`` updates each."""
    agents = {k: sac_agent(preset, dev, *k) for k in settings}
    cfg = make_config(preset, {"env.task": "fake"})
    batches = [
        random_batch(cfg.replay.batch_size, cfg.env.image_size, dev, seed=k) for k in range(4)
    ]
    for agent in agents.values():  # warm-up (oneDNN picks kernels on first use)
        for i in range(3):
            agent.update(batches[i % 4], i)
    out: dict[tuple[bool, int], list[float]] = {k: [] for k in settings}
    for turn in range((repeats + 1) // 2):
        for k, agent in agents.items():
            for i in range(2):
                if dev.type == "cuda":
                    torch.cuda.synchronize()
                t = time.perf_counter()
                agent.update(batches[(turn + i) % 4], i)
                if dev.type == "cuda":
                    torch.cuda.synchronize()
                out[k].append(1000 * (time.perf_counter() - t))
    return out


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--presets", default="paper,cpu")
    p.add_argument("--blocks", default="0", help="encoder_chunk values, e.g. 0,16,32,128")
    p.add_argument("--repeats", type=int, default=8)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--out", default="update_speed")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    dev = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    blocks = [int(b) for b in args.blocks.split(",")]
    paths = [False, True]  # the fast path is fp32 + channels_last without native bf16
    rows = []
    for preset in args.presets.split(","):
        settings = [(fast, b) for fast in paths for b in blocks]
        for (fast, block), ms in time_settings(preset, settings, args.repeats, dev).items():
            row = {
                "preset": preset,
                "path": ("bf16" if autocast_dtype(dev, fast) else "fp32")
                + ("+channels_last" if fast else ""),
                "encoder_block": "auto" if block == 0 else block,
                "median_ms": round(float(np.median(ms)), 1),
                "min_ms": round(min(ms), 1),
                "max_ms": round(max(ms), 1),
                "updates_per_s": round(1000 / np.median(ms), 2),
            }
            if dev.type == "cuda":  # peak over the settings timed so far
                row["gpu_peak_gib"] = round(torch.cuda.max_memory_allocated() / 2**30, 2)
            rows.append(row)
            print(row, flush=True)
    write_dict_rows(OUT / f"{args.out}.csv", rows)
    lines = [
        "# SAC update speed",
        "",
        f"Command: `{' '.join(['.venv/bin/python', *sys.argv])}`",
        "",
        f"Machine: {platform.processor() or platform.machine()}, torch {torch.__version__}, "
        f"{args.threads} threads, {2 * ((args.repeats + 1) // 2)} timed updates per setting "
        "after 3 warm-up, settings interleaved.",
        "",
        *(
            [f"GPU: {torch.cuda.get_device_name()}, peak memory in the CSV.", ""]
            if dev.type == "cuda"
            else []
        ),
        "| preset | path | encoder block | median ms | min | max | updates/s |",
        "|---|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {r['preset']} | {r['path']} | {r['encoder_block']} | {r['median_ms']} "
        f"| {r['min_ms']} | {r['max_ms']} | {r['updates_per_s']} |"
        for r in rows
    ]
    (OUT / f"{args.out}.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
