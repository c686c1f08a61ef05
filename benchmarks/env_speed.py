"""Env steps per second of the robosuite tasks (two cameras), by rendering mode.

For each task, image size and rendering mode, builds the env, resets, takes 5
warm-up steps, then times ``--repeats`` runs of ``--steps`` steps with small
random actions (reset excluded) and reports the median, min and max steps/s.
Writes ``benchmarks/results/env_speed.csv``. Run it alone: other processes on
the same cores distort the numbers.

Modes: ``fast`` = latentnn's default (shadows, reflections, anti-aliasing
off); ``aa`` = fast + 4x multisample anti-aliasing; ``default`` = robosuite's
rendering (shadows, reflections and anti-aliasing on).

    MUJOCO_GL=egl nice python benchmarks/env_speed.py --tasks lift --sizes 64 128
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

from latentnn.envs import make_env
from latentnn.experiments.bench_output import write_dict_rows

MODES = {
    "fast": dict(shadows=False, reflections=False, antialias=False),
    "aa": dict(shadows=False, reflections=False, antialias=True),
    "default": dict(shadows=True, reflections=True, antialias=True),
}
RESULTS = Path(__file__).resolve().parent / "results"


def measure(task: str, size: int, mode: str, steps: int, repeats: int) -> dict[str, object]:
    t0 = time.perf_counter()
    env = make_env(task, image_size=size, seed=0, max_steps=10**6, **MODES[mode])
    build_s = time.perf_counter() - t0
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    env.reset(seed=0)
    reset_s = time.perf_counter() - t0
    for _ in range(5):
        env.step(rng.uniform(-0.3, 0.3, 7))
    rates = []
    for _ in range(repeats):
        env.reset()
        t0 = time.perf_counter()
        for _ in range(steps):
            env.step(rng.uniform(-0.3, 0.3, 7))
        rates.append(steps / (time.perf_counter() - t0))
    env.close()
    return {
        "task": task,
        "image_size": size,
        "mode": mode,
        "steps": steps,
        "repeats": repeats,
        "steps_per_s_median": round(statistics.median(rates), 2),
        "steps_per_s_min": round(min(rates), 2),
        "steps_per_s_max": round(max(rates), 2),
        "ms_per_step_median": round(1000 / statistics.median(rates), 1),
        "build_s": round(build_s, 2),
        "first_reset_s": round(reset_s, 3),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tasks", nargs="+", default=["lift", "door", "stack", "move_can"])
    parser.add_argument("--sizes", nargs="+", type=int, default=[64, 128])
    parser.add_argument("--modes", nargs="+", default=["fast", "default"], choices=list(MODES))
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", type=Path, default=RESULTS / "env_speed.csv")
    args = parser.parse_args()

    rows = []
    for task in args.tasks:
        for size in args.sizes:
            for mode in args.modes:
                row = measure(task, size, mode, args.steps, args.repeats)
                print(", ".join(f"{k}={v}" for k, v in row.items()), flush=True)
                rows.append(row)
    write_dict_rows(args.out, rows)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
