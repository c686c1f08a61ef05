"""One latent-model phase on a task's demonstrations, per configuration: does the model
separate the demo frames, and what does a phase cost?

For each ``--variant NAME:KEY=VALUE,KEY=VALUE`` (latent-config overrides over ``--preset``)
it builds the ``full`` method's latent stage on the demos of ``--demos``, fills a replay
buffer with them, runs one phase (the first of a run: ``latent.max_updates`` updates or
the preset's stopping rule) and prints:

* ``spread``: mean per-dimension std of the encoder means over the demo frames (below 1e-3:
  collapsed; the bonus test then compares distances of ~1e-4);
* ``epsilon``: the bonus threshold the phase leaves (``DemoIndex.epsilon``);
* ``step_over_spread``: sqrt(epsilon) / spread, how far apart consecutive demo frames are
  relative to the spread of all of them;
* ``recon_mse``, ``next_mse`` of the phase's last batch, and ``s_per_update``.

Variants run one after another on the same buffer and with the same seed.

    nice .venv/bin/python benchmarks/latent_phase_probe.py --demos demos/lift.hdf5 \\
        --variant old:encoder_strides=2,1,1,decoder_channels=32,batch_size=128 --variant cheap:
"""

from __future__ import annotations

import argparse
import re
import time
from pathlib import Path

import numpy as np
import torch

from latentnn.config import make_config
from latentnn.demos.io import load_demos
from latentnn.experiments.bench_output import write_dict_rows
from latentnn.latent.stage import LatentStage
from latentnn.replay import ReplayBuffer
from latentnn.runtime import make_runtime


def parse_variant(text: str) -> tuple[str, dict[str, str]]:
    name, _, body = text.partition(":")
    # split at the commas that start a KEY=, so a value may hold commas (encoder_strides=2,2,2)
    pairs = (kv.split("=", 1) for kv in re.split(r",(?=\w+=)", body) if kv)
    return name, {f"latent.{key}": value for key, value in pairs}


def probe(cfg, demos, buffer: ReplayBuffer, seed: int) -> dict[str, float]:
    torch.manual_seed(seed)
    obs_shape = buffer.obs_shape
    stage = LatentStage(cfg, demos, obs_shape, make_runtime(cfg.train), buffer.actions.shape[1])
    t0 = time.perf_counter()
    metrics = stage.fit(buffer, np.random.default_rng(seed))
    seconds = time.perf_counter() - t0
    z = stage.index.latents
    spread = float(z.std(0).mean())
    eps = float(stage.index.epsilon)
    return {
        "updates": metrics.get("model/updates", float("nan")),
        "spread": spread,
        "epsilon": eps,
        "step_over_spread": float(np.sqrt(max(eps, 0.0)) / max(spread, 1e-12)),
        "recon_mse": metrics.get("model/recon_mse", float("nan")),
        "next_mse": metrics.get("model/next_mse", float("nan")),
        "s_per_update": seconds / max(1.0, metrics.get("model/updates", 1.0)),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--demos", required=True)
    p.add_argument("--preset", default="cpu")
    p.add_argument("--variant", action="append", required=True, help="NAME:KEY=VALUE,...")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", type=Path, default=None, help="CSV of the rows")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    demos, meta = load_demos(args.demos)
    buffer = ReplayBuffer(demos[0].obs.shape[1:], demos[0].actions.shape[1], 8, demos)
    rows = []
    for text in args.variant:
        name, over = parse_variant(text)
        cfg = make_config(
            args.preset,
            {"env.image_size": meta["image_size"], "train.method": "full", **over},
        )
        row = {"variant": name, **probe(cfg, demos, buffer, args.seed)}
        rows.append(row)
        cells = (f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in row.items())
        print(" ".join(cells), flush=True)
    if args.out:
        write_dict_rows(args.out, rows)


if __name__ == "__main__":
    main()
