"""Success rate and length of the scripted demonstrators.

Runs each task's scripted policy (latentnn.demos.scripted_robosuite, or
latentnn.demos.scripted_pointmaze for the PointMaze tasks) for ``--episodes``
seeds (env seed = episode index, policy noise seed = 1000 + episode index) at
the tasks' episode limits, with rendering on (the env renders every step; a
small ``--image-size`` keeps that cheap), and writes ``--out`` (default
``benchmarks/results/scripted_success.csv``). The default tasks are the four
robosuite ones; the PointMaze tasks are opt-in:

    MUJOCO_GL=egl python benchmarks/scripted_success.py --episodes 50 --image-size 32
    MUJOCO_GL=egl python benchmarks/scripted_success.py --tasks pointmaze_medium \
        pointmaze_large --out benchmarks/results/scripted_success_mazes.csv
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from latentnn.demos.scripted import make_scripted_policy
from latentnn.envs import make_env
from latentnn.experiments.bench_output import write_dict_rows

TASKS = ("lift", "door", "stack", "move_can")
MAZE_TASKS = ("pointmaze", "pointmaze_medium", "pointmaze_large")
#: demos per task in the paper (DESIGN.md), used for the total-steps column; the
#: PointMaze tasks are ours (latentnn.experiments.sweep_demos uses 10 for pointmaze)
NUM_DEMOS = {
    "lift": 5,
    "door": 10,
    "stack": 10,
    "move_can": 20,
    "pointmaze": 10,
    "pointmaze_medium": 10,
    "pointmaze_large": 10,
}
RESULTS = Path(__file__).resolve().parent / "results"


def run_task(task: str, episodes: int, image_size: int, first_seed: int = 0) -> dict[str, float]:
    env = make_env(task, image_size=image_size, seed=first_seed)
    lengths, successes = [], []
    start = time.perf_counter()
    for seed in range(first_seed, first_seed + episodes):
        obs, info = env.reset(seed=seed)
        policy = make_scripted_policy(task, env, np.random.default_rng(1000 + seed))
        policy.reset(info)
        terminated = truncated = False
        steps = 0
        while not (terminated or truncated):
            obs, _, terminated, truncated, info = env.step(policy(obs, info))
            steps += 1
        lengths.append(steps)
        successes.append(bool(terminated))
    env.close()
    ok = [n for n, s in zip(lengths, successes) if s]
    mean_ok = float(np.mean(ok)) if ok else float("nan")
    return {
        "task": task,
        "episodes": episodes,
        "successes": int(sum(successes)),
        "success_rate": round(float(np.mean(successes)), 3),
        "mean_length": round(float(np.mean(lengths)), 2),
        "mean_success_length": round(mean_ok, 2),
        "median_length": float(np.median(lengths)),
        "min_length": int(min(lengths)),
        "max_length": int(max(lengths)),
        "max_steps": env.max_steps,
        # expected demo-set size at the paper's demo count, from successful episodes
        "num_demos": NUM_DEMOS[task],
        "demo_steps_estimate": round(NUM_DEMOS[task] * mean_ok),
        "seconds": round(time.perf_counter() - start, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=TASKS + MAZE_TASKS)
    parser.add_argument("--episodes", type=int, default=50, help="seeds per task")
    parser.add_argument("--image-size", type=int, default=32, help="camera side, pixels")
    parser.add_argument("--out", type=Path, default=RESULTS / "scripted_success.csv")
    args = parser.parse_args()

    rows = []
    for task in args.tasks:
        row = run_task(task, args.episodes, args.image_size)
        print(", ".join(f"{k}={v}" for k, v in row.items()), flush=True)
        rows.append(row)
    write_dict_rows(args.out, rows)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
