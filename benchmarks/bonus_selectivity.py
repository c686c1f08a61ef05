"""Where the exploration bonus fires, against where the ball really is (PointMaze runs).

A ``full`` run's bonus should fire on online states near where the demonstrations
went, and not elsewhere. This reads one run's checkpoint (config, latent model and
replay buffer), computes the bonus decision of every online transition with the
run's own reward code (``ExplorationReward``: o' encoded, nearest demo state,
threshold), and compares it with the ground truth read from the top camera: the
ball's position in o' (the centroid of the green ball pixels, converted to world
units with the camera's mapping) and its shortest free-path (geodesic) distance to
the nearest demonstration state (``GeodesicMap``, multi-source Dijkstra).

It prints, and writes as markdown with ``--out``, the bonus rate per band of that
true distance (in maze cells, one cell = 1 world unit) and how far from the ball's
detected position the demo states' recorded positions are (the detector's error).
A selective bonus is near 1 in the first band and near 0 far from the demos.

``--match paper|release`` judges the other nearest-demo rule (``explore.match``) with the
same model on the same data. ``--refit KEY=VALUE ...`` judges another latent model on the
same online data: one trained afresh, as the run's first phase was (on the demos alone,
the run's config with these changes, e.g. ``latent.mean_image=false latent.fg_weight=0``
for the default model), instead of the checkpoint's.

    MUJOCO_GL=egl .venv/bin/python benchmarks/bonus_selectivity.py \\
        --run sweeps/maze16/full_meanimg_fg100/pointmaze_medium/full/seed1 \\
        --demos demos/pointmaze_medium.hdf5
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree

from latentnn.checkpoint import find_checkpoint, load_state
from latentnn.config import from_dict, set_dotted, validate
from latentnn.envs.pointmaze import BALL_RADIUS, ball_pixel
from latentnn.experiments.geodesic import GeodesicMap
from latentnn.replay import ReplayBuffer
from latentnn.run import build_model_stage, load_run_demos, make_task_env
from latentnn.runtime import make_runtime

#: upper edges of the true-distance bands (maze cells)
BANDS = (0.25, 0.5, 1.0, 2.0, 4.0, np.inf)


def ball_xy(frames: np.ndarray, env) -> np.ndarray:
    """float [N, 2] world position of the ball in uint8 frames [N, 6, H, W] (camera 0 =
    channels 0-2); NaN where it is not found."""
    return env.pixel_to_world(ball_pixel(frames[:, :3]))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", type=Path, required=True, help="a full run folder with a checkpoint")
    p.add_argument("--demos", type=Path, required=True, help="the run's demo file")
    p.add_argument("--out", type=Path, help="write the table as markdown here")
    p.add_argument(
        "--refit",
        nargs="*",
        metavar="KEY=VALUE",
        help="train a new latent model on the demos alone with these config changes",
    )
    p.add_argument(
        "--match",
        choices=("paper", "release"),
        help="judge this nearest-demo rule (explore.match) instead of the run's own",
    )
    args = p.parse_args(argv)
    ckpt = find_checkpoint(args.run)
    if ckpt is None:
        print(f"bonus_selectivity: no checkpoint in {args.run}", file=sys.stderr)
        return 1
    state = load_state(ckpt)
    cfg = from_dict(state["config"])
    if not cfg.env.task.startswith("pointmaze") or cfg.train.method != "full":
        print("bonus_selectivity: needs a `full` run on a PointMaze task", file=sys.stderr)
        return 1
    if args.match:
        set_dotted(cfg, "explore.match", args.match)
        validate(cfg)
    torch.set_num_threads(1)
    env = make_task_env(cfg, 0)
    demos = load_run_demos(cfg, args.demos)
    obs_shape, action_dim = env.observation_space.shape, env.action_space.shape[0]
    buffer = ReplayBuffer(obs_shape, action_dim, cfg.replay.capacity, demos)
    buffer.load(ckpt, state["replay"])
    if args.refit is None:
        stage = build_model_stage(cfg, demos, obs_shape, make_runtime(cfg.train))
        stage.load_state_dict(state["model"])
        judged = "the checkpoint's latent model"
    else:
        for item in args.refit:
            key, _, value = item.partition("=")
            set_dotted(cfg, key, value)
        validate(cfg)
        torch.manual_seed(cfg.train.seed)
        stage = build_model_stage(cfg, demos, obs_shape, make_runtime(cfg.train))
        demo_only = ReplayBuffer(obs_shape, action_dim, cfg.replay.capacity, demos)
        fit = stage.fit(demo_only, np.random.default_rng(cfg.train.seed))
        judged = (
            f"a latent model trained on the demos alone with {' '.join(args.refit) or 'no change'}"
            f" ({int(fit['model/updates'])} updates, {fit['model/seconds']:.0f} s)"
        )

    valid = np.flatnonzero(buffer.valid)
    online = valid[valid >= buffer.num_demo_slots]  # the ring after the demo slots
    got, next_xy = [], []
    for start in range(0, len(online), 512):
        batch = buffer.gather(online[start : start + 512])
        reward, _ = stage.reward(batch)
        got.append((reward != batch.reward.to(reward.device)).cpu().numpy())
        next_xy.append(ball_xy(batch.next_obs.cpu().numpy(), env))
    got, next_xy = np.concatenate(got), np.concatenate(next_xy)

    demo_frames = np.concatenate([ep.obs for ep in demos])
    demo_xy = ball_xy(demo_frames, env)
    recorded = np.concatenate([np.asarray(ep.states)[:, :2] for ep in demos])
    detect_err = np.linalg.norm(demo_xy - recorded, axis=1)
    geo = GeodesicMap(env.maze_map, radius=BALL_RADIUS)
    seen = ~np.isnan(next_xy).any(1)
    dist = np.full(len(got), np.nan)
    dist[seen] = geo.distance_to_set(next_xy[seen], recorded)
    straight = np.full(len(got), np.nan)
    straight[seen] = cKDTree(recorded).query(next_xy[seen])[0]

    step = int(state["counters"]["step"])
    lines = [
        f"`{args.run}` at env step {step}: {len(online)} online transitions; {judged}, "
        f"{stage.trainer.total_updates} updates in all, match `{cfg.explore.match}`, epsilon "
        f"{float(stage.index.epsilon):.3g}; bonus on {got.mean():.3f} of them. Ball found in "
        f"{seen.mean():.3f} of the o' frames; detected vs recorded demo positions: median "
        f"{np.median(detect_err):.3f}, max {detect_err.max():.3f} cells.",
        "",
        "| geodesic distance of o' to the nearest demo state (cells) | transitions | share "
        "| bonus rate | median straight-line distance |",
        "|---|---|---|---|---|",
    ]
    lo = 0.0
    for hi in BANDS:
        rows = seen & (dist >= lo) & (dist < hi)
        rate = f"{got[rows].mean():.3f}" if rows.any() else "-"
        label = f"[{lo:g}, {hi:g})" if np.isfinite(hi) else f">= {lo:g}"
        line = np.median(straight[rows]) if rows.any() else np.nan
        lines.append(f"| {label} | {int(rows.sum())} | {rows.mean():.3f} | {rate} | {line:.2f} |")
        lo = hi
    text = "\n".join(lines)
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
