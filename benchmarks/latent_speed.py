"""Latent-model update time (batch 128) for the paper and cpu-preset sizes.

One update = gather a batch from a ReplayBuffer + forward (crop, encode o and
o', decode o and o'_hat, dynamics) + backward + Adam step, i.e.
``ModelTrainer.update``. Reports the median of ``--repeats`` timed updates after
``--warmup`` untimed ones, with min/max, for fp32 and bf16 autocast, with and
without channels_last; also how far bf16's loss and gradient are from fp32's.

    nice .venv/bin/python benchmarks/latent_speed.py
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from latentnn.config import LatentConfig, make_config
from latentnn.demos.episode import Episode
from latentnn.experiments.bench_output import write_dict_rows
from latentnn.latent.model import LatentModel
from latentnn.latent.trainer import ModelTrainer
from latentnn.replay import ReplayBuffer

RESULTS = Path(__file__).parent / "results"

# name -> (image size, crop, LatentConfig overrides)
SIZES: dict[str, tuple[int, int, dict]] = {
    "paper": (128, 112, {}),
    # candidates for the cpu preset (64 px, crop 56): decoder/dynamics widths
    "cpu-c128-h128-d512": (64, 56, {}),
    "cpu-c64-h128-d256": (
        64,
        56,
        {"decoder_channels": 64, "decoder_hidden": 128, "dynamics_hidden": 256},
    ),
    "cpu-c32-h64-d128": (
        64,
        56,
        {"decoder_channels": 32, "decoder_hidden": 64, "dynamics_hidden": 128},
    ),
    "cpu-c16-h64-d128": (
        64,
        56,
        {"decoder_channels": 16, "decoder_hidden": 64, "dynamics_hidden": 128},
    ),
    # the above with the release's model-encoder strides 2,2,2 (time it with --batch 64 too)
    "cpu-c16-h64-d128-s222": (
        64,
        56,
        {
            "decoder_channels": 16,
            "decoder_hidden": 64,
            "dynamics_hidden": 128,
            "encoder_strides": "2,2,2",
        },
    ),
}


def random_buffer(image_size: int, n: int = 512, seed: int = 0) -> ReplayBuffer:
    rng = np.random.default_rng(seed)
    ep = Episode(
        obs=rng.integers(0, 256, (n + 1, 6, image_size, image_size), dtype=np.uint8),
        actions=rng.uniform(-1, 1, (n, 7)).astype(np.float32),
        rewards=-np.ones(n, np.float32),
        terminated=np.zeros(n, bool),
        states=np.zeros((n + 1, 1)),
    )
    return ReplayBuffer((6, image_size, image_size), 7, capacity=8, demos=[ep])


def time_updates(trainer: ModelTrainer, buf: ReplayBuffer, batch: int, warmup: int, repeats: int):
    rng = np.random.default_rng(1)
    valid = np.flatnonzero(buf.valid)
    times = []
    for i in range(warmup + repeats):
        slots = valid[rng.integers(0, len(valid), batch)]
        t0 = time.perf_counter()
        trainer.update(buf, slots)
        if i >= warmup:
            times.append(time.perf_counter() - t0)
    return times


def bf16_error(cfg: LatentConfig, size: int, crop: int, buf: ReplayBuffer, batch: int):
    """Relative loss difference and gradient cosine of bf16 autocast vs fp32."""
    torch.manual_seed(0)
    model = LatentModel(cfg, (6, size, size), crop)
    b = buf.gather(np.arange(batch))
    out = {}
    for name, dtype in (("fp32", None), ("bf16", torch.bfloat16)):
        model.zero_grad()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=dtype is not None):
            loss, _ = model.loss(b.obs, b.action, b.next_obs, torch.Generator().manual_seed(0))
        loss.backward()
        grad = torch.cat([p.grad.flatten() for p in model.parameters() if p.grad is not None])
        out[name] = (loss.item(), grad)
    rel = abs(out["bf16"][0] - out["fp32"][0]) / abs(out["fp32"][0])
    cos = torch.nn.functional.cosine_similarity(out["bf16"][1], out["fp32"][1], dim=0).item()
    return rel, cos


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", default=",".join(SIZES), help="comma list of " + ", ".join(SIZES))
    p.add_argument("--batch", type=int, default=128)
    p.add_argument("--warmup", type=int, default=1)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--modes", default="fp32,bf16,fp32-cl,bf16-cl")
    p.add_argument("--out", default=str(RESULTS / "latent_speed"))
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    base = make_config("paper").latent
    rows = []
    for name in args.sizes.split(","):
        size, crop, over = SIZES[name]
        cfg = replace(base, **over)
        buf = random_buffer(size)
        for mode in args.modes.split(","):
            torch.manual_seed(0)
            model = LatentModel(cfg, (6, size, size), crop)
            dtype = torch.bfloat16 if mode.startswith("bf16") else None
            trainer = ModelTrainer(model, cfg, "cpu", dtype, channels_last=mode.endswith("-cl"))
            times = time_updates(trainer, buf, args.batch, args.warmup, args.repeats)
            row = {
                "size": name,
                "image": size,
                "crop": crop,
                "decoder_channels": cfg.decoder_channels,
                "decoder_hidden": cfg.decoder_hidden,
                "dynamics_hidden": cfg.dynamics_hidden,
                "mode": mode,
                "median_ms": 1000 * statistics.median(times),
                "min_ms": 1000 * min(times),
                "max_ms": 1000 * max(times),
                "params": sum(q.numel() for q in model.parameters()),
            }
            rows.append(row)
            print(
                f"{name:20s} {mode:8s} median {row['median_ms']:8.1f} ms "
                f"(min {row['min_ms']:.1f}, max {row['max_ms']:.1f})",
                flush=True,
            )
        rel, cos = bf16_error(cfg, size, crop, buf, min(args.batch, 32))
        for row in rows:
            if row["size"] == name:
                row["bf16_loss_rel_err"], row["bf16_grad_cos"] = rel, cos
        print(f"{name:20s} bf16 vs fp32: loss rel err {rel:.2e}, grad cosine {cos:.4f}")
    out = Path(args.out)
    write_dict_rows(out.with_suffix(".csv"), rows)
    with open(out.with_suffix(".md"), "w") as f:
        f.write("# Latent-model update time\n\n")
        f.write(f"Command: `nice .venv/bin/python {' '.join(sys.argv)}`\n\n")
        f.write(
            f"Machine: {platform.processor() or platform.machine()}, torch {torch.__version__}, "
            f"{args.threads} threads, batch {args.batch}, median of {args.repeats} updates "
            f"after {args.warmup} warm-up (the CPU is shared, so min is the cleanest figure).\n\n"
        )
        f.write(
            "| size | image/crop | dec ch / dec hid / dyn hid | mode | median ms | min | max |\n"
        )
        f.write("|---|---|---|---|---|---|---|\n")
        for r in rows:
            f.write(
                f"| {r['size']} | {r['image']}/{r['crop']} | {r['decoder_channels']} / "
                f"{r['decoder_hidden']} / {r['dynamics_hidden']} | {r['mode']} | "
                f"{r['median_ms']:.1f} | {r['min_ms']:.1f} | {r['max_ms']:.1f} |\n"
            )
        f.write("\nbf16 autocast vs fp32 on one batch of 32 (same crops and noise):\n\n")
        for name in dict.fromkeys(r["size"] for r in rows):
            r = next(r for r in rows if r["size"] == name)
            f.write(
                f"- {name}: loss relative error {r['bf16_loss_rel_err']:.2e}, "
                f"gradient cosine {r['bf16_grad_cos']:.4f}\n"
            )
    print(f"wrote {out.with_suffix('.csv')} and {out.with_suffix('.md')}")


if __name__ == "__main__":
    main()
