"""One recorded trajectory, in the layout the replay buffer and demo files share."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Episode:
    """A trajectory ``o_0, a_0, ..., a_{T-1}, o_T`` (paper Eq. "demo").

    obs:        uint8   [T+1, 6, H, W]  (each frame once; o'_t = obs[t+1])
    actions:    float32 [T, 7]
    rewards:    float32 [T]
    terminated: bool    [T]   goal reached at that step (no bootstrap)
    states:     float64 [T+1, S] ground-truth simulator state (analysis only)
    seed:       the ``env.reset`` seed it started from, when known (replays use it:
                a task may randomise at reset what its state vector does not hold)
    """

    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminated: np.ndarray
    states: np.ndarray
    seed: int | None = None

    @property
    def length(self) -> int:
        return int(self.actions.shape[0])

    @property
    def success(self) -> bool:
        return bool(self.length > 0 and self.terminated[-1])

    def validate(self) -> None:
        """Raise ValueError if the arrays disagree in length or dtype."""
        t = self.length
        # 6 channels = two cameras (every task); 3 = one camera (the distance table)
        if self.obs.dtype != np.uint8 or self.obs.ndim != 4 or self.obs.shape[1] not in (3, 6):
            raise ValueError(
                f"obs must be uint8 [T+1, 6, H, W] (or 3 channels for one camera), got "
                f"{self.obs.dtype}{self.obs.shape}"
            )
        if self.obs.shape[0] != t + 1:
            raise ValueError(f"obs has {self.obs.shape[0]} frames for {t} actions (need T+1)")
        for name in ("rewards", "terminated"):
            if getattr(self, name).shape != (t,):
                raise ValueError(f"{name} must have shape [{t}], got {getattr(self, name).shape}")
        if self.states.shape[0] != t + 1:
            raise ValueError(f"states has {self.states.shape[0]} rows for {t} actions (need T+1)")
