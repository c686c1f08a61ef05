"""Tele-operated demonstrations: drive a task env from a keyboard or a phone, keep successes.

``latentnn teleop --task lift --out demos/lift_teleop.hdf5 --input udp`` steps the
env at a fixed control rate with the latest action of an input
(:mod:`latentnn.demos.teleop_input`), keeps the episodes that reach the task's
success (``info["success"]``: the task's detector) and writes them in the same
robomimic-style HDF5 as ``latentnn collect`` (:func:`latentnn.demos.io.save_demos`).
Episode ``k`` starts from ``reset(seed=seed + k)``. An episode the operator ends,
or one that reaches the env's step limit, is dropped; quitting (or Ctrl-C) keeps
the demos recorded so far and writes them.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from latentnn.config import RobotConfig
from latentnn.demos.collect import rollout
from latentnn.demos.episode import Episode
from latentnn.demos.io import check_writable, save_demos
from latentnn.demos.teleop_input import (
    ActionSource,
    KeyboardConfig,
    KeyboardSource,
    UdpConfig,
    UdpPoseSource,
)
from latentnn.envs.base import ACTION_DIM
from latentnn.errors import LatentnnError

INPUTS = ("keyboard", "udp")


@dataclass
class TeleopConfig:
    """One tele-operation session."""

    task: str = "lift"
    """Task to drive (``latentnn.envs.TASKS``)."""
    out: str = "demos/teleop.hdf5"
    """Demo file to write; an existing one is refused unless ``overwrite``."""
    num_demos: int = 5
    """Successful episodes to record before stopping."""
    input: str = "keyboard"
    """``keyboard`` (this terminal) or ``udp`` (a phone app's pose stream)."""
    rate_hz: float = 10.0
    """Control rate: one env step every 1 / rate_hz s (robosuite tasks run at 10 Hz)."""
    image_size: int = 64
    """Side of each camera image, pixels."""
    seed: int = 0
    """Episode k resets the env with seed + k."""
    max_steps: int | None = None
    """Episode length before an attempt is dropped (default: the task's)."""
    overwrite: bool = False
    """Replace ``out`` if it exists."""
    preview: str | None = None
    """Write the latest two-camera frame to this PNG every step (watch it with an image
    viewer that reloads, e.g. over ssh without X)."""
    keyboard: KeyboardConfig = field(default_factory=KeyboardConfig)
    """Keyboard input settings."""
    udp: UdpConfig = field(default_factory=UdpConfig)
    robot: RobotConfig | None = None
    """Task ``robot``: the server and its settings (the ``--robot.*`` flags, as for train)."""
    """UDP pose-stream input settings."""

    def validate(self) -> TeleopConfig:
        if self.num_demos < 1:
            raise LatentnnError(f"--num-demos must be >= 1, got {self.num_demos}")
        if self.input not in INPUTS:
            raise LatentnnError(f"unknown input {self.input!r}: choose one of {', '.join(INPUTS)}")
        if not 0 < self.rate_hz <= 1000:
            raise LatentnnError(f"--rate must be in (0, 1000] Hz, got {self.rate_hz!r}")
        if self.max_steps is not None and self.max_steps < 1:
            raise LatentnnError(f"--max-steps must be >= 1, got {self.max_steps}")
        self.keyboard.validate()
        self.udp.validate()
        return self


class _Discard(Exception):
    """The operator ended the episode."""


class _Quit(Exception):
    """The operator is done."""


class PacedPolicy:
    """A ``rollout`` policy that returns an input's action once every ``1 / rate_hz`` s.

    Each call waits for the input until the step's deadline; a step that runs late
    moves the schedule on rather than rushing the next ones (``late_steps`` counts them).
    """

    def __init__(
        self,
        source: ActionSource,
        rate_hz: float,
        preview: str | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.source, self.period, self.preview = source, 1.0 / rate_hz, preview
        self._clock = clock
        self._deadline = clock()
        self.late_steps = 0

    def reset(self, info: dict[str, Any]) -> None:
        self._deadline = self._clock() + self.period

    def __call__(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        if self.preview:
            write_preview(self.preview, obs)
        reading = self.source.read(max(self._deadline - self._clock(), 0.0))
        if reading.quit:
            raise _Quit
        if reading.discard:
            raise _Discard
        remaining = self._deadline - self._clock()
        if remaining > 0:  # an input that answered early: keep the rate
            time.sleep(remaining)
        now = self._clock()
        if now > self._deadline + 0.5 * self.period:
            self.late_steps += 1
        self._deadline = max(self._deadline + self.period, now)
        if reading.action is None:
            return np.zeros(ACTION_DIM, np.float32)
        return np.clip(np.asarray(reading.action, np.float32).reshape(ACTION_DIM), -1.0, 1.0)


def write_preview(path: str, obs: np.ndarray) -> None:
    """Both cameras of uint8 ``[6, H, W]`` side by side as a PNG, replaced atomically."""
    import imageio.v3 as iio

    frame = np.concatenate([obs[:3], obs[3:]], axis=2).transpose(1, 2, 0)
    tmp = f"{path}.tmp.png"
    iio.imwrite(tmp, frame)
    os.replace(tmp, path)


def record_demos(
    env: Any,
    source: ActionSource,
    num_demos: int,
    *,
    rate_hz: float = 10.0,
    seed: int = 0,
    preview: str | None = None,
    log: Callable[[str], None] = print,
) -> tuple[list[Episode], dict[str, Any]]:
    """Tele-operate ``env`` until ``num_demos`` episodes succeed or the operator quits.

    Returns ``(episodes, stats)``: the successful episodes and ``attempts``,
    ``successes``, ``discarded`` (ended by the operator), ``timed_out`` (reached the
    step limit), ``quit``, ``lengths``, ``total_steps``, ``late_steps``.
    """
    policy = PacedPolicy(source, rate_hz, preview)
    episodes: list[Episode] = []
    stats = {"attempts": 0, "discarded": 0, "timed_out": 0, "quit": False}
    name = getattr(env, "task", "env")
    while len(episodes) < num_demos:
        attempt = stats["attempts"]
        log(f"teleop {name}: episode {attempt} (seed {seed + attempt}) starts")
        try:
            ep = rollout(env, policy, seed + attempt)
        except _Discard:
            stats["attempts"] += 1
            stats["discarded"] += 1
            log(f"teleop {name}: episode {attempt} ended by the operator, dropped")
            continue
        except (_Quit, KeyboardInterrupt):
            stats["quit"] = True
            log(f"teleop {name}: quit; episode {attempt} in progress dropped")
            break
        stats["attempts"] += 1
        if ep.success:
            episodes.append(ep)
            log(
                f"teleop {name}: episode {attempt} succeeded in {ep.length} steps, kept "
                f"({len(episodes)}/{num_demos})"
            )
        else:
            stats["timed_out"] += 1
            log(f"teleop {name}: episode {attempt} hit the {ep.length}-step limit, dropped")
    lengths = [ep.length for ep in episodes]
    stats.update(
        successes=len(episodes),
        lengths=lengths,
        total_steps=int(sum(lengths)),
        late_steps=policy.late_steps,
    )
    return episodes, stats


def make_source(cfg: TeleopConfig, log: Callable[[str], None] = print) -> ActionSource:
    if cfg.input == "udp":
        source = UdpPoseSource(cfg.udp)
        host, port = source.address
        log(f"teleop: listening for poses on udp {host}:{port} (hold the clutch to move)")
        return source
    if not os.isatty(0):
        raise LatentnnError("--input keyboard needs a terminal on stdin: run it in one")
    return KeyboardSource(cfg.keyboard, log=log)


def teleop(
    cfg: TeleopConfig,
    *,
    env: Any = None,
    source: ActionSource | None = None,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Record ``cfg.num_demos`` tele-operated demos to ``cfg.out``; returns the stats
    of :func:`record_demos` plus ``out`` and ``malformed_inputs`` (UDP datagrams).
    ``env`` / ``source`` default to the ones ``cfg`` names (tests pass their own);
    both are closed at the end."""
    cfg.validate()
    check_writable(cfg.out, cfg.overwrite)  # before any work: a refusal costs nothing
    env_kwargs = {} if cfg.max_steps is None else {"max_steps": cfg.max_steps}
    try:
        if env is None:
            from latentnn.envs import make_env

            # the robot task's connection settings are not part of the demo file
            robot = {"robot": cfg.robot} if cfg.task == "robot" and cfg.robot else {}
            env = make_env(
                cfg.task, image_size=cfg.image_size, seed=cfg.seed, **env_kwargs, **robot
            )
        if env.task != cfg.task or env.image_size != cfg.image_size:
            raise LatentnnError(
                f"teleop env is {env.task} at {env.image_size} px, config says "
                f"{cfg.task} at {cfg.image_size} px"
            )
        if source is None:
            source = make_source(cfg, log)
        episodes, stats = record_demos(
            env,
            source,
            cfg.num_demos,
            rate_hz=cfg.rate_hz,
            seed=cfg.seed,
            preview=cfg.preview,
            log=log,
        )
        camera_names = tuple(env.camera_names)
        stats["malformed_inputs"] = int(getattr(source, "num_malformed", 0))
    finally:
        # the terminal mode and the socket go back on every exit path
        if source is not None:
            source.close()
        if env is not None:
            env.close()
    if not episodes:
        raise LatentnnError(
            f"no successful episode in {stats['attempts']} attempts: nothing written to {cfg.out}"
        )
    save_demos(
        cfg.out,
        episodes,
        task=cfg.task,
        image_size=cfg.image_size,
        camera_names=camera_names,
        env_kwargs=env_kwargs,
    )
    stats["out"] = cfg.out
    return stats


def add_arguments(p: argparse.ArgumentParser) -> None:
    d = TeleopConfig()
    p.add_argument("--task", required=True)
    p.add_argument("--out", required=True, help="demo HDF5 file to write")
    p.add_argument("--num-demos", type=int, default=d.num_demos, help="successes to record")
    p.add_argument("--input", choices=INPUTS, default=d.input)
    p.add_argument("--rate", type=float, default=d.rate_hz, help="control rate, Hz (default 10)")
    p.add_argument("--image-size", type=int, default=d.image_size)
    p.add_argument("--seed", type=int, default=d.seed, help="episode k resets with seed + k")
    p.add_argument("--max-steps", type=int, help="episode length (default: the task's)")
    p.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
    p.add_argument("--preview", help="write the latest camera frames to this PNG each step")
    p.add_argument("--key-step", type=float, default=d.keyboard.key_step, help="per key press")
    p.add_argument("--udp-host", default=d.udp.host, help="bind address (default 127.0.0.1)")
    p.add_argument("--udp-port", type=int, default=d.udp.port)
    p.add_argument(
        "--metres-per-unit", type=float, default=d.udp.metres_per_unit, help="phone m per unit"
    )
    p.add_argument(
        "--radians-per-unit", type=float, default=d.udp.radians_per_unit, help="rad per unit"
    )
    p.add_argument(
        "--stale-after", type=float, default=d.udp.stale_after_s, help="s without a datagram"
    )
    for f in dataclasses.fields(RobotConfig):
        default = getattr(RobotConfig(), f.name)
        p.add_argument(
            f"--robot.{f.name.replace('_', '-')}",
            dest=f"robot_{f.name}",
            type=type(default),
            default=default,
            help="task robot: see `latentnn train --help`",
        )


def run_from_args(args: argparse.Namespace) -> int:
    cfg = TeleopConfig(
        task=args.task,
        out=args.out,
        num_demos=args.num_demos,
        input=args.input,
        rate_hz=args.rate,
        image_size=args.image_size,
        seed=args.seed,
        max_steps=args.max_steps,
        overwrite=args.overwrite,
        preview=args.preview,
        keyboard=KeyboardConfig(key_step=args.key_step),
        udp=UdpConfig(
            host=args.udp_host,
            port=args.udp_port,
            metres_per_unit=args.metres_per_unit,
            radians_per_unit=args.radians_per_unit,
            stale_after_s=args.stale_after,
        ),
        robot=RobotConfig(
            **{f.name: getattr(args, f"robot_{f.name}") for f in dataclasses.fields(RobotConfig)}
        ),
    )
    stats = teleop(cfg)
    note = "" if stats["successes"] == cfg.num_demos else f" of {cfg.num_demos} asked (quit)"
    if stats["malformed_inputs"]:
        note += f"; {stats['malformed_inputs']} malformed datagrams ignored"
    print(
        f"teleop {cfg.task}: {stats['successes']}/{stats['attempts']} episodes kept{note}, "
        f"lengths {stats['lengths']}, total {stats['total_steps']} steps -> {cfg.out}"
    )
    return 0
