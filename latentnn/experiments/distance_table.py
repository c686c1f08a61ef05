"""The paper's PointMaze distance table (Table "point_maze", DESIGN.md "PointMaze check").

Per seed: collect PointMaze transitions (uniform random free starts with i.i.d.
random 2-D actions, plus scripted-policy episodes), train a plain VAE (same
encoder/decoder, no dynamics: ``dynamics_weight = next_recon_weight = 0``) and
the ADM model with the same budget, both without augmentation (crop = image),
then compare distances between the observations of a = (0.8, 0.8),
b = (0.8, 1.3), c = (2.8, 0.8) (D4RL maze2d coordinates, or ``states``):
ground-truth L2, geodesic (shortest free path), pixel L2, VAE latent L2 and ADM.
Beyond the three states, each metric's Spearman rank correlation with the
geodesic distance over ``num_pairs`` random pairs of free states says whether it
is dynamics-aware everywhere (``geodesic_spearman``).

The observation is the top-down camera alone (3 channels, as in the paper's
figure), unless ``cameras="both"``.

    nice .venv/bin/latentnn distance-table --seeds 3 --image-size 72 --recipe release

A table takes hours (an ADM update is ~1.5 s on one AVX2 core), so each model's
training is checkpointed every ``checkpoint_every`` updates into ``checkpoint_dir``
(``<out>.ckpt/`` from the CLI), one file per seed and model, beside each seed's
collected data; running the same command again reads the data back and goes on
from there, and finished models are not trained again. A checkpoint made with other
settings, data, model code or dtype is refused. The folder is removed once the
table is written.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import hashlib
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from latentnn.checkpoint import load_file, save_file
from latentnn.config import LatentConfig, make_config
from latentnn.demos.collect import rollout
from latentnn.demos.episode import Episode
from latentnn.errors import LatentnnError
from latentnn.latent.model import LatentModel
from latentnn.latent.trainer import STOP_REASONS, ModelTrainer
from latentnn.replay import ReplayBuffer
from latentnn.runtime import cpu_autocast_dtype

STATES = {"a": (0.8, 0.8), "b": (0.8, 1.3), "c": (2.8, 0.8)}
PAPER_RATIOS = {
    "ground_truth": 0.25,
    "geodesic": math.nan,
    "pixel": 0.982,
    "vae": 11.76,
    "adm": 0.484,
}
#: the paper's Pixel L2 row (one 3-channel image in [0, 1]): the calibration target
PAPER_PIXEL = (4.10, 4.18)
METRICS = tuple(PAPER_RATIOS)
LEARNED = ("vae", "adm")
COLUMNS = (
    "metric",
    "d_ab",
    "d_ac",
    "ratio",
    "ratio_std",
    "paper_ratio",
    "latent_spread",
    "geodesic_spearman",
    "geodesic_spearman_std",
    "updates",
    "seeds",
    "settings",
)
#: the columns that hold numbers (per-seed means, stds, spreads, counts)
NUMERIC = tuple(c for c in COLUMNS if c not in ("metric", "seeds", "settings"))
DEFAULT_OUT = Path("benchmarks/results/distance_table.csv")
# A model whose latent means vary less than this across the data (mean per-dimension
# std) ignores its input: its distances, and their ratio, carry no information.
COLLAPSED_SPREAD = 1e-3
#: marks a checkpoint folder made by a table run (a folder a person made is left)
MADE_MARK = ".made-by-distance-table"


# ---- data -----------------------------------------------------------------------
def make_pointmaze(image_size: int, seed: int):
    from latentnn.envs import make_env

    return make_env("pointmaze", image_size=image_size, seed=seed)


def make_policy(env: Any, rng: np.random.Generator):
    from latentnn.demos.scripted_pointmaze import PointMazePolicy

    return PointMazePolicy(env, rng)


def random_free_xy(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random free ball position of the U-maze (world coordinates)."""
    from latentnn.envs.pointmaze import is_free

    while True:
        xy = rng.uniform(-2.5, 2.5, 2)
        if is_free(xy):
            return xy


