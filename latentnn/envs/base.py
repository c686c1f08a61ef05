"""The observation/reward contract every latentnn task follows.

Subclasses provide the simulator; this class owns the sparse reward, the
termination/truncation semantics and the uint8 ``[6, H, W]`` observation.
"""

from __future__ import annotations

import time
from typing import Any

import gymnasium as gym
import numpy as np

from latentnn.errors import LatentnnError

MIN_IMAGE_SIZE = 32
MAX_IMAGE_SIZE = 256
ACTION_DIM = 7


def enlarge(frames: list[np.ndarray], size: int) -> list[np.ndarray]:
    """Each uint8 [H, W, 3] frame repeated to about ``size`` pixels (an integer factor)."""
    out = []
    for f in frames:
        k = max(1, round(size / f.shape[0]))
        out.append(np.repeat(np.repeat(f, k, axis=0), k, axis=1))
    return out


def check_image_size(image_size: int) -> int:
    """Return ``image_size`` if supported, else raise one clear error."""
    if (
        not isinstance(image_size, (int, np.integer))
        or not MIN_IMAGE_SIZE <= image_size <= MAX_IMAGE_SIZE
        or image_size % 8
    ):
        raise LatentnnError(
            f"unsupported image size {image_size!r}: use a multiple of 8 between "
            f"{MIN_IMAGE_SIZE} and {MAX_IMAGE_SIZE} (64 for the cpu preset, 128 for paper)"
        )
    return int(image_size)


