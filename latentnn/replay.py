"""Replay buffer with a protected demonstration segment and p_d sampling.

Storage keeps every frame once. Slot ``i`` holds a frame and the transition
*from* that frame to the frame in the next slot, so ``o'`` of step t is ``o`` of
step t+1 and no obs/next_obs pair is duplicated. The last frame of an episode
occupies a slot whose transition is invalid (one extra frame per episode).

Slots ``[0, D)`` hold the demonstrations and are never overwritten; slots
``[D, D + capacity)`` are a ring for online experience. Writes are sequential,
so when slot i is overwritten its predecessor was overwritten just before it
and no valid transition ever points at a replaced frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from latentnn.demos.episode import Episode

ARRAYS = ("frames", "actions", "rewards", "terminated", "valid", "policy_version")
OPTIONAL_ARRAYS = ("policy_version",)


@dataclass
class Batch:
    """A sampled batch (all tensors on the buffer's device).

    obs, next_obs: uint8   [B, 6, H, W]
    action:        float32 [B, 7]
    reward:        float32 [B]   environment (sparse) reward
    terminated:    float32 [B]   1 where o' is a goal state (no bootstrap)
    is_demo:       bool    [B]
    index:         int64   [B]   slot of o (for cached per-slot quantities)
    discount:      float32 [B] or None: gamma^k of an n-step batch (k <= n steps taken,
                   fewer at an episode's end); None for 1-step batches (use gamma)
    steps:         the n-step batch's steps one by one (``StepWindow``), for a reward
                   defined per transition (the exploration bonus); None unless asked for
    """

    obs: torch.Tensor
    action: torch.Tensor
    reward: torch.Tensor
    next_obs: torch.Tensor
    terminated: torch.Tensor
    is_demo: torch.Tensor
    index: torch.Tensor
    discount: torch.Tensor | None = None
    steps: StepWindow | None = None


@dataclass
class StepWindow:
    """The ``n`` transitions an n-step batch sums, step i of row b at [i, b].

    index:      int64   [n, B]  slot of o_{t+i} (the transition's own slot)
    next_obs:   uint8   [n, B, 6, H, W]  o_{t+i+1}
    reward:     float32 [n, B]
    terminated: float32 [n, B]
    discount:   float32 [n, B]  gamma^i where step i is part of the sum, 0 where the sum
                stopped before it (so sum_i discount * reward is the batch's reward)
    """

    index: torch.Tensor
    next_obs: torch.Tensor
    reward: torch.Tensor
    terminated: torch.Tensor
    discount: torch.Tensor


@dataclass
class SeqBatch:
    """A batch of sequences of ``H`` steps (world-model methods).

    obs:        uint8   [H + 1, B, 6 * F, H, W]  o_t ... o_{t+H}, each stacked with its
                F - 1 frames before (``gather_sequences``'s ``frames``; F = 1: none)
    action:     float32 [H, B, 7]
    reward:     float32 [H, B]
    terminated: float32 [H, B]  1 where o_{t+k+1} is a goal state (no bootstrap)
    mask:       float32 [H, B]  1 where step k exists: the episode has neither ended
                (stored end or truncation) nor terminated before it
    is_demo:    bool    [B]
    index:      int64   [B]     slot of o_t
    """

    obs: torch.Tensor
    action: torch.Tensor
    reward: torch.Tensor
    terminated: torch.Tensor
    mask: torch.Tensor
    is_demo: torch.Tensor
    index: torch.Tensor


class ReplayBuffer:
    def __init__(
        self,
        obs_shape: tuple[int, int, int],
        action_dim: int,
        capacity: int,
        demos: list[Episode] | None = None,
        device: str | torch.device = "cpu",
    ) -> None:
        demos = demos or []
        self.obs_shape = tuple(obs_shape)
        self.capacity = int(capacity)
        self.num_demo_slots = sum(ep.length + 1 for ep in demos)
        self.num_demo_transitions = sum(ep.length for ep in demos)
        n = self.num_demo_slots + self.capacity
        self.frames = np.zeros((n, *self.obs_shape), dtype=np.uint8)
        self.actions = np.zeros((n, action_dim), dtype=np.float32)
        self.rewards = np.zeros(n, dtype=np.float32)
        self.terminated = np.zeros(n, dtype=np.float32)
        self.valid = np.zeros(n, dtype=bool)
        # the policy version (learner updates) that chose each action; -1 = demo or
        # a uniform random seed action
        self.policy_version = np.full(n, -1, dtype=np.int64)
        self.device = torch.device(device)
        self._ptr = 0  # next ring position, in [0, capacity)
        self._filled = 0  # ring slots ever written, capped at capacity
        self._open = False  # an online episode is in progress
        self._demo_slots = np.flatnonzero(self._write_demos(demos))
        self._demo_starts: dict[int, np.ndarray] = {}  # sequence starts per horizon

    # ---- writing ----------------------------------------------------------
    def _write_demos(self, demos: list[Episode]) -> np.ndarray:
        s = 0
        for ep in demos:
            ep.validate()
            t = ep.length
            self.frames[s : s + t + 1] = ep.obs
            self.actions[s : s + t] = ep.actions
            self.rewards[s : s + t] = ep.rewards
            self.terminated[s : s + t] = ep.terminated
            self.valid[s : s + t] = True
            s += t + 1
        return self.valid[: self.num_demo_slots].copy()

    def _ring_slot(self, pos: int) -> int:
        return self.num_demo_slots + pos

    def start_episode(self, obs: np.ndarray) -> None:
        """Store the first frame of an online episode."""
        self._write_frame(obs)
        self._open = True

    def add(
        self,
        action: np.ndarray,
        reward: float,
        next_obs: np.ndarray,
        terminated: bool,
        policy_version: int = -1,
    ) -> None:
        """Store one step: the transition from the last stored frame to ``next_obs``.

        A truncated step is stored with ``terminated=False`` so it bootstraps.
        ``policy_version``: the learner's update count of the weights that acted.
        """
        if not self._open:
            raise RuntimeError("call start_episode(obs) before add()")
        prev = self._ring_slot((self._ptr - 1) % self.capacity)
        self._write_frame(next_obs)
        self.actions[prev] = action
        self.rewards[prev] = reward
        self.terminated[prev] = float(terminated)
        self.policy_version[prev] = policy_version
        self.valid[prev] = True

    def _write_frame(self, obs: np.ndarray) -> None:
        slot = self._ring_slot(self._ptr)
        self.frames[slot] = obs
        self.valid[slot] = False  # its transition is unknown until the next frame
        self._ptr = (self._ptr + 1) % self.capacity
        self._filled = min(self._filled + 1, self.capacity)

    def _next_slot(self, slots: np.ndarray, step: int = 1) -> np.ndarray:
        """The slots ``step`` (+1 or -1) on: demo slots in a line, ring slots around."""
        ring = slots >= self.num_demo_slots
        nxt = slots + step
        nxt[ring] = self.num_demo_slots + (slots[ring] - self.num_demo_slots + step) % self.capacity
        return nxt

    # ---- reading ----------------------------------------------------------
    def __len__(self) -> int:
        """Number of valid transitions (demo + online)."""
        return int(self.valid[: self.num_demo_slots + self._filled].sum())

    @property
    def num_online(self) -> int:
        return len(self) - self.num_demo_transitions

    def bytes_per_transition(self) -> float:
        """Memory of the ring per stored transition at full capacity (frames dominate)."""
        per_slot = (
            self.frames[0].nbytes + self.actions[0].nbytes + 4 + 4 + 1  # reward, term, valid
        )
        return per_slot

    def _num_demo(self, batch_size: int, demo_fraction: float) -> int:
        """Demo rows of a batch: ceil(p_d * b), none without demos."""
        if not self.num_demo_transitions:
            return 0
        return min(math.ceil(demo_fraction * batch_size - 1e-9), batch_size)

    def sample_slots(
        self, batch_size: int, demo_fraction: float, rng: np.random.Generator
    ) -> np.ndarray:
        """Slots of a batch: ceil(p_d * b) demo transitions, the rest uniform over all."""
        n_demo = self._num_demo(batch_size, demo_fraction)
        demo = self._demo_slots[rng.integers(0, len(self._demo_slots), n_demo)]
        rest = self._sample_uniform(batch_size - n_demo, rng)
        return np.concatenate([demo, rest])

    def sample_sequence_slots(
        self, batch_size: int, demo_fraction: float, rng: np.random.Generator, horizon: int
    ) -> np.ndarray:
        """Start slots of ``horizon``-step sequences: uniform over the starts whose whole
        window lies inside one episode (an episode shorter than the window offers its
        first slot only: the whole episode). DreamerV2's DMC replay draws an episode
        uniformly, then a window in it: the same when episodes have one length, as with
        fixed-length episodes (it drops episodes shorter than the window; these keep
        one start). Uniform starts over all slots would spend most of a long window on
        masked steps past an episode's end (Lift: ~60% of a 50-step window) and see an
        episode's first steps rarely. Demo share as in ``sample_slots``."""
        n_demo = self._num_demo(batch_size, demo_fraction)
        starts = self._demo_starts.get(horizon)
        if starts is None:
            starts = self._demo_starts[horizon] = self._demo_slots[
                self.fits_window(self._demo_slots, horizon)
            ]
        demo = starts[rng.integers(0, len(starts), n_demo)] if n_demo else starts[:0]
        rest, need = [], batch_size - n_demo
        for _ in range(100):  # every episode offers a start: few rounds are needed
            if need <= 0:
                break
            cand = self._sample_uniform(need * (horizon + 4), rng)
            ok = cand[self.fits_window(cand, horizon)][:need]
            rest.append(ok)
            need -= len(ok)
        if need > 0:  # not expected; never returns a short batch
            rest.append(self._sample_uniform(need, rng))
        return np.concatenate([demo, *rest])

    def fits_window(self, slots: np.ndarray, horizon: int) -> np.ndarray:
        """bool per slot: its next ``horizon`` steps all exist in its episode (none past a
        goal or the episode's last stored frame), or it is its episode's first slot."""
        cur, going = slots, self.valid[slots].copy()
        for _ in range(horizon - 1):
            going &= self.terminated[cur] == 0
            cur = np.where(going, self._next_slot(cur), cur)
            going &= self.valid[cur]
        # slot 0 opens the first demo (with no demos it is a ring slot like the others)
        first = self._episode_start(slots, self._next_slot(slots, -1))
        return going | (first & self.valid[slots])

    def _sample_uniform(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """Uniform over valid slots by rejection (invalid slots are ~1 per episode)."""
        hi = self.num_demo_slots + self._filled
        if n and len(self) == 0:
            raise RuntimeError("replay buffer is empty")
        out = np.empty(0, dtype=np.int64)
        while len(out) < n:
            cand = rng.integers(0, hi, 2 * (n - len(out)) + 8)
            out = np.concatenate([out, cand[self.valid[cand]]])
        return out[:n]

    def gather(self, slots: np.ndarray) -> Batch:
        nxt = self._next_slot(slots)
        return self._batch(slots, nxt, self.rewards[slots], self.terminated[slots])

    def _tensor(self, a: np.ndarray) -> torch.Tensor:
        """A numpy array as a tensor on the buffer's device."""
        return torch.from_numpy(np.ascontiguousarray(a)).to(self.device)

    def _batch(
        self,
        slots: np.ndarray,
        nxt: np.ndarray,
        reward: np.ndarray,
        terminated: np.ndarray,
        discount: np.ndarray | None = None,
    ) -> Batch:
        """The transitions from ``slots`` to the frames at ``nxt``, on the buffer's device."""
        put = self._tensor
        return Batch(
            obs=put(self.frames[slots]),
            action=put(self.actions[slots]),
            reward=put(reward),
            next_obs=put(self.frames[nxt]),
            terminated=put(terminated),
            is_demo=put(slots < self.num_demo_slots),
            index=put(slots.astype(np.int64)),
            discount=None if discount is None else put(discount),
        )

    def sample_steps(
        self, batch_size: int, demo_fraction: float, rng: np.random.Generator, frames: int = 1
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(uint8 [B, 6 * frames, H, W] observations, float32 [B, 7] actions) of a batch
        ``sample`` would draw, without their next frames; ``frames`` > 1: each observation
        with the frames before it (``stacked_frames``)."""
        slots = self.sample_slots(batch_size, demo_fraction, rng)
        return self._tensor(self.stacked_obs(slots, frames)), self._tensor(self.actions[slots])

    def stacked_obs(self, slots: np.ndarray, frames: int = 1) -> np.ndarray:
        """uint8 [B, 6 * frames, H, W]: each slot's frame with the ``frames - 1`` before it
        in its episode, oldest first (``stacked_frames``)."""
        return self.stacked_frames(slots[None], frames)[0]

    def stacked_frames(self, idx: np.ndarray, frames: int = 1) -> np.ndarray:
        """uint8 [T, B, 6 * frames, H, W]: the frames of slot rows ``idx`` [T, B]
        (consecutive frames of B sequences), each stacked along the channels with the
        ``frames - 1`` before it in its episode, oldest first; at an episode's first frame
        that frame repeats (as a frame stack starts)."""
        if frames == 1:
            return self.frames[idx]
        before = [idx[0]]
        for _ in range(frames - 1):
            prev = self._next_slot(before[0], -1)
            before.insert(0, np.where(self._episode_start(before[0], prev), before[0], prev))
        f = self.frames[np.concatenate([np.stack(before[:-1]), idx])]
        return np.concatenate([f[j : j + len(idx)] for j in range(frames)], axis=2)

    def _episode_start(self, slots: np.ndarray, prev: np.ndarray) -> np.ndarray:
        """bool per slot: it opens its episode (``prev``, the slot before it, is another
        episode's last frame, with no transition, or nothing: slot 0 of the demos)."""
        return ((slots == 0) & (self.num_demo_slots > 0)) | ~self.valid[np.maximum(prev, 0)]

    def gather_n_step(
        self, slots: np.ndarray, n: int, gamma: float, windows: bool = False
    ) -> Batch:
        """Like ``gather``, with n-step returns: reward = sum_k gamma^k r_{t+k} over up to
        ``n`` steps, next_obs = o_{t+k}, discount = gamma^k. The sum stops early at a
        goal (terminated: no bootstrap) and at an episode's last stored frame (a
        truncation, or the newest frame: it bootstraps from there). Demo and online
        segments never mix: both end in a frame with no transition. ``windows``: also
        return the steps one by one (``Batch.steps``); a step past the sum's end repeats
        the last one with discount 0."""
        cur = slots.copy()
        ret = np.zeros(len(slots), dtype=np.float64)
        disc = np.ones(len(slots), dtype=np.float64)
        done = np.zeros(len(slots), dtype=bool)
        going = np.ones(len(slots), dtype=bool)
        nxt = cur
        if windows:  # each step's slot, and its discount where the sum covers it
            step_slot, step_disc = np.empty((n, len(slots)), np.int64), np.zeros((n, len(slots)))
        for i in range(n):
            if windows:
                step_slot[i], step_disc[i] = cur, np.where(going, disc, 0.0)
            ret[going] += disc[going] * self.rewards[cur[going]]
            disc[going] *= gamma
            done[going] = self.terminated[cur[going]] > 0
            nxt = np.where(going, self._next_slot(cur), nxt)
            # continue only from a frame that has a stored transition
            going &= ~done & self.valid[nxt]
            cur = np.where(going, nxt, cur)
        batch = self._batch(
            slots,
            nxt,
            ret.astype(np.float32),
            done.astype(np.float32),
            disc.astype(np.float32),
        )
        if windows:
            put = self._tensor
            batch.steps = StepWindow(
                index=put(step_slot),
                next_obs=put(self.frames[self._next_slot(step_slot.ravel()).reshape(n, -1)]),
                reward=put(self.rewards[step_slot]),
                terminated=put(self.terminated[step_slot]),
                discount=put(step_disc.astype(np.float32)),
            )
        return batch

    def gather_sequences(self, slots: np.ndarray, horizon: int, frames: int = 1) -> SeqBatch:
        """Sequences of ``horizon`` steps from ``slots`` (each a slot with a transition).
        Past an episode's last stored frame or a goal, steps are masked and their frames
        repeat the last real one (demo and online segments never mix). ``frames`` > 1:
        each observation is stacked with the frames before it (``stacked_index``)."""
        h, b = horizon, len(slots)
        idx = np.empty((h + 1, b), dtype=np.int64)
        mask = np.zeros((h, b), dtype=np.float32)
        idx[0] = cur = slots
        going = np.ones(b, dtype=bool)
        for k in range(h):
            going = going & self.valid[cur]
            mask[k] = going
            nxt = np.where(going, self._next_slot(cur), cur)
            going = going & (self.terminated[cur] == 0)
            idx[k + 1] = cur = nxt
        steps = idx[:-1]
        put = self._tensor
        return SeqBatch(
            obs=put(self.stacked_frames(idx, frames)),
            action=put(self.actions[steps] * mask[..., None]),
            reward=put(self.rewards[steps] * mask),
            terminated=put(self.terminated[steps] * mask),
            mask=put(mask),
            is_demo=put(slots < self.num_demo_slots),
            index=put(slots.astype(np.int64)),
        )

    def sample(
        self,
        batch_size: int,
        demo_fraction: float,
        rng: np.random.Generator,
        n_step: int = 1,
        gamma: float = 0.99,
        windows: bool = False,
    ) -> Batch:
        """``windows``: an n-step batch also carries its steps one by one (``StepWindow``)."""
        slots = self.sample_slots(batch_size, demo_fraction, rng)
        if n_step > 1:
            return self.gather_n_step(slots, n_step, gamma, windows)
        return self.gather(slots)

    # ---- checkpointing ----------------------------------------------------
    def state_dict(self) -> dict:
        return {
            "ptr": self._ptr,
            "filled": self._filled,
            "open": self._open,
            "num_demo_slots": self.num_demo_slots,
            "capacity": self.capacity,
        }

    def save(self, folder: Path) -> None:
        """Write the used part of the arrays (np.save, no compression: fast)."""
        hi = self.num_demo_slots + self._filled
        for name in ARRAYS:
            np.save(folder / f"replay_{name}.npy", getattr(self, name)[:hi])

    def load(self, folder: Path, state: dict) -> None:
        if state["num_demo_slots"] != self.num_demo_slots or state["capacity"] != self.capacity:
            raise ValueError("replay layout differs (demo set or capacity changed)")
        for name in ARRAYS:
            path = folder / f"replay_{name}.npy"
            if name in OPTIONAL_ARRAYS and not path.exists():
                continue  # a checkpoint from before the array existed: keep the default
            arr = np.load(path, mmap_mode="r")
            getattr(self, name)[: len(arr)] = arr
        self._ptr, self._filled, self._open = state["ptr"], state["filled"], state["open"]
