"""Does the latent model's encoder see the PointMaze ball? A training-curve probe.

Collects the distance table's PointMaze data (random + scripted episodes, one seed),
trains one latent model on it and prints, every ``--every`` updates: the loss, the
KL term, d(a, b) and d(a, c) for the table's states, the latent spread (mean
per-dimension std of the encoder means over 512 stored observations) and the
fraction of the encoder MLP's ReLU units that are zero on all of them. A spread
near 1e-5 means every image gets the same latent: the encoder ignores its input.

    .venv/bin/python benchmarks/latent_collapse.py --cameras top --image-size 64 \\
        --updates 200 --set latent.dynamics_weight=0 --set latent.next_recon_weight=0
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from latentnn.config import make_config
from latentnn.experiments import distance_table as dt
from latentnn.latent.model import LatentModel
from latentnn.latent.trainer import ModelTrainer


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--image-size", type=int, default=64)
    p.add_argument("--cameras", choices=("top", "both"), default="top")
    p.add_argument("--updates", type=int, default=200)
    p.add_argument("--every", type=int, default=50)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--set", action="append", default=[], help="latent.KEY=VALUE (repeatable)")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    size = args.image_size

    env = dt.make_pointmaze(size, args.seed)
    rng = np.random.default_rng(args.seed)
    buf, obs = dt.table_data(env, rng, 60, 40, 10, args.cameras)
    slots = np.flatnonzero(buf.valid)

    overrides = dict(kv.split("=", 1) for kv in args.set)
    cfg = make_config("cpu", {"env.task": "fake", **overrides}).latent
    torch.manual_seed(args.seed)
    model = LatentModel(cfg, (6, size, size), crop_size=size)
    trainer = ModelTrainer(model, cfg, "cpu", autocast_dtype=torch.bfloat16)
    relus = [m for m in model.encoder.mlp if isinstance(m, torch.nn.ReLU)]
    acts: dict[int, torch.Tensor] = {}
    for i, m in enumerate(relus):
        m.register_forward_hook(lambda mod, inp, out, i=i: acts.__setitem__(i, out.detach()))
    print(f"{len(slots)} transitions, {args.cameras} camera(s), {size} px, overrides {overrides}")
    start = time.perf_counter()
    for u in range(1, args.updates + 1):
        m = trainer.update(buf, slots[rng.integers(0, len(slots), cfg.batch_size)])
        if u % args.every:
            continue
        model.eval()
        z = {k: model.embed(o)[0] for k, o in obs.items()}
        spread = dt.latent_spread(model, buf, "cpu")  # its forward pass also fills acts
        dead = [f"{float((a.float().amax(0) <= 0).float().mean()):.2f}" for a in acts.values()]
        print(
            f"update {u}: loss {m['loss']:.1f}, kl {m['kl_loss']:.2f}, "
            f"d_ab {float((z['a'] - z['b']).norm()):.3g}, "
            f"d_ac {float((z['a'] - z['c']).norm()):.3g}, spread {spread:.3g}, "
            f"dead ReLU fraction {', '.join(dead)}, {time.perf_counter() - start:.0f} s",
            flush=True,
        )


if __name__ == "__main__":
    main()