def random_reset_options(env: Any, rng: np.random.Generator) -> dict[str, Any]:
    """Start at a uniformly random free position of the U-maze (world coordinates)."""
    return {"pos": random_free_xy(rng)}


def check_state(d4rl_xy) -> None:
    """Refuse (one line) a D4RL position where the ball would touch a wall."""
    from latentnn.envs.pointmaze import d4rl_to_xy, is_free

    if not is_free(d4rl_to_xy(d4rl_xy)):
        raise LatentnnError(
            f"state {tuple(float(v) for v in d4rl_xy)} is inside a wall or outside the U-maze "
            "(D4RL maze2d coordinates; free cells span about 0.5-3.1): pick a free position"
        )


def parse_states(text: str) -> dict[str, tuple[float, float]]:
    """``"x,y;x,y;x,y"`` (D4RL maze2d coordinates of a, b, c) -> {a, b, c: (x, y)};
    a malformed triple or a state in a wall is one clear error."""
    parts = [p.strip() for p in text.split(";") if p.strip()]
    try:
        pts = [tuple(float(v) for v in p.split(",")) for p in parts]
    except ValueError:
        pts = []
    if len(pts) != 3 or any(len(p) != 2 for p in pts):
        raise LatentnnError(f"--states needs three 'x,y' positions separated by ';', got {text!r}")
    for p in pts:
        check_state(p)
    return dict(zip("abc", pts))


