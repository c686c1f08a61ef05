"""One process at a time in a run folder.

Two trainers writing the same run folder (a second ``latentnn train --resume`` while the
first still runs, or two sweeps whose grids overlap) would interleave their CSV rows and
overwrite each other's checkpoints. ``hold_run`` takes an exclusive advisory lock
(``flock``) on ``<run>/.lock`` for as long as a run trains; a second holder is refused with
one line naming the first one's pid. The kernel drops the lock when its process ends in
any way (a crash or ``kill -9`` included), so a stopped run resumes without clean-up.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
from collections.abc import Iterator
from pathlib import Path

from latentnn.errors import LatentnnError

LOCK_FILE = ".lock"


class RunInUse(LatentnnError):
    """Another process holds the run folder."""


def _holder(path: Path) -> str:
    try:
        pid = path.read_text().strip()
    except OSError:
        pid = ""
    return f"pid {pid}" if pid.isdigit() else "another process"


@contextlib.contextmanager
def hold_run(run_dir: Path) -> Iterator[Path]:
    """Hold ``run_dir`` (made if missing) for the ``with`` block; raises ``RunInUse`` if
    another process holds it. The lock file keeps the holder's pid for that message."""
    run_dir = Path(run_dir)
    if run_dir.exists() and not run_dir.is_dir():
        raise LatentnnError(f"{run_dir} is a file, not a run folder: choose another --run-dir")
    run_dir.mkdir(parents=True, exist_ok=True)
    path = run_dir / LOCK_FILE
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)  # not inherited by spawned children
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            if e.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise
            raise RunInUse(
                f"{run_dir} is in use by {_holder(path)}: wait for that run to end or stop it"
            ) from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        yield run_dir
    finally:
        os.close(fd)  # releases the lock; the file stays (removing it would race a new holder)


def is_held(run_dir: Path) -> bool:
    """True while some process holds ``run_dir`` (this one included). A shared lock is
    enough to tell: it conflicts only with a holder's exclusive one."""
    path = Path(run_dir) / LOCK_FILE
    if not path.exists():
        return False
    fd = os.open(path, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except OSError:
        return True
    else:
        return False
    finally:
        os.close(fd)


def holder_pid(run_dir: Path) -> int | None:
    """The pid holding ``run_dir``, or None when nobody does (or it wrote no pid yet)."""
    if not is_held(run_dir):
        return None
    text = _holder(Path(run_dir) / LOCK_FILE)
    return int(text.split()[1]) if text.startswith("pid ") else None