class PixelTaskEnv(gym.Env):
    """Sparse-reward, two-camera pixel task (DESIGN.md "The method, precisely").

    Observation: uint8 ``[6, H, W]``, camera 0 in channels 0-2, camera 1 in 3-5,
    images upright. Action: float32 ``[7]`` in [-1, 1] (clipped).
    Reward: ``r_done`` and ``terminated=True`` on the step that reaches the goal,
    ``r_live`` on every other step; ``truncated=True`` after ``max_steps`` steps.
    With ``fixed_length`` (see the attribute) success does not terminate.
    ``info`` always holds ``success`` (bool, this step), ``episode_success`` (any step
    of the episode so far), ``state`` (float64 flat simulator
    state) and ``gt`` (dict of ground-truth arrays, for scripted policies only).
    ``reset(options={"state": s})`` starts the episode from a recorded ``info["state"]``
    (a demo file's ``states`` row) in tasks with ``restores_state``.
    """

    metadata = {"render_modes": ["rgb_array"]}
    #: names of the two cameras, in channel order; subclasses override
    camera_names: tuple[str, str] = ("camera0", "camera1")
    #: task name used by ``make_env``; subclasses override
    task: str = "base"
    #: how many of the ACTION_DIM action dims (the first ones) move anything; the rest
    #: are ignored by the task (a planner need not search them: ``modem.plan_used_actions``)
    used_action_dims: int = ACTION_DIM
    #: fixed-length episodes (``env.fixed_length``): success does not terminate; the
    #: episode runs ``max_steps`` steps, gets ``r_done`` on every step in the goal, and
    #: ``info["episode_success"]`` says whether any step was
    fixed_length: bool = False
    #: every step takes at least this long, the rest slept (``env.min_step_s``): a real
    #: robot's step time (the paper's ~0.5 s) rehearsed in simulation
    min_step_s: float = 0.0
    #: ``reset(options={"state": ...})`` puts the simulator in a recorded state
    #: (``latentnn check-demos`` replays demo files from their first state)
    restores_state: bool = False

    def __init__(
        self,
        image_size: int,
        max_steps: int,
        r_done: float = 100.0,
        r_live: float = -1.0,
        seed: int | None = None,
    ) -> None:
        super().__init__()
        self.image_size = check_image_size(image_size)
        if max_steps < 1:
            raise LatentnnError(f"max_steps must be >= 1, got {max_steps}")
        self.max_steps = int(max_steps)
        self.r_done = float(r_done)
        self.r_live = float(r_live)
        self.render_mode = "rgb_array"
        self.observation_space = gym.spaces.Box(
            0, 255, (6, self.image_size, self.image_size), dtype=np.uint8
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, (ACTION_DIM,), dtype=np.float32)
        self._rng = np.random.default_rng(seed)
        self._t = 0
        self._episode_success = False
        self._last_frames: list[np.ndarray] | None = None

    # ---- subclass hooks -------------------------------------------------
    def _reset_sim(self, rng: np.random.Generator, options: dict[str, Any]) -> None:
        raise NotImplementedError

    def _apply_action(self, action: np.ndarray) -> None:
        raise NotImplementedError

    def _render_cameras(self) -> list[np.ndarray]:
        """Two upright uint8 ``[H, W, 3]`` images, in ``camera_names`` order."""
        raise NotImplementedError

    def _is_success(self) -> bool:
        raise NotImplementedError

    def _ground_truth(self) -> dict[str, np.ndarray]:
        raise NotImplementedError

    def _sim_state(self) -> np.ndarray:
        """Flat simulator state (stored as ``states`` in demo files)."""
        return np.concatenate([np.ravel(v) for v in self._ground_truth().values()]).astype(
            np.float64
        )

    # ---- gymnasium API --------------------------------------------------
    @property
    def elapsed_steps(self) -> int:
        return self._t

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        self._begin_episode(seed, options)
        self._reset_sim(self._rng, options or {})
        success = bool(self._is_success())
        self._episode_success = success
        return self._observe(), self._info(success)

    def step(self, action):
        t0 = time.perf_counter()
        action = np.clip(np.asarray(action, dtype=np.float32).reshape(ACTION_DIM), -1.0, 1.0)
        self._apply_action(action)
        self._t += 1
        success = bool(self._is_success())
        reward, terminated, truncated = self._outcome(success)
        obs = self._observe()
        if self.min_step_s > 0:  # the arm "moves" for the rest of the step
            time.sleep(max(0.0, self.min_step_s - (time.perf_counter() - t0)))
        return obs, reward, terminated, truncated, self._info(success)

    # ---- the episode contract, shared with envs that override reset/step ------------------
    def _begin_episode(self, seed: int | None, options: dict[str, Any] | None = None) -> None:
        if options and "state" in options:
            self._check_state(options["state"])
        gym.Env.reset(self, seed=seed)
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._t = 0

    def _outcome(self, success: bool, cut: bool = False) -> tuple[float, bool, bool]:
        """(reward, terminated, truncated) of the step just taken (``_t`` counts it);
        ``cut``: the episode cannot go on (e.g. a robot fault), so it is truncated."""
        reward = self.r_done if success else self.r_live
        terminated = success and not self.fixed_length
        truncated = (not terminated) and (cut or self._t >= self.max_steps)
        self._episode_success = self._episode_success or success
        return reward, terminated, truncated

    def render(self, size: int | None = None) -> np.ndarray:
        """Both cameras side by side, uint8 ``[S, 2S, 3]`` (for videos). ``size``: render
        them at S = ``size`` pixels instead of the observation's size (what the agent sees
        is unchanged)."""
        if size and size != self.image_size:
            frames = self._render_cameras_at(size)
        else:
            frames = self._last_frames if self._last_frames is not None else self._render_cameras()
        return np.concatenate(frames, axis=1)

    def _render_cameras_at(self, size: int) -> list[np.ndarray]:
        """The two cameras at ``size`` pixels. Tasks that can render again override it;
        by default the observation's frames, enlarged (nearest neighbour)."""
        frames = self._last_frames if self._last_frames is not None else self._render_cameras()
        return enlarge(frames, size)

    # ---- helpers ----------------------------------------------------------
    @classmethod
    def check_restores_state(cls) -> None:
        """Refuse, in one line, a task that cannot start from a recorded state (callable
        on the class, before an env, or a robot connection, is built)."""
        if not cls.restores_state:
            raise LatentnnError(f"task {cls.task} cannot start from a recorded state")

    def _check_state(self, state) -> None:
        """Refuse a recorded state this task cannot start from, in one line."""
        self.check_restores_state()
        size = self._sim_state().size
        if np.asarray(state).shape != (size,):
            raise LatentnnError(
                f"a {self.task} state has {size} values, got shape {list(np.shape(state))}: "
                "it was recorded in another task (or with another robot)"
            )

    def _observe(self) -> np.ndarray:
        frames = self._render_cameras()
        size = (self.image_size, self.image_size, 3)
        for name, f in zip(self.camera_names, frames):
            if f.shape != size or f.dtype != np.uint8:
                raise LatentnnError(
                    f"camera {name} gave {f.dtype}{list(f.shape)}, expected uint8{list(size)}"
                )
        self._last_frames = frames
        return np.ascontiguousarray(np.concatenate(frames, axis=2).transpose(2, 0, 1))

    def _info(self, success: bool) -> dict[str, Any]:
        return {
            "success": success,
            "episode_success": self._episode_success,
            "state": self._sim_state(),
            "gt": self._ground_truth(),
        }
