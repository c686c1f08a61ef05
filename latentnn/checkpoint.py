"""Atomic run checkpoints: a folder written aside, then swapped in by rename.

``<run>/checkpoint/`` holds ``state.pt`` (agent, optimizers, latent model,
counters, RNG states, config) and the replay arrays. A new checkpoint is
written to ``checkpoint.tmp/``, marked complete, and renamed over the old one
(kept as ``checkpoint.old/`` until the swap ends), so a crash at any moment
leaves one complete checkpoint on disk.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any

import torch

from latentnn.errors import LatentnnError
from latentnn.replay import ReplayBuffer

DONE_MARK = "COMPLETE"


def save_checkpoint(run_dir: Path, state: dict[str, Any], buffer: ReplayBuffer) -> Path:
    run_dir = Path(run_dir)
    tmp, final, old = run_dir / "checkpoint.tmp", run_dir / "checkpoint", run_dir / "checkpoint.old"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    torch.save({**state, "replay": buffer.state_dict()}, tmp / "state.pt")
    buffer.save(tmp)
    with open(tmp / DONE_MARK, "w") as f:
        f.flush()
        os.fsync(f.fileno())
    if final.exists():
        shutil.rmtree(old, ignore_errors=True)
        os.replace(final, old)
    os.replace(tmp, final)
    shutil.rmtree(old, ignore_errors=True)
    return final


def find_checkpoint(run_dir: Path) -> Path | None:
    """The newest complete checkpoint folder of a run, or None."""
    for name in ("checkpoint", "checkpoint.old"):
        path = Path(run_dir) / name
        if (path / DONE_MARK).exists():
            return path
    return None


def load_state(path: Path) -> dict[str, Any]:
    try:
        return torch.load(path / "state.pt", map_location="cpu", weights_only=False)
    except (OSError, RuntimeError, EOFError) as e:
        raise LatentnnError(
            f"checkpoint {path} is unreadable ({e}); remove it to start over"
        ) from None
