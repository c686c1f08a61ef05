"""Collect successful scripted demonstrations (DESIGN.md "Demonstrations")."""

from __future__ import annotations

from typing import Any

import numpy as np

from latentnn.demos.episode import Episode
from latentnn.demos.scripted import make_scripted_policy
from latentnn.envs import make_env
from latentnn.errors import LatentnnError


def rollout(
    env: Any,
    policy: Any,
    seed: int,
    options: dict[str, Any] | None = None,
    max_steps: int | None = None,
) -> Episode:
    """Run ``policy(obs, info)`` in ``env`` from ``reset(seed=seed, options=options)``
    until the episode ends or ``max_steps`` steps pass. ``policy.reset(info)`` is
    called first when the policy has one."""
    obs, info = env.reset(seed=seed, options=options)
    if hasattr(policy, "reset"):
        policy.reset(info)
    frames, states = [obs], [info["state"]]
    actions, rewards, terminated = [], [], []
    while max_steps is None or len(actions) < max_steps:
        action = np.asarray(policy(obs, info), dtype=np.float32)
        obs, reward, term, trunc, info = env.step(action)
        frames.append(obs)
        states.append(info["state"])
        actions.append(action)
        rewards.append(reward)
        terminated.append(term)
        if term or trunc:
            break
    return Episode(
        obs=np.stack(frames).astype(np.uint8),
        actions=np.stack(actions).astype(np.float32),
        rewards=np.asarray(rewards, dtype=np.float32),
        terminated=np.asarray(terminated, dtype=bool),
        states=np.stack(states).astype(np.float64),
        seed=None if seed is None else int(seed),
    )


def collect_demos(
    task: str,
    num_demos: int,
    *,
    image_size: int = 64,
    seed: int = 0,
    max_attempts: int | None = None,
    env_kwargs: dict | None = None,
    progress: bool = False,
) -> tuple[list[Episode], dict[str, Any]]:
    """Roll out ``task``'s scripted policy until ``num_demos`` episodes succeed.

    Attempt ``k`` resets the env with seed ``seed + k`` and draws its action
    noise from a generator seeded by ``(seed + k, 1)``, so each episode is
    reproducible on its own. Failed attempts are dropped.
    Returns ``(episodes, stats)`` with stats ``attempts``, ``successes``,
    ``success_rate``, ``lengths`` (of the kept episodes), ``total_steps`` and
    ``camera_names`` (for ``save_demos``). ``progress``: a bar of kept demos (stderr).
    """
    from tqdm import tqdm

    if num_demos < 1:
        raise LatentnnError(f"num_demos must be >= 1, got {num_demos}")
    if max_attempts is None:
        max_attempts = 3 * num_demos + 10
    env = make_env(task, image_size=image_size, seed=seed, **(env_kwargs or {}))
    episodes: list[Episode] = []
    attempts = 0
    bar = tqdm(total=num_demos, desc=f"scripted {task} demos", unit="demo", disable=not progress)
    try:
        while len(episodes) < num_demos:
            if attempts >= max_attempts:
                raise LatentnnError(
                    f"scripted {task} policy succeeded in {len(episodes)} of {attempts} "
                    f"attempts, short of {num_demos} demos: raise max_attempts "
                    "(--max-attempts) or check the task's scripted policy"
                )
            rng = np.random.default_rng([seed + attempts, 1])
            policy = make_scripted_policy(task, env, rng)
            ep = rollout(env, policy, seed + attempts)
            attempts += 1
            if ep.success:
                episodes.append(ep)
                bar.update(1)
            bar.set_postfix(attempts=attempts, refresh=False)
        camera_names = tuple(env.camera_names)
    finally:
        bar.close()
        env.close()
    lengths = [ep.length for ep in episodes]
    stats = {
        "attempts": attempts,
        "successes": len(episodes),
        "success_rate": len(episodes) / attempts,
        "lengths": lengths,
        "total_steps": int(sum(lengths)),
        "camera_names": camera_names,
    }
    return episodes, stats
