"""Cost of the exploration reward hook at the cpu-preset size (64 px, crop 56, batch 128).

Measures, with the cpu-preset latent model:
  * sample-time encoding of 128 o' (what every batch pays without a cache);
  * the cached hook on a batch whose slots are all cached (fingerprint + gather
    + nearest neighbour), i.e. the steady-state cost;
  * the expected per-update cost of the cache over one model phase
    (``latent.model_every`` SAC updates), from the number of distinct slots a
    phase samples (uniform replay + p_d demo slots) times the per-frame cost;
  * the nearest-neighbour search alone vs the number of demo states;
  * one cpu-preset SAC update, for scale.

    nice .venv/bin/python benchmarks/explore_cost.py
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

from latentnn.config import make_config, value_bounds
from latentnn.explore import ExplorationReward
from latentnn.latent.metric import DemoIndex
from latentnn.latent.model import LatentModel
from latentnn.replay import Batch
from latentnn.runtime import cpu_autocast_dtype

RESULTS = Path(__file__).parent / "results"


def timeit(fn, repeats: int, warmup: int = 2) -> tuple[float, float, float]:
    """(median, min, max) milliseconds of ``fn()``."""
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(1000 * (time.perf_counter() - t0))
    return statistics.median(ts), min(ts), max(ts)


def make_batch(frames: torch.Tensor, slots: torch.Tensor) -> Batch:
    b = len(slots)
    return Batch(
        obs=frames,
        action=torch.zeros(b, 7),
        reward=-torch.ones(b),
        next_obs=frames,
        terminated=torch.zeros(b),
        is_demo=torch.zeros(b, dtype=torch.bool),
        index=slots,
    )


def distinct_slots_per_phase(n: int, updates: int, batch: int, n_demo: int, p_d: float) -> float:
    """Expected distinct transitions sampled in ``updates`` batches: ceil(p_d b) from the
    demo slots, the rest uniform over all ``n`` transitions (ReplayBuffer.sample_slots)."""
    k_demo = int(np.ceil(p_d * batch))
    draws_all = updates * (batch - k_demo)
    draws_demo = updates * k_demo
    online = n - n_demo
    # a demo slot is hit by either stream; an online slot only by the uniform one
    p_demo = 1 - np.exp(-draws_demo / n_demo - draws_all / n)
    p_online = 1 - np.exp(-draws_all / n)
    return n_demo * p_demo + online * p_online


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--repeats", type=int, default=15)
    p.add_argument("--out", default=str(RESULTS / "explore_cost.md"))
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    cfg = make_config("cpu", {"env.task": "fake"})
    s, crop, b = cfg.env.image_size, cfg.env.crop_size, cfg.replay.batch_size
    model = LatentModel(cfg.latent, (6, s, s), crop).set_channels_last(True)
    g = torch.Generator().manual_seed(0)
    frames = torch.randint(0, 256, (b, 6, s, s), dtype=torch.uint8, generator=g)
    slots = torch.arange(b) * 7

    # demo index from given latents (the encoder's demo pass is per model phase, not per batch)
    num_demo = 1000
    index = DemoIndex.from_latents([torch.randn(num_demo, cfg.latent.latent_dim, generator=g)])
    lines = []

    enc = timeit(lambda: model.embed(frames), args.repeats)
    direct = ExplorationReward(model, index, cfg.explore, crop, cache=False)
    cached = ExplorationReward(model, index, cfg.explore, crop, cache=True)
    batch = make_batch(frames, slots)
    hook_direct = timeit(lambda: direct(batch), args.repeats)
    cached(batch)  # fill
    hook_hit = timeit(lambda: cached(batch), args.repeats)
    per_frame = enc[1] / b  # cleanest (min) figure

    sac_dtype = cpu_autocast_dtype()  # bf16 only where the CPU has it natively
    try:
        from latentnn.agent.sac import SACAgent

        agent = SACAgent(
            cfg.agent,
            (6, s, s),
            7,
            crop,
            value_bounds(cfg),
            torch.device("cpu"),
            autocast_dtype=sac_dtype,
            channels_last=True,
        )
        sac = timeit(lambda: agent.update(batch, 0), max(5, args.repeats // 3))
        sac_line = f"{sac[0]:.1f} ms median (min {sac[1]:.1f}, max {sac[2]:.1f})"
        sac_ms = sac[1]
    except Exception as exc:  # the agent is optional for this benchmark
        sac_line, sac_ms = f"not measured ({type(exc).__name__}: {exc}); brief: 50-100 ms", 75.0

    lines += [
        "# Exploration reward cost (cpu preset: 64 px, crop 56, batch 128)",
        "",
        f"Command: `nice .venv/bin/python {' '.join(sys.argv)}`",
        "",
        f"{args.threads} torch threads on a shared 2-core CPU; median (min, max) of "
        f"{args.repeats} calls. Model encoder: {cfg.latent.encoder_channels} channels, "
        "3 convs (stride 2, 1, 1), fp32, channels_last.",
        "",
        f"- cpu-preset SAC update ({'bf16' if sac_dtype else 'fp32'}, channels_last, "
        f"no hook): {sac_line}",
        f"- sample-time: encode 128 o' = {enc[0]:.1f} ms (min {enc[1]:.1f}, max {enc[2]:.1f}); "
        f"whole hook {hook_direct[0]:.1f} ms (min {hook_direct[1]:.1f})",
        f"- cached, all slots fresh (fingerprint + gather + NN over {num_demo} demo states): "
        f"{hook_hit[0]:.2f} ms (min {hook_hit[1]:.2f}, max {hook_hit[2]:.2f})",
        "",
        f"Per model phase ({cfg.latent.model_every} SAC updates, p_d = 0.15, "
        f"{num_demo} demo transitions), expected encodes with the cache = distinct "
        "slots sampled (each encoded once per model version), at the measured "
        f"{per_frame:.3f} ms per frame:",
        "",
        "| transitions in buffer | distinct slots / phase | cached ms / update | "
        "sample-time ms / update | cached, % of SAC update |",
        "|---|---|---|---|---|",
    ]
    updates = cfg.latent.model_every
    for n in (2_000, 10_000, 50_000, 100_000):
        distinct = distinct_slots_per_phase(n, updates, b, num_demo, 0.15)
        cached_ms = hook_hit[1] + distinct * per_frame / updates
        lines.append(
            f"| {n:,} | {distinct:,.0f} | {cached_ms:.2f} | {hook_direct[1]:.1f} | "
            f"{100 * cached_ms / sac_ms:.1f}% |"
        )
    lines += [
        "",
        "Choice: cache (ExploreConfig.cache_latents = True). It gives the same rewards as "
        "sample-time encoding (tests/test_latent.py::test_cached_reward_equals_sample_time_reward)"
        " and is never more expensive: a slot is encoded at most once per model version.",
        "",
        "## Nearest neighbour (exact, d = 16, float32) vs demo states",
        "",
        "The cache also keeps each slot's nearest demo state, so the search runs only on "
        "the batch's stale rows: with a full 100k-transition buffer that is "
        "{k} rows per update on average over a phase (distinct slots / updates).",
        "",
        "| demo states | B = 128, ms (median) | min | max | % of SAC update (min) "
        "| cached: B = {k}, ms (min) | % of SAC update |",
        "|---|---|---|---|---|---|---|",
    ]
    k = int(np.ceil(distinct_slots_per_phase(100_000, updates, b, num_demo, 0.15) / updates))
    lines = [line.replace("{k}", str(k)) for line in lines]
    q = torch.randn(b, cfg.latent.latent_dim, generator=g)
    for n in (100, 1_000, 10_000, 100_000):
        idx = DemoIndex.from_latents([torch.randn(n, cfg.latent.latent_dim, generator=g)])
        t = timeit(lambda idx=idx: idx.nearest(q), args.repeats)
        tk = timeit(lambda idx=idx: idx.nearest(q[:k]), args.repeats)
        lines.append(
            f"| {n:,} | {t[0]:.2f} | {t[1]:.2f} | {t[2]:.2f} | {100 * t[1] / sac_ms:.1f}% "
            f"| {tk[1]:.2f} | {100 * tk[1] / sac_ms:.1f}% |"
        )
    text = "\n".join(lines) + "\n"
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(text)
    print(text)


if __name__ == "__main__":
    main()
