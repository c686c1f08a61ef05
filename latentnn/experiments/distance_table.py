"""The paper's PointMaze distance table (Table "point_maze", DESIGN.md "PointMaze check").

Per seed: collect PointMaze transitions (random-start, random-action episodes
plus scripted-policy episodes), train a plain VAE (same encoder/decoder, no
dynamics: ``dynamics_weight = next_recon_weight = 0``) and the ADM model, both
without augmentation (crop = image), then compare four distances between the
observations of a = (0.8, 0.8), b = (0.8, 1.3), c = (2.8, 0.8) (D4RL maze2d
coordinates): ground-truth L2, pixel L2, VAE latent L2 and ADM.

    nice .venv/bin/python -m latentnn.experiments.distance_table --seeds 3 --image-size 32
"""

from __future__ import annotations

import argparse
import csv
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from latentnn.config import LatentConfig, make_config
from latentnn.demos.collect import rollout
from latentnn.demos.episode import Episode
from latentnn.latent.model import LatentModel
from latentnn.latent.trainer import ModelTrainer
from latentnn.replay import ReplayBuffer

STATES = {"a": (0.8, 0.8), "b": (0.8, 1.3), "c": (2.8, 0.8)}
PAPER_RATIOS = {"ground_truth": 0.25, "pixel": 0.982, "vae": 11.76, "adm": 0.484}
METRICS = tuple(PAPER_RATIOS)
COLUMNS = ("metric", "d_ab", "d_ac", "ratio", "ratio_std", "paper_ratio", "latent_spread")
# A model whose latent means vary less than this across the data (mean per-dimension
# std) ignores its input: its distances, and their ratio, carry no information.
COLLAPSED_SPREAD = 1e-3


# ---- data -----------------------------------------------------------------------
def make_pointmaze(image_size: int, seed: int):
    from latentnn.envs import make_env

    return make_env("pointmaze", image_size=image_size, seed=seed)


def make_policy(env: Any, rng: np.random.Generator):
    from latentnn.demos.scripted_pointmaze import PointMazePolicy

    return PointMazePolicy(env, rng)


def random_reset_options(env: Any, rng: np.random.Generator) -> dict[str, Any]:
    """Start at a uniformly random free position of the U-maze (world coordinates)."""
    from latentnn.envs.pointmaze import is_free

    while True:
        xy = rng.uniform(-2.5, 2.5, 2)
        if is_free(xy):
            return {"pos": xy}


def run_episode(env, act, rng, options: dict[str, Any], max_steps: int) -> Episode:
    """Roll out ``act(obs, info)`` for at most ``max_steps`` steps."""
    return rollout(env, act, int(rng.integers(2**31)), options=options, max_steps=max_steps)


class SmoothRandomActions:
    """Temporally correlated random actions (so random episodes travel, not jitter)."""

    def __init__(self, rng: np.random.Generator, keep: float = 0.8) -> None:
        self.rng, self.keep = rng, keep
        self.a = np.zeros(7, np.float32)

    def reset(self, info: dict[str, Any]) -> None:
        self.a = self.rng.uniform(-1, 1, 7).astype(np.float32)

    def __call__(self, obs, info) -> np.ndarray:
        noise = self.rng.uniform(-1, 1, 7).astype(np.float32)
        self.a = np.clip(self.keep * self.a + (1 - self.keep) * noise * 2, -1, 1)
        return self.a


def collect(
    env, rng: np.random.Generator, num_random: int, random_len: int, num_scripted: int
) -> tuple[list[Episode], list[Episode]]:
    """(scripted episodes, random episodes)."""
    scripted = [
        run_episode(env, make_policy(env, rng), rng, {}, env.max_steps) for _ in range(num_scripted)
    ]
    rand = [
        run_episode(env, SmoothRandomActions(rng), rng, random_reset_options(env, rng), random_len)
        for _ in range(num_random)
    ]
    return scripted, rand


def blank_second_camera(obs: np.ndarray) -> np.ndarray:
    """Zero channels 3-5 (camera 1): a single top-down camera, as in the paper's figure."""
    obs = obs.copy()
    obs[..., 3:6, :, :] = 0
    return obs


def fill_buffer(scripted: list[Episode], rand: list[Episode]) -> ReplayBuffer:
    obs_shape = scripted[0].obs.shape[1:] if scripted else rand[0].obs.shape[1:]
    capacity = sum(ep.length + 1 for ep in rand) + 1
    buf = ReplayBuffer(obs_shape, 7, capacity, demos=scripted)
    for ep in rand:
        buf.start_episode(ep.obs[0])
        for t in range(ep.length):
            buf.add(ep.actions[t], ep.rewards[t], ep.obs[t + 1], bool(ep.terminated[t]))
    return buf


