"""Probe a modem run's checkpoint: 10 deterministic evaluation episodes per acting variant,
and the value heads on the run's replay (reward-head AUC on goal rows; Q of the data's,
the prior's and random actions).

    .venv/bin/python benchmarks/modem_checkpoint_probe.py RUN_DIR [prior,plan,mix1,h5,elite1]

Variants: ``prior`` (the policy prior alone), ``plan`` (MPPI as the run acts), ``mix1``
(all samples from the prior), ``h5`` (planning horizon 5 at once), ``elite1`` (one elite),
``temp50`` (MPPI temperature 50). The replay's frames are probed as a still image (each
frame repeated to the frame stack), so the value figures ignore motion.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

import numpy as np
import torch

from latentnn.augment import center_crop
from latentnn.checkpoint import find_checkpoint, load_state
from latentnn.run import load_run_config, make_agent, make_task_env
from latentnn.runtime import make_runtime
from latentnn.train import EVAL_SEED_BASE, evaluate

VARIANTS = {
    "prior": {},
    "plan": {},
    "mix1": {"mixture_coef": 1.0},
    "h5": {"horizon_ramp_steps": 1},
    "elite1": {"num_elites": 1},
    "temp50": {"temperature": 50.0},
}


def main() -> None:
    run = Path(sys.argv[1])
    names = sys.argv[2].split(",") if len(sys.argv) > 2 else list(VARIANTS)
    torch.set_num_threads(1)
    cfg = load_run_config(run)
    ckpt = find_checkpoint(run)
    state = load_state(ckpt)
    env = make_task_env(cfg, cfg.train.seed)
    print("checkpoint step", state["counters"]["step"], "updates", state["agent"]["num_updates"])

    def agent_with(**modem):
        c = dataclasses.replace(cfg, modem=dataclasses.replace(cfg.modem, **modem))
        shape, a_dim = env.observation_space.shape, env.action_space.shape[0]
        agent = make_agent(c, shape, a_dim, make_runtime(c.train))
        agent.load_state_dict(state["agent"])
        return agent

    a = agent_with()
    frames = np.load(ckpt / "replay_frames.npy", mmap_mode="r")
    rewards = np.load(ckpt / "replay_rewards.npy")
    idx = np.flatnonzero(np.load(ckpt / "replay_valid.npy"))[:2000]
    actions = torch.from_numpy(np.load(ckpt / "replay_actions.npy")[idx])
    with torch.no_grad():
        obs = np.concatenate([np.asarray(frames[idx])] * a.frame_stack, axis=1)
        z = a._encode(a.model, center_crop(torch.from_numpy(obs), cfg.env.crop_size))
        _, r_hat = a.model.next(z, actions)
        q_data = torch.min(*a.model.q(z, actions))
        q_pi = torch.min(*a.model.q(z, a.model.policy(z)))
        q_rand = torch.min(*a.model.q(z, torch.rand_like(actions) * 2 - 1))
    goal = torch.from_numpy(rewards[idx] > 0)
    if goal.any():
        auc = (r_hat[goal][:, None] > r_hat[~goal][None, :]).float().mean()
        print(
            f"reward head: goal {r_hat[goal].mean():.3f}, other {r_hat[~goal].mean():.3f}, "
            f"AUC {auc:.2f} ({int(goal.sum())} goal rows)"
        )
    print(
        f"Q: data actions {q_data.mean():.3f}, prior {q_pi.mean():.3f}, random {q_rand.mean():.3f}"
    )
    for name in names:
        agent = agent_with(**VARIANTS[name])
        if name == "prior":
            agent.model.updates.fill_(0)  # acts as the BC prior does (no planning)
        t = time.time()
        m = evaluate(env, agent, 10, EVAL_SEED_BASE + 7_777_777)
        print(
            f"{name}: success {m['eval/success_rate']:.2f}, return {m['eval/return']:.1f} "
            f"({time.time() - t:.0f} s)",
            flush=True,
        )


if __name__ == "__main__":
    main()
