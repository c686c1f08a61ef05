"""Does the model encoder see the PointMaze ball, and does it order states by path length?

Trains one latent model (ADM, or a plain VAE with ``--vae``) on the distance
table's data (the top-down camera, uniform random starts with random actions +
scripted episodes) and every ``--every`` updates prints what decides whether the
table means anything:

* ``ball_mse``: the decoder's squared error on the ball's pixels (pixels that
  differ from the data's median image), against ``bg_mse`` on all the others;
  a model that has not drawn the ball has not encoded where it is;
* ``spread``: mean per-dimension std of the encoder means over the data
  (below 1e-3: collapsed);
* ``ratio``: d(a, b) / d(a, c) for the paper's states (ground truth 0.25,
  geodesic 0.106, paper's ADM 0.484);
* ``rho``: Spearman correlation of latent distances with geodesic distances
  over random pairs of free states.

The data of a seed is built once and kept in ``--data-dir`` so that several
settings, run one after another or side by side, see the same transitions.

    nice .venv/bin/python benchmarks/latent_levers.py --updates 3000 --every 250 \\
        --set latent.decoder_std=0.3 --out benchmarks/results/latent_levers/std0.3.csv
"""

from __future__ import annotations

import argparse
import csv
import time
from pathlib import Path

import numpy as np
import torch

from latentnn.config import LatentConfig, make_config
from latentnn.experiments import distance_table as dt
from latentnn.latent.model import LatentModel
from latentnn.latent.trainer import ModelTrainer
from latentnn.runtime import cpu_autocast_dtype


def load_data(args) -> tuple:
    path = args.data_dir / f"seed{args.seed}_{args.image_size}px_{args.num_random}.pt"
    if path.exists():
        return torch.load(path, weights_only=False)
    env = dt.make_pointmaze(args.image_size, args.seed)
    rng = np.random.default_rng(args.seed)
    data = dt.table_data(env, rng, args.num_random, 50, 10, "top", None, args.num_pairs)
    env.close()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    torch.save(data, tmp)
    tmp.rename(path)
    return data


@torch.no_grad()
def ball_errors(model: LatentModel, images: torch.Tensor, median: torch.Tensor) -> tuple:
    """(MSE on ball pixels, MSE elsewhere) of decoder(mu(x)) for uint8 images [N, 3, H, W]."""
    x = images.float() / 255
    mask = ((x - median).abs().sum(1, keepdim=True) > 0.1).expand_as(x)
    mu = model.embed(images)  # the encoder's own input path (less the mean image if set)
    err = (model.decode(mu).float() - x).pow(2)
    return float(err[mask].mean()), float(err[~mask].mean())


def rng_pick(slots: np.ndarray, seed: int, n: int = 2048) -> np.ndarray:
    return np.random.default_rng(seed + 1).permutation(slots)[:n]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--image-size", type=int, default=72)
    p.add_argument("--updates", type=int, default=3000)
    p.add_argument("--every", type=int, default=250)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--num-random", type=int, default=20_000)
    p.add_argument("--num-pairs", type=int, default=300)
    p.add_argument("--recipe", default="release")
    p.add_argument("--vae", action="store_true", help="plain VAE (no dynamics terms)")
    p.add_argument(
        "--fp32", action="store_true", help="no bf16 autocast (off anyway without native bf16)"
    )
    p.add_argument("--data-dir", type=Path, default=Path("/tmp/latentnn_levers"))
    p.add_argument("--out", type=Path, default=None, help="CSV of the measurements")
    p.add_argument("--set", action="append", default=[], help="latent.KEY=VALUE (repeatable)")
    args = p.parse_args()
    torch.set_num_threads(args.threads)

    t0 = time.perf_counter()
    buf, obs, pairs, pair_obs = load_data(args)
    from gymnasium_robotics.envs.maze.maps import U_MAZE

    from latentnn.experiments.geodesic import GeodesicMap

    geo = GeodesicMap(U_MAZE).distances(pairs[:, 0], pairs[:, 1])
    slots = np.flatnonzero(buf.valid)
    sample = buf.gather(slots[np.linspace(0, len(slots) - 1, 512).astype(int)]).obs
    median = (sample.float() / 255).median(0).values
    probe = pair_obs.flatten(0, 1)[:128]

    overrides = dict(kv.split("=", 1) for kv in args.set)
    cfg = make_config(
        "cpu",
        {"env.task": "fake", "latent.recipe": args.recipe, "latent.stop_mse": 0, **overrides},
    ).latent
    if args.vae:
        cfg = LatentConfig(**{**vars(cfg), "dynamics_weight": 0.0, "next_recon_weight": 0.0})
    torch.manual_seed(args.seed)
    size = args.image_size
    model = LatentModel(cfg, (3, size, size), crop_size=size)
    autocast = None if args.fp32 else cpu_autocast_dtype()
    trainer = ModelTrainer(model, cfg, "cpu", autocast_dtype=autocast, channels_last=True)
    if cfg.mean_image or cfg.fg_weight > 0:  # as ModelTrainer.fit does before its first update
        model.set_image_mean(buf.gather(np.sort(rng_pick(slots, args.seed))).obs)
    name = (
        ("vae " if args.vae else "adm ")
        + ("fp32 " if autocast is None else "")
        + " ".join(args.set)
    )
    print(f"{name}: {len(slots)} transitions, data in {time.perf_counter() - t0:.0f} s", flush=True)
    rng = np.random.default_rng(args.seed)
    rows = []
    start = time.perf_counter()
    for u in range(1, args.updates + 1):
        m = trainer.update(buf, slots[rng.integers(0, len(slots), cfg.batch_size)])
        if u % args.every:
            continue
        model.eval()
        z = {k: model.embed(o)[0] for k, o in obs.items()}
        d_ab, d_ac = dt.pair_distances(z)
        rho = dt.spearman(dt.row_distances(dt.embed_pairs(model, pair_obs, "cpu")), geo)
        ball, bg = ball_errors(model, probe, median)
        row = {
            "updates": u,
            "loss": m["loss"],
            "kl": m["kl_loss"],
            "dyn_kl": m.get("dynamics_kl", float("nan")),
            "mse": m["mse"],
            "ball_mse": ball,
            "bg_mse": bg,
            "spread": dt.latent_spread(model, buf, "cpu"),
            "ratio": d_ab / d_ac if d_ac > 0 else float("nan"),
            "rho": rho,
            "seconds": time.perf_counter() - start,
        }
        rows.append(row)
        model.train()
        print(
            f"{name} | " + ", ".join(f"{k} {v:.4g}" for k, v in row.items()),
            flush=True,
        )
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        with open(args.out, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=["setting", *rows[0]])
            w.writeheader()
            w.writerows({"setting": name, **r} for r in rows)


if __name__ == "__main__":
    main()
