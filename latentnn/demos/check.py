"""Replay a demo file through the env's own observation and action path.

When no method learns a task, the first suspects are the demonstrations: do the stored
actions, fed back through ``PixelTaskEnv.step`` (the path the agent's actions take,
clipping included), reach the goal again, with the rewards and termination the file
records, and do the rendered observations match the stored frames the agent learns from?
``check_demos`` rebuilds the env from the file's own arguments, starts every demo from
its recorded first simulator state (``reset(options={"state": ...})``) and steps it with
the recorded actions, comparing step by step. ``latentnn check-demos FILE`` prints the
table and fails (exit 1) when a demo does not reproduce: when the goal is not reached on
the recorded step, or a reward differs.

A state vector does not hold everything a reset draws (robosuite's Door places its frame
in the model), so each demo first resets with the seed it was recorded from
(``Episode.seed``, stored by ``latentnn collect`` and ``teleop``). The frame and state
errors are reported, not judged: 0 when the replay is exact.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from latentnn.demos.collect import rollout
from latentnn.demos.episode import Episode
from latentnn.demos.io import load_demos
from latentnn.envs import make_env, task_class
from latentnn.envs.base import PixelTaskEnv
from latentnn.errors import LatentnnError


@dataclass(frozen=True)
class DemoReplay:
    """How one demo replayed. Steps count from 1 (the step whose action reached o_t)."""

    demo: int
    seeded: bool  # the file holds the demo's reset seed (what a state does not hold)
    steps: int  # recorded actions
    recorded_success: int | None  # step the file marks as reaching the goal
    replayed_success: int | None  # first step of the replay with info["success"]
    reward_mismatches: int  # steps whose replayed reward differs from the file's
    pixel_error: float  # mean |replayed obs - stored obs| over frames o_1..o_T, 0-255
    state_error: float  # largest |replayed state - stored state| over o_1..o_T

    @property
    def ok(self) -> bool:
        """The goal is reached on the same step, with the same rewards."""
        return (
            self.replayed_success is not None
            and self.replayed_success == self.recorded_success
            and self.reward_mismatches == 0
        )


def replay_demo(env: PixelTaskEnv, episode: Episode, index: int = 0) -> DemoReplay:
    """Replay ``episode`` in ``env`` from its first recorded state, after a reset with
    its recorded seed (``index`` when the file has none); stops where the env ends the
    episode (terminated or truncated) or the actions run out."""
    seed = index if episode.seed is None else episode.seed
    actions = iter(episode.actions)
    replay = rollout(
        env,
        lambda obs, info: next(actions),
        seed,
        options={"state": episode.states[0]},
        max_steps=episode.length,
    )
    n = replay.length  # >= 1; fewer than recorded if the env ended the episode sooner
    reached = np.flatnonzero(replay.terminated)
    marked = np.flatnonzero(episode.terminated)
    rewards_differ = int((~np.isclose(replay.rewards, episode.rewards[:n])).sum())
    frames = np.abs(replay.obs[1:].astype(np.int16) - episode.obs[1 : n + 1])
    return DemoReplay(
        demo=index,
        seeded=episode.seed is not None,
        steps=episode.length,
        recorded_success=int(marked[0]) + 1 if marked.size else None,
        replayed_success=int(reached[0]) + 1 if reached.size else None,
        reward_mismatches=rewards_differ + episode.length - n,  # steps never replayed count
        pixel_error=float(frames.mean()),
        state_error=float(np.abs(replay.states[1:] - episode.states[1 : n + 1]).max()),
    )


def check_demos(path: str | os.PathLike, max_demos: int | None = None) -> list[DemoReplay]:
    """Replay the first ``max_demos`` (default all) demos of a latentnn demo file."""
    if max_demos is not None and max_demos < 1:
        raise LatentnnError(f"--max-demos must be >= 1, got {max_demos}")
    episodes, meta = load_demos(path)
    if meta["source"] != "latentnn":
        raise LatentnnError(
            f"{path} was not written by latentnn: its env cannot be rebuilt for a replay"
        )
    task_class(meta["task"]).check_restores_state()  # before an env is built
    env = make_env(meta["task"], image_size=meta["image_size"], **meta["env_kwargs"])
    try:
        return [replay_demo(env, ep, i) for i, ep in enumerate(episodes[:max_demos])]
    finally:
        env.close()


def format_replays(results: list[DemoReplay]) -> str:
    """A fixed-width table, one row per demo, and a last line with the verdict."""

    def step(s: int | None) -> str:
        return "-" if s is None else str(s)

    lines = ["demo  steps  success (file / replay)  reward mismatches  pixel err  state err"]
    for r in results:
        lines.append(
            f"{r.demo:>4}  {r.steps:>5}  {step(r.recorded_success):>11} / "
            f"{step(r.replayed_success):<9}  {r.reward_mismatches:>17}  "
            f"{r.pixel_error:>9.2f}  {r.state_error:>9.2e}" + ("" if r.ok else "  NOT REPRODUCED")
        )
    bad = sum(not r.ok for r in results)
    unseeded = sum(not r.seeded for r in results)
    if unseeded:
        lines.append(
            f"{unseeded} demos have no reset seed in the file (written before latentnn stored "
            "it): they replay after a reset with their index as seed, so what a reset draws "
            "that the state does not hold (Door's frame pose) may differ"
        )
    lines.append(
        f"{len(results) - bad} of {len(results)} demos reproduce: the goal on the recorded step "
        "with the recorded rewards"
        + ("" if not bad else f"; {bad} do not (pixel err is on a 0-255 scale)")
    )
    return "\n".join(lines)