class RandomActions:
    """i.i.d. uniform actions on the two force dimensions; the unused five stay zero."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng

    def __call__(self, obs, info) -> np.ndarray:
        a = np.zeros(7, np.float32)
        a[:2] = self.rng.uniform(-1, 1, 2)
        return a


def run_episode(env, act, rng, options: dict[str, Any], max_steps: int) -> Episode:
    """Roll out ``act(obs, info)`` for at most ``max_steps`` steps."""
    return rollout(env, act, int(rng.integers(2**31)), options=options, max_steps=max_steps)


def collect(
    env, rng: np.random.Generator, num_random: int, random_len: int, num_scripted: int
) -> tuple[list[Episode], list[Episode]]:
    """(scripted episodes, random episodes with at least ``num_random`` transitions)."""
    scripted = [
        run_episode(env, make_policy(env, rng), rng, {}, env.max_steps) for _ in range(num_scripted)
    ]
    rand: list[Episode] = []
    while sum(ep.length for ep in rand) < num_random:
        opts = random_reset_options(env, rng)
        rand.append(run_episode(env, RandomActions(rng), rng, opts, random_len))
    return scripted, rand


def select_cameras(obs: np.ndarray, cameras: str) -> np.ndarray:
    """Channels 0-2 (the top-down camera) of uint8 [..., 6, H, W] for ``cameras="top"``."""
    return obs[..., :3, :, :].copy() if cameras == "top" else obs


def fill_buffer(scripted: list[Episode], rand: list[Episode]) -> ReplayBuffer:
    obs_shape = scripted[0].obs.shape[1:] if scripted else rand[0].obs.shape[1:]
    capacity = sum(ep.length + 1 for ep in rand) + 1
    buf = ReplayBuffer(obs_shape, 7, capacity, demos=scripted)
    for ep in rand:
        buf.start_episode(ep.obs[0])
        for t in range(ep.length):
            buf.add(ep.actions[t], ep.rewards[t], ep.obs[t + 1], bool(ep.terminated[t]))
    return buf


def pair_states(rng: np.random.Generator, num_pairs: int) -> np.ndarray:
    """float64 [num_pairs, 2, 2]: random pairs of free world positions."""
    return np.array([[random_free_xy(rng), random_free_xy(rng)] for _ in range(num_pairs)])


def render_world(env, xy: np.ndarray) -> np.ndarray:
    """uint8 [6, H, W] with the ball at rest at world ``xy``."""
    from latentnn.envs.pointmaze import xy_to_d4rl

    return env.place(xy_to_d4rl(xy)).copy()


def table_data(
    *args: Any, **kwargs: Any
) -> tuple[ReplayBuffer, dict[str, torch.Tensor], np.ndarray, torch.Tensor]:
    """``table_episodes`` (same arguments) with the episodes in a buffer: (buffer of
    collected transitions, uint8 obs [1, C, H, W] of states a, b, c, world positions of
    the random pairs [P, 2, 2], their uint8 obs [P, 2, C, H, W])."""
    scripted, rand, obs, pairs, pair_obs = table_episodes(*args, **kwargs)
    return fill_buffer(scripted, rand), obs, pairs, pair_obs


def table_episodes(
    env,
    rng: np.random.Generator,
    num_random: int,
    random_len: int,
    num_scripted: int,
    cameras: str,
    states: dict[str, tuple[float, float]] | None = None,
    num_pairs: int = 0,
) -> tuple[list[Episode], list[Episode], dict[str, torch.Tensor], np.ndarray, torch.Tensor]:
    """``table_data`` before the buffer: (scripted episodes, random episodes, obs of a,
    b, c, pair positions, pair obs)."""
    scripted, rand = collect(env, rng, num_random, random_len, num_scripted)
    obs = {k: env.place(xy).copy() for k, xy in (states or STATES).items()}
    pairs = pair_states(rng, num_pairs)
    pair_obs = np.array([[render_world(env, xy) for xy in pair] for pair in pairs])
    for ep in scripted + rand:
        ep.obs = select_cameras(ep.obs, cameras)
    obs = {k: torch.from_numpy(select_cameras(o, cameras))[None] for k, o in obs.items()}
    pair_obs = torch.from_numpy(select_cameras(pair_obs, cameras).astype(np.uint8))
    return scripted, rand, obs, pairs, pair_obs


def spearman(x: np.ndarray, y: np.ndarray) -> float:
    """Spearman rank correlation of two 1-D samples (nan if either is constant)."""
    from scipy.stats import spearmanr

    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    if np.ptp(x) == 0 or np.ptp(y) == 0:
        return math.nan
    return float(spearmanr(x, y).statistic)


# ---- models ---------------------------------------------------------------------
def train_model(
    cfg: LatentConfig,
    buf: ReplayBuffer,
    image_size: int,
    seed: int,
    device: str,
    progress: Callable[[int, dict[str, float]], None] | None = None,
    checkpoint: Path | None = None,
    stamp: dict[str, str] | None = None,
    checkpoint_every: int = 100,
) -> tuple[LatentModel, dict[str, float]]:
    """The model trained on ``buf``, and its ``model/*`` metrics. With ``checkpoint``
    (a file), training resumes from it, or returns the model it holds if finished, when
    it was written with the same ``stamp`` (what made the data and the table), model
    config, training code and autocast dtype; otherwise it is refused."""
    torch.manual_seed(seed)
    model = LatentModel(cfg, (buf.obs_shape[0], image_size, image_size), crop_size=image_size)
    autocast = cpu_autocast_dtype() if torch.device(device).type == "cpu" else None
    trainer = ModelTrainer(model, cfg, device, autocast_dtype=autocast, channels_last=True)
    saved = None
    if checkpoint is not None:
        if not stamp:
            raise ValueError("a checkpoint needs the stamp of what made it")
        stamp = {
            **stamp,
            "config": repr(sorted(vars(cfg).items())),
            "code": code_digest(),
            "autocast": str(autocast),
        }
        saved = read_checkpoint(checkpoint, stamp)
    if saved is not None and saved["done"]:
        model.load_state_dict(saved["model"])
        return model.eval(), saved["metrics"]

    def save(state: dict[str, Any]) -> None:
        save_file(checkpoint, {**stamp, "done": False, "fit": state})

    metrics = trainer.fit(
        buf,
        np.random.default_rng(seed),
        progress=progress,
        checkpoint=save if checkpoint else None,
        checkpoint_every=checkpoint_every,
        resume=saved["fit"] if saved else None,
    )
    if checkpoint:
        done = {"done": True, "model": model.state_dict(), "metrics": metrics}
        save_file(checkpoint, {**stamp, **done})
    return model.eval(), metrics


def read_checkpoint(path: Path, stamp: dict[str, str]) -> dict[str, Any] | None:
    """The table's checkpoint at ``path`` (None if there is none), refused unless it was
    written with ``stamp``."""
    if not path.exists():
        return None
    saved = load_file(path)
    if not isinstance(saved, dict) or "done" not in saved:
        raise LatentnnError(f"{path} is not a distance-table checkpoint; remove it")
    for key, value in stamp.items():
        if saved.get(key) != value:
            raise LatentnnError(
                f"checkpoint {path} was made with other {key}; remove it or use another "
                "--checkpoint-dir"
            )
    return saved


def code_digest() -> str:
    """Digest of the sources that define the latent model and its training: a
    checkpoint is not resumed by other code."""
    import latentnn

    root = Path(latentnn.__file__).parent
    h = hashlib.blake2b(digest_size=16)
    for path in sorted([*(root / "latent").glob("*.py"), root / "augment.py"]):
        h.update(path.read_bytes())
    return h.hexdigest()


def data_digest(buf: ReplayBuffer, pair_obs: torch.Tensor) -> str:
    """Digest of the table's data (frames, actions, pairs): a checkpoint is resumed
    only on the data it was trained on."""
    h = hashlib.blake2b(digest_size=16)
    for a in (buf.frames, buf.actions, buf.valid, pair_obs.numpy()):
        h.update(np.ascontiguousarray(a).data)
    return h.hexdigest()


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


def row_distances(x: torch.Tensor) -> np.ndarray:
    """float64 [P]: L2 distance within each pair of x [P, 2, ...]."""
    x = x.double().flatten(2)
    return (x[:, 0] - x[:, 1]).norm(dim=-1).numpy()


@torch.no_grad()
def embed_pairs(model: LatentModel, pair_obs: torch.Tensor, device: str) -> torch.Tensor:
    """Encoder means of uint8 [P, 2, C, H, W] -> float [P, 2, d]."""
    p = pair_obs.shape[0]
    if p == 0:
        return torch.zeros(0, 2, model.latent_dim)
    z = model.embed(pair_obs.flatten(0, 1).to(device)).cpu()
    return z.view(p, 2, -1)


# ---- the table --------------------------------------------------------------------
def distance_table(
    seeds: int = 3,
    image_size: int = 72,
    out_csv: Path | None = None,
    *,
    preset: str = "cpu",
    recipe: str = "release",
    max_updates: int = 5000,
    num_random: int = 20_000,
    random_len: int = 50,
    num_scripted: int = 10,
    num_pairs: int = 300,
    device: str = "cpu",
    cameras: str = "top",
    states: dict[str, tuple[float, float]] | None = None,
    overrides: dict[str, Any] | None = None,
    make_env_fn: Callable[[int, int], Any] = make_pointmaze,
    geodesic_fn: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
    log: Callable[[str], None] | None = print,
    progress: bool = False,
    first_seed: int = 0,
    checkpoint_dir: Path | None = None,
    checkpoint_every: int = 100,
) -> list[dict[str, Any]]:
    """Rows (means over seeds ``first_seed`` .. ``first_seed + seeds - 1``), one per
    metric in ``METRICS``; also written to ``out_csv`` if given. Columns: ``COLUMNS``.

    ``overrides`` are ``latent.*`` config overrides for both models (e.g. widths),
    applied over ``preset`` and ``recipe``. ``cameras``: "top" keeps camera 0 (the
    whole maze, 3 channels, as in the paper's figure); "both" keeps the 6 channels
    the agent sees. ``geodesic_fn(xy1 [N, 2], xy2 [N, 2]) -> [N]`` in world
    coordinates (default: the U-maze's ``GeodesicMap``). ``checkpoint_dir``: module
    docstring.
    """
    if cameras not in ("top", "both"):
        raise LatentnnError(f"cameras must be 'top' or 'both', got {cameras!r}")
    if max_updates < 1:
        raise LatentnnError(f"the update budget must be >= 1, got {max_updates}")
    if min(seeds, num_scripted + num_random) < 1 or min(num_pairs, random_len, first_seed) < 0:
        raise LatentnnError("need seeds >= 1, some transitions, num_pairs >= 0 and first_seed >= 0")
    states = states or STATES
    if geodesic_fn is None:
        from gymnasium_robotics.envs.maze.maps import U_MAZE

        from latentnn.envs.pointmaze import BALL_RADIUS
        from latentnn.experiments.geodesic import GeodesicMap

        geodesic_fn = GeodesicMap(U_MAZE, radius=BALL_RADIUS).distances
    from latentnn.envs.pointmaze import d4rl_to_xy

    world = {k: d4rl_to_xy(v) for k, v in states.items()}
    per_seed: dict[str, list[tuple[float, float]]] = {m: [] for m in METRICS}
    spread: dict[str, list[float]] = {m: [] for m in METRICS}
    rho: dict[str, list[float]] = {m: [] for m in METRICS}
    updates: dict[str, list[float]] = {m: [] for m in METRICS}
    cfg = make_config(
        preset,
        {
            "env.task": "fake",  # only the latent section is used here
            "latent.recipe": recipe,
            "latent.max_updates": max_updates,
            **(overrides or {}),
        },
    ).latent
    # what made the table: the data, and every latent field the preset, recipe and
    # overrides resolved away from LatentConfig's defaults (typed, so "100" == "100.0")
    default = vars(LatentConfig())
    settings = "; ".join(
        [
            f"preset {preset}", f"image {image_size}", f"cameras {cameras}",
            f"random {num_random} x {random_len}", f"scripted {num_scripted}",
            f"pairs {num_pairs}",
            "states " + " ".join(f"{k}={x:g},{y:g}" for k, (x, y) in states.items()),
            *(f"latent.{k}={v!r}" for k, v in sorted(vars(cfg).items()) if v != default[k]),
        ]
    )  # fmt: skip
    if checkpoint_dir is not None and not Path(checkpoint_dir).exists():
        Path(checkpoint_dir).mkdir(parents=True)
        (Path(checkpoint_dir) / MADE_MARK).touch()  # ours: removed with the checkpoints
    for seed in range(first_seed, first_seed + seeds):
        t0 = time.perf_counter()
        # the seed's data, collected once: a resumed run reads it back (minutes saved)
        data_file = Path(checkpoint_dir) / f"seed{seed}_data.pt" if checkpoint_dir else None
        cached = read_checkpoint(data_file, {"settings": settings}) if data_file else None
        if cached is not None:
            scripted, rand, obs, pairs, pair_obs = cached["data"]
            how = f"read back from {data_file}"
        else:
            env = make_env_fn(image_size, seed)
            scripted, rand, obs, pairs, pair_obs = table_episodes(
                env, np.random.default_rng(seed), num_random, random_len, num_scripted,
                cameras, states, num_pairs,
            )  # fmt: skip
            if hasattr(env, "close"):
                env.close()
            if data_file is not None:
                data = (scripted, rand, obs, pairs, pair_obs)
                save_file(data_file, {"settings": settings, "done": True, "data": data})
            how = f"collected in {time.perf_counter() - t0:.0f} s"
        buf = fill_buffer(scripted, rand)
        if log:
            log(
                f"seed {seed}: {len(buf)} transitions ({buf.num_demo_transitions} scripted), "
                f"{num_pairs} pairs, {how}"
            )
        geo_pairs = geodesic_fn(pairs[:, 0], pairs[:, 1]) if num_pairs else np.zeros(0)

        def spear(d: np.ndarray, geo: np.ndarray = geo_pairs) -> float:
            return spearman(d, geo) if len(geo) >= 3 else math.nan

        gt = {k: torch.tensor(xy, dtype=torch.float64) for k, xy in world.items()}
        per_seed["ground_truth"].append(pair_distances(gt))
        rho["ground_truth"].append(spear(np.linalg.norm(pairs[:, 0] - pairs[:, 1], axis=-1)))
        geo = geodesic_fn(np.stack([world["a"], world["a"]]), np.stack([world["b"], world["c"]]))
        per_seed["geodesic"].append((float(geo[0]), float(geo[1])))
        rho["geodesic"].append(1.0 if num_pairs >= 3 else math.nan)
        pix = {k: o.double().flatten() / 255.0 for k, o in obs.items()}
        per_seed["pixel"].append(pair_distances(pix))
        rho["pixel"].append(spear(row_distances(pair_obs.double() / 255.0)))

        vae_cfg = LatentConfig(**{**vars(cfg), "dynamics_weight": 0.0, "next_recon_weight": 0.0})
        # what a checkpoint must have been made with (the data digest reads every frame)
        stamp = {"settings": settings, "data": data_digest(buf, pair_obs)} if data_file else None
        # the ADM first: the model the table is about (each is seeded on its own)
        for name, mcfg in (("adm", cfg), ("vae", vae_cfg)):
            bar = _ProgressBar(f"seed {seed} {name}", mcfg.max_updates) if progress else None
            ckpt = Path(checkpoint_dir) / f"seed{seed}_{name}.pt" if checkpoint_dir else None
            model, metrics = train_model(
                mcfg, buf, image_size, seed, device, bar.update if bar else None,
                ckpt, stamp, checkpoint_every,
            )  # fmt: skip
            if bar:
                bar.close()
            z = {k: model.embed(o.to(device)).cpu()[0] for k, o in obs.items()}
            per_seed[name].append(pair_distances(z))
            spread[name].append(latent_spread(model, buf, device))
            rho[name].append(spear(row_distances(embed_pairs(model, pair_obs, device))))
            updates[name].append(metrics["model/updates"])
            if log:
                log(
                    f"seed {seed} {name}: {int(metrics['model/updates'])} updates "
                    f"({STOP_REASONS[int(metrics['model/stop_reason'])]}, "
                    f"{metrics['model/seconds']:.0f} s), val loss {metrics['model/val_loss']:.1f}, "
                    f"mse {metrics.get('model/mse', math.nan):.2e}, "
                    f"d_ab {per_seed[name][-1][0]:.4g}, d_ac {per_seed[name][-1][1]:.4g}, "
                    f"latent spread {spread[name][-1]:.3g}, spearman {rho[name][-1]:.3f}"
                )
        if log:
            log(f"seed {seed}: done in {time.perf_counter() - t0:.0f} s")

    rows = []
    for m in METRICS:
        d = np.asarray(per_seed[m])
        # a collapsed encoder (all latents equal) gives 0 / 0: reported as nan
        with np.errstate(divide="ignore", invalid="ignore"):
            ratios = d[:, 0] / d[:, 1]
        r = np.asarray(rho[m], dtype=np.float64)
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
                "geodesic_spearman": float(r.mean()),
                "geodesic_spearman_std": float(r.std()),
                "updates": float(np.mean(updates[m])) if updates[m] else math.nan,
                "seeds": " ".join(str(s) for s in range(first_seed, first_seed + seeds)),
                "settings": settings,
            }
        )
    if out_csv is not None:
        write_rows(rows, out_csv)
    if checkpoint_dir is not None:  # the table is written: its checkpoints are spent
        for seed in range(first_seed, first_seed + seeds):
            for name in (*LEARNED, "data"):
                for suffix in (".pt", ".pt.tmp"):
                    (Path(checkpoint_dir) / f"seed{seed}_{name}{suffix}").unlink(missing_ok=True)
        mark = Path(checkpoint_dir) / MADE_MARK
        if mark.exists():  # a folder a table run made, once nothing else is in it
            mark.unlink()
            with contextlib.suppress(OSError):
                Path(checkpoint_dir).rmdir()
    return rows


def write_rows(rows: list[dict[str, Any]], out_csv: Path) -> None:
    out_csv = Path(out_csv)
    out_csv.parent.mkdir(parents=True, exist_ok=True)
    with open(out_csv, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        w.writerows(rows)


def _pooled(parts: list[tuple[int, float, float]]) -> tuple[float, float]:
    """Mean and population std of the union of groups given as (n, mean, std)."""
    n = sum(k for k, _, _ in parts)
    mean = sum(k * m for k, m, _ in parts) / n
    second = sum(k * (sd * sd + m * m) for k, m, sd in parts) / n
    return mean, math.sqrt(max(second - mean * mean, 0.0))


def combine_tables(paths: list[Path]) -> list[dict[str, Any]]:
    """One table from the CSVs of runs on disjoint seeds (e.g. one seed per process):
    the same rows as one run over all their seeds would give. Means and population
    stds are pooled exactly from each file's (seeds, mean, std); the latent spread is
    the smallest over all seeds."""
    tables = []
    for path in paths:
        try:
            with open(path, newline="") as f:
                read = list(csv.DictReader(f))
        except OSError as e:
            raise LatentnnError(f"cannot read {path}: {e.strerror}") from None
        if not read or "seeds" not in read[0] or {r["metric"] for r in read} != set(METRICS):
            raise LatentnnError(
                f"{path} is not a distance-table CSV with a seeds column (written by "
                "latentnn distance-table since the column was added)"
            )
        tables.append({r["metric"]: r for r in read})
    try:
        return _pool(tables)
    except (ValueError, AttributeError, TypeError) as e:
        raise LatentnnError(f"a distance-table CSV has a malformed cell: {e}") from None


def _pool(tables: list[dict[str, dict[str, str]]]) -> list[dict[str, Any]]:
    settings = {t["pixel"].get("settings", "") for t in tables}
    if len(settings) > 1:
        raise LatentnnError(
            "the files were made with different settings: " + " | ".join(sorted(settings))
        )
    (setting,) = settings
    per_file = [[int(s) for s in t["pixel"]["seeds"].split()] for t in tables]
    seeds = sorted(s for file_seeds in per_file for s in file_seeds)
    if len(set(seeds)) != len(seeds):
        raise LatentnnError(f"the files share seeds ({seeds}): combine disjoint seeds")
    counts = [len(file_seeds) for file_seeds in per_file]
    n = len(seeds)
    rows = []
    for m in METRICS:
        per = [(k, {c: float(t[m][c]) for c in NUMERIC}) for k, t in zip(counts, tables)]
        ratio, ratio_std = _pooled([(k, r["ratio"], r["ratio_std"]) for k, r in per])
        rho, rho_std = _pooled(
            [(k, r["geodesic_spearman"], r["geodesic_spearman_std"]) for k, r in per]
        )
        spreads = [r["latent_spread"] for _, r in per if not math.isnan(r["latent_spread"])]
        rows.append(
            {
                "metric": m,
                "d_ab": sum(k * r["d_ab"] for k, r in per) / n,
                "d_ac": sum(k * r["d_ac"] for k, r in per) / n,
                "ratio": ratio,
                "ratio_std": ratio_std,
                "paper_ratio": PAPER_RATIOS[m],
                "latent_spread": min(spreads) if spreads else math.nan,
                "geodesic_spearman": rho,
                "geodesic_spearman_std": rho_std,
                "updates": sum(k * r["updates"] for k, r in per) / n,
                "seeds": " ".join(map(str, seeds)),
                "settings": setting,
            }
        )
    return rows


class _ProgressBar:
    """tqdm bar driven by ``ModelTrainer.fit``'s progress callback."""

    def __init__(self, desc: str, total: int) -> None:
        from tqdm import tqdm

        self._bar = tqdm(total=total, desc=desc, unit="upd", leave=False, mininterval=1.0)

    def update(self, updates: int, metrics: dict[str, float]) -> None:
        if updates % 25 == 0:
            self._bar.n = updates
            self._bar.set_postfix(loss=f"{metrics['loss']:.1f}", mse=f"{metrics['mse']:.2e}")

    def close(self) -> None:
        self._bar.close()


def format_table(rows: list[dict[str, Any]]) -> str:
    lines = [
        "| metric | d(a,b) | d(a,c) | ratio (mean +/- std) | paper ratio | latent spread "
        "| geodesic Spearman | updates |",
        "|---|---|---|---|---|---|---|---|",
    ]
    collapsed = []
    for r in rows:
        sp = r.get("latent_spread", math.nan)
        rho, rho_sd = r.get("geodesic_spearman", math.nan), r.get("geodesic_spearman_std", 0.0)
        upd = r.get("updates", math.nan)
        paper = r["paper_ratio"]
        lines.append(
            f"| {r['metric']} | {r['d_ab']:.4g} | {r['d_ac']:.4g} | "
            f"{r['ratio']:.3f} +/- {r['ratio_std']:.3f} | "
            f"{'-' if math.isnan(paper) else paper} | "
            f"{'-' if math.isnan(sp) else f'{sp:.3g}'} | "
            f"{'-' if math.isnan(rho) else f'{rho:.3f} +/- {rho_sd:.3f}'} | "
            f"{'-' if math.isnan(upd) else f'{upd:.0f}'} |"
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
    p.add_argument("--first-seed", type=int, default=0, help="seeds FIRST.. (one seed per process)")
    # 72 px: pixel L2 of the top view 3.86 / 4.08, closest to the paper's 4.10 / 4.18
    # (64 px: 3.48 / 3.68; 80 px: 4.33 / 4.59)
    p.add_argument("--image-size", type=int, default=72)
    p.add_argument("--out", type=Path, default=None, help=f"CSV to write (default {DEFAULT_OUT})")
    p.add_argument(
        "--combine",
        nargs="+",
        type=Path,
        default=None,
        metavar="CSV",
        help="print (and with --out write) one table from these runs' CSVs on disjoint seeds",
    )
    p.add_argument("--preset", default="cpu")
    p.add_argument("--recipe", default="release", help="latent.recipe of both models")
    p.add_argument("--max-updates", type=int, default=5000)
    p.add_argument("--num-random", type=int, default=20_000, help="random-action transitions")
    p.add_argument("--random-len", type=int, default=50, help="steps per random episode")
    p.add_argument("--num-scripted", type=int, default=10)
    p.add_argument("--num-pairs", type=int, default=300, help="random pairs for the Spearman")
    p.add_argument("--states", default=None, help="'x,y;x,y;x,y': D4RL positions of a, b, c")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--cameras", choices=("top", "both"), default="top")
    p.add_argument(
        "--checkpoint-dir",
        type=Path,
        default=None,
        help="where each model's training is checkpointed, to resume (default OUT.ckpt/)",
    )
    p.add_argument("--checkpoint-every", type=int, default=100, help="updates between saves")
    p.add_argument(
        "--set", action="append", default=[], help="latent.KEY=VALUE override (repeatable)"
    )


def run_from_args(args: argparse.Namespace) -> int:
    if args.combine:
        if args.out is not None and args.out.resolve() in {p.resolve() for p in args.combine}:
            raise LatentnnError(f"--out {args.out} is one of the files to combine")
        rows = combine_tables(args.combine)
        if args.out is not None:
            write_rows(rows, args.out)
        print(format_table(rows))
        return 0
    if args.max_updates < 1:
        raise LatentnnError(f"--max-updates must be >= 1, got {args.max_updates}")
    if args.checkpoint_every < 1:
        raise LatentnnError(f"--checkpoint-every must be >= 1, got {args.checkpoint_every}")
    out = args.out or DEFAULT_OUT
    states = parse_states(args.states) if args.states else None
    torch.set_num_threads(args.threads)
    overrides = {}
    for kv in args.set:
        key, sep, value = kv.partition("=")
        if not sep or not key.startswith("latent."):
            raise LatentnnError(f"--set takes latent.KEY=VALUE, got {kv!r}")
        overrides[key] = value
    rows = distance_table(
        args.seeds,
        args.image_size,
        out,
        preset=args.preset,
        recipe=args.recipe,
        max_updates=args.max_updates,
        num_random=args.num_random,
        random_len=args.random_len,
        num_scripted=args.num_scripted,
        num_pairs=args.num_pairs,
        cameras=args.cameras,
        states=states,
        overrides=overrides,
        progress=True,
        first_seed=args.first_seed,
        checkpoint_dir=args.checkpoint_dir or Path(f"{out}.ckpt"),
        checkpoint_every=args.checkpoint_every,
    )
    print(format_table(rows))
    return 0


def main() -> None:
    p = argparse.ArgumentParser(description="PointMaze distance table (paper Table point_maze)")
    add_arguments(p)
    run_from_args(p.parse_args())


if __name__ == "__main__":
    main()