def table_data(
    env, rng: np.random.Generator, num_random: int, random_len: int, num_scripted: int, cameras: str
) -> tuple[ReplayBuffer, dict[str, torch.Tensor]]:
    """(buffer of collected transitions, uint8 obs [1, 6, H, W] of states a, b, c); with
    ``cameras == "top"`` camera 1 is blanked in both."""
    scripted, rand = collect(env, rng, num_random, random_len, num_scripted)
    obs = {k: env.place(xy).copy() for k, xy in STATES.items()}
    if cameras == "top":
        for ep in scripted + rand:
            ep.obs = blank_second_camera(ep.obs)
        obs = {k: blank_second_camera(o) for k, o in obs.items()}
    return fill_buffer(scripted, rand), {k: torch.from_numpy(o)[None] for k, o in obs.items()}


# ---- models ---------------------------------------------------------------------
def train_model(
    cfg: LatentConfig, buf: ReplayBuffer, image_size: int, seed: int, device: str
) -> tuple[LatentModel, dict[str, float]]:
    torch.manual_seed(seed)
    model = LatentModel(cfg, (6, image_size, image_size), crop_size=image_size)
    autocast = torch.bfloat16 if torch.device(device).type == "cpu" else None
    trainer = ModelTrainer(model, cfg, device, autocast_dtype=autocast, channels_last=True)
    metrics = trainer.fit(buf, np.random.default_rng(seed))
    return model.eval(), metrics


@torch.no_grad()
def latent_spread(model: LatentModel, buf: ReplayBuffer, device: str, n: int = 512) -> float:
    """Mean over latent dimensions of the std of the encoder means over ``n`` stored
    observations spread evenly over the buffer."""
    slots = np.flatnonzero(buf.valid)
    slots = slots[np.linspace(0, len(slots) - 1, min(n, len(slots))).astype(int)]
    z = model.embed(buf.gather(slots).obs.to(device))
    return float(z.std(0).mean())


def pair_distances(points: dict[str, torch.Tensor]) -> tuple[float, float]:
    """(d(a, b), d(a, c)) for vectors keyed a, b, c."""
    return (
        float((points["a"] - points["b"]).norm()),
        float((points["a"] - points["c"]).norm()),
    )


# ---- the table --------------------------------------------------------------------
def distance_table(
    seeds: int = 3,
    image_size: int = 32,
    out_csv: Path | None = None,
    *,
    preset: str = "cpu",
    max_updates: int = 1500,
    num_random: int = 60,
    random_len: int = 40,
    num_scripted: int = 10,
    device: str = "cpu",
    cameras: str = "top",
    overrides: dict[str, Any] | None = None,
    make_env_fn: Callable[[int, int], Any] = make_pointmaze,
    log: Callable[[str], None] | None = print,
) -> list[dict[str, Any]]:
    """Rows ``{metric, d_ab, d_ac, ratio, ratio_std, paper_ratio}`` (means over seeds),
    one per metric in ``METRICS``; also written to ``out_csv`` if given.

    ``overrides`` are ``latent.*`` config overrides for both models (e.g. widths).
    ``cameras``: "top" blanks camera 1 (the ball-following view) in all data, so the
    comparison is on one top-down image like the paper's figure; "both" keeps it.
    """
    if cameras not in ("top", "both"):
        raise ValueError(f"cameras must be 'top' or 'both', got {cameras!r}")
    per_seed: dict[str, list[tuple[float, float]]] = {m: [] for m in METRICS}
    spread: dict[str, list[float]] = {m: [] for m in METRICS}
    for seed in range(seeds):
        t0 = time.perf_counter()
        cfg = make_config(
            preset,
            {
                "env.task": "fake",  # only the latent section is used here
                "latent.max_updates": max_updates,
                **(overrides or {}),
            },
        ).latent
        env = make_env_fn(image_size, seed)
        rng = np.random.default_rng(seed)
        buf, obs = table_data(env, rng, num_random, random_len, num_scripted, cameras)
        if hasattr(env, "close"):
            env.close()

        gt = {k: torch.tensor(xy, dtype=torch.float64) for k, xy in STATES.items()}
        per_seed["ground_truth"].append(pair_distances(gt))
        pix = {k: o.double().flatten() / 255.0 for k, o in obs.items()}
        per_seed["pixel"].append(pair_distances(pix))

        vae_cfg = LatentConfig(**{**vars(cfg), "dynamics_weight": 0.0, "next_recon_weight": 0.0})
        for name, mcfg in (("vae", vae_cfg), ("adm", cfg)):
            model, metrics = train_model(mcfg, buf, image_size, seed, device)
            z = {k: model.embed(o.to(device)).cpu()[0] for k, o in obs.items()}
            per_seed[name].append(pair_distances(z))
            spread[name].append(latent_spread(model, buf, device))
            if log:
                log(
                    f"seed {seed} {name}: {int(metrics['model/updates'])} updates "
                    f"({'plateau' if metrics['model/stop_reason'] else 'max_updates'}), "
                    f"val loss {metrics['model/val_loss']:.1f}, "
                    f"d_ab {per_seed[name][-1][0]:.4g}, d_ac {per_seed[name][-1][1]:.4g}, "
                    f"latent spread {spread[name][-1]:.3g}"
                )
        if log:
            log(
                f"seed {seed}: {len(buf)} transitions "
                f"({buf.num_demo_transitions} scripted), {time.perf_counter() - t0:.0f} s"
            )

    rows = []
    for m in METRICS:
        d = np.asarray(per_seed[m])
        # a collapsed encoder (all latents equal) gives 0 / 0: reported as nan
        with np.errstate(divide="ignore", invalid="ignore"):
            ratios = d[:, 0] / d[:, 1]
        rows.append(
            {
                "metric": m,
                "d_ab": float(d[:, 0].mean()),
                "d_ac": float(d[:, 1].mean()),
                "ratio": float(ratios.mean()),
                "ratio_std": float(ratios.std()),
                "paper_ratio": PAPER_RATIOS[m],
                # smallest over seeds: one collapsed seed makes the mean ratio meaningless
                "latent_spread": min(spread[m]) if spread[m] else math.nan,
            }
        )
    if out_csv is not None:
        out_csv = Path(out_csv)
        out_csv.parent.mkdir(parents=True, exist_ok=True)
        with open(out_csv, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=COLUMNS)
            w.writeheader()
            w.writerows(rows)
    return rows


