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
    return load_file(path / "state.pt", path)


def load_file(path: Path, name: Path | None = None) -> Any:
    """torch.load of a file this project wrote; a damaged one (torch.load raises several
    kinds: OSError, RuntimeError, EOFError, unpickling errors) is one clear error naming
    ``name`` (default: the file)."""
    try:
        return torch.load(path, map_location="cpu", weights_only=False)
    except Exception as e:
        raise LatentnnError(
            f"checkpoint {name or path} is unreadable ({e}); remove it to start over"
        ) from None


def save_file(path: Path, obj: Any) -> None:
    """torch.save aside, synced, then renamed (and the rename synced): a crash or power
    cut at any moment leaves the previous file or the new one."""
    path = Path(path)
    tmp = Path(f"{path}.tmp")
    with open(tmp, "wb") as f:
        torch.save(obj, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
