"""Threads or processes for the asynchronous loop? Env steps/s and SAC updates/s on
this machine when acting and learning run (a) alternately in one thread (the sync
loop), (b) in two threads of one process, (c) in two processes.

    MUJOCO_GL=egl .venv/bin/python benchmarks/async_probe.py --task lift --seconds 40

Acting is ``env.step(agent.act(obs))`` with a copy of the policy (cpu preset);
learning is ``agent.update`` on random batches of the preset's size. Each worker
uses one torch thread. Prints one markdown table.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import threading
import time

import numpy as np
import torch

from latentnn.config import make_config
from latentnn.replay import ReplayBuffer
from latentnn.run import make_agent, make_task_env
from latentnn.runtime import make_runtime


def build(task: str):
    cfg = make_config(preset="cpu", overrides={"env.task": task, "train.num_threads": 1})
    runtime = make_runtime(cfg.train)
    env = make_task_env(cfg, 0)
    shape, adim = env.observation_space.shape, env.action_space.shape[0]
    return cfg, runtime, env, shape, adim


def filled_buffer(shape, adim, n: int = 2000) -> ReplayBuffer:
    rng = np.random.default_rng(0)
    buf = ReplayBuffer(shape, adim, n + 10)
    buf.start_episode(rng.integers(0, 255, shape, dtype=np.uint8))
    for _ in range(n):
        buf.add(rng.uniform(-1, 1, adim), -1.0, rng.integers(0, 255, shape, dtype=np.uint8), False)
    return buf


def act_loop(env, agent, stop_at: float) -> float:
    """Env steps/s until ``stop_at``."""
    obs, _ = env.reset(seed=0)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() < stop_at:
        obs, _, term, trunc, _ = env.step(agent.act(obs))
        n += 1
        if term or trunc:
            obs, _ = env.reset(seed=n)
    return n / (time.perf_counter() - t0)


def learn_loop(agent, buf, batch_size: int, stop_at: float) -> int:
    rng, n = np.random.default_rng(1), 0
    while time.perf_counter() < stop_at:
        agent.update(buf.sample(batch_size, 0.0, rng), n)
        n += 1
    return n


def sync(task: str, seconds: float) -> tuple[float, float]:
    cfg, runtime, env, shape, adim = build(task)
    agent = make_agent(cfg, shape, adim, runtime)
    buf = filled_buffer(shape, adim)
    rng = np.random.default_rng(1)
    obs, _ = env.reset(seed=0)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        obs, _, term, trunc, _ = env.step(agent.act(obs))
        agent.update(buf.sample(cfg.replay.batch_size, 0.0, rng), n)
        n += 1
        if term or trunc:
            obs, _ = env.reset(seed=n)
    dt = time.perf_counter() - t0
    return n / dt, n / dt


def threads(task: str, seconds: float) -> tuple[float, float]:
    cfg, runtime, env, shape, adim = build(task)
    learner = make_agent(cfg, shape, adim, runtime)
    actor = make_agent(cfg, shape, adim, runtime)
    buf = filled_buffer(shape, adim)
    out: dict[str, float] = {}
    stop_at = time.perf_counter() + seconds
    t = threading.Thread(target=lambda: out.__setitem__("act", act_loop(env, actor, stop_at)))
    t.start()
    out["learn"] = learn_loop(learner, buf, cfg.replay.batch_size, stop_at)
    t.join()
    return out["act"], out["learn"] / seconds


def _actor_proc(task: str, stop_at: float, q) -> None:
    torch.set_num_threads(1)
    cfg, runtime, env, shape, adim = build(task)
    q.put(act_loop(env, make_agent(cfg, shape, adim, runtime), stop_at))


def processes(task: str, seconds: float) -> tuple[float, float]:
    cfg, runtime, env, shape, adim = build(task)
    learner = make_agent(cfg, shape, adim, runtime)
    buf = filled_buffer(shape, adim)
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    stop_at = time.perf_counter() + seconds + 15  # the child needs a few s to start
    p = ctx.Process(target=_actor_proc, args=(task, stop_at, q))
    p.start()
    time.sleep(15)
    n_learn = learn_loop(learner, buf, cfg.replay.batch_size, stop_at)
    act_rate = q.get(timeout=120)
    p.join(timeout=30)
    return act_rate, n_learn / seconds


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--task", default="lift")
    ap.add_argument("--seconds", type=float, default=40)
    args = ap.parse_args()
    torch.set_num_threads(1)
    print(f"| {args.task}, cpu preset, {args.seconds:.0f} s each | env steps/s | updates/s |")
    print("|---|---|---|")
    for name, fn in (
        ("sync (alternate)", sync),
        ("2 threads", threads),
        ("2 processes", processes),
    ):
        steps, updates = fn(args.task, args.seconds)
        print(f"| {name} | {steps:.1f} | {updates:.1f} |", flush=True)


if __name__ == "__main__":
    main()