def format_table(rows: list[dict[str, Any]]) -> str:
    lines = [
        "| metric | d(a,b) | d(a,c) | ratio (mean +/- std) | paper ratio | latent spread |",
        "|---|---|---|---|---|---|",
    ]
    collapsed = []
    for r in rows:
        sp = r.get("latent_spread", math.nan)
        lines.append(
            f"| {r['metric']} | {r['d_ab']:.4g} | {r['d_ac']:.4g} | "
            f"{r['ratio']:.3f} +/- {r['ratio_std']:.3f} | {r['paper_ratio']} | "
            f"{'-' if math.isnan(sp) else f'{sp:.3g}'} |"
        )
        if sp < COLLAPSED_SPREAD:
            collapsed.append(r["metric"])
    if collapsed:
        lines.append(
            f"\nCollapsed encoder ({', '.join(collapsed)}): latent means vary by less than "
            f"{COLLAPSED_SPREAD:g} across the data, so its ratio carries no information."
        )
    return "\n".join(lines)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seeds", type=int, default=3)
    # at 32 px the ball is under a pixel wide in the top-down view; 64 px shows it
    p.add_argument("--image-size", type=int, default=64)
    p.add_argument("--out", type=Path, default=Path("benchmarks/results/distance_table.csv"))
    p.add_argument("--preset", default="cpu")
    p.add_argument("--max-updates", type=int, default=1500)
    p.add_argument("--num-random", type=int, default=60)
    p.add_argument("--random-len", type=int, default=40)
    p.add_argument("--num-scripted", type=int, default=10)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--cameras", choices=("top", "both"), default="top")
    p.add_argument(
        "--set", action="append", default=[], help="latent.KEY=VALUE override (repeatable)"
    )


def run_from_args(args: argparse.Namespace) -> int:
    torch.set_num_threads(args.threads)
    overrides = dict(kv.split("=", 1) for kv in args.set)
    rows = distance_table(
        args.seeds,
        args.image_size,
        args.out,
        preset=args.preset,
        max_updates=args.max_updates,
        num_random=args.num_random,
        random_len=args.random_len,
        num_scripted=args.num_scripted,
        cameras=args.cameras,
        overrides=overrides,
    )
    print(format_table(rows))
    return 0


def main() -> None:
    p = argparse.ArgumentParser(description="PointMaze distance table (paper Table point_maze)")
    add_arguments(p)
    run_from_args(p.parse_args())


if __name__ == "__main__":
    main()
