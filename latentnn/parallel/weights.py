"""Newest-only policy weights from the learner to the actor: one shared-memory slot.

The learner overwrites the slot after its updates and bumps a version number (its
SAC update count); the actor copies the slot into its own networks when the version
has changed. There is no queue, so a stale copy can never wait behind a newer one:
whatever the actor reads is the newest the learner has published. A lock keeps a
copy from interleaving with a write (a torn mix of two versions); both sides take it
with a timeout and skip a turn rather than wait.

The slot holds the state of the networks that act (the agent's ``acting_modules``: for
SAC encoder + actor, and their averaged copies with ``agent.eval_average_tau``;
parameters and buffers): a few hundred thousand floats at the cpu preset, copied in well
under a millisecond, against tens of milliseconds per SAC update.
"""

from __future__ import annotations

import torch
from torch import nn

LOCK_TIMEOUT_S = 1.0


def _flat_state(modules: dict[str, nn.Module]) -> dict[str, torch.Tensor]:
    return {f"{name}.{k}": v for name, m in modules.items() for k, v in m.state_dict().items()}


class WeightBoard:
    """Create in the learner before the actor process starts; pass it to the actor
    (it pickles to shared-memory handles under the ``spawn`` start method)."""

    def __init__(self, modules: dict[str, nn.Module], ctx) -> None:
        self.slot = {
            k: v.detach().to("cpu", copy=True).share_memory_()
            for k, v in _flat_state(modules).items()
        }
        self.version = ctx.Value("q", -1, lock=False)
        self.lock = ctx.Lock()

    def publish(self, modules: dict[str, nn.Module], version: int) -> bool:
        """Overwrite the slot with ``modules``' weights; False if the lock was busy."""
        if not self.lock.acquire(timeout=LOCK_TIMEOUT_S):
            return False
        try:
            with torch.no_grad():
                for k, v in _flat_state(modules).items():
                    self.slot[k].copy_(v)
            self.version.value = int(version)
        finally:
            self.lock.release()
        return True

    def pull(self, modules: dict[str, nn.Module], have: int) -> int:
        """Copy the slot into ``modules`` if it is newer than version ``have``; returns
        the version the modules now hold."""
        if self.version.value == have or not self.lock.acquire(timeout=LOCK_TIMEOUT_S):
            return have
        try:
            with torch.no_grad():
                for k, v in _flat_state(modules).items():
                    v.copy_(self.slot[k])
            return int(self.version.value)
        finally:
            self.lock.release()
