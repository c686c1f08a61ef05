"""One process at a time in a run folder.

Two trainers writing the same run folder (a second ``latentnn train --resume`` while the
first still runs, or two sweeps whose grids overlap) would interleave their CSV rows and
overwrite each other's checkpoints. ``hold_run`` takes an exclusive advisory lock
(``flock``) on ``<run>/.lock`` for as long as a run trains; a second holder is refused with
one line naming the first one's pid. The kernel drops the lock when its process ends in
any way (a crash or ``kill -9`` included), so a stopped run resumes without clean-up.

``is_held`` (for ``latentnn status`` and a sweep's start) tests with a shared lock, which
for an instant conflicts with a trainer taking its exclusive one; ``hold_run`` therefore
retries for up to ``ACQUIRE_S`` seconds before it refuses. On a file system without
``flock`` (some network mounts) runs go on unlocked, with one warning.

What the lock does not cover: the async loop's actor process (it does not inherit the
lock) outlives a learner killed with SIGKILL by up to ~6 s (its parent watch), in which it
may still finish an evaluation video in the folder.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import sys
import time
from collections.abc import Iterator
from pathlib import Path

from latentnn.errors import LatentnnError

LOCK_FILE = ".lock"
#: seconds ``hold_run`` keeps trying before it refuses (a status probe's shared lock is
#: held for microseconds)
ACQUIRE_S = 1.0
#: flock errors that mean "taken by someone else"; others in UNSUPPORTED mean "no flock here"
BUSY = (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES)
UNSUPPORTED = (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL)


class RunInUse(LatentnnError):
    """Another process holds the run folder."""


def lock_pid(run_dir: Path) -> int | None:
    """The pid the last holder of ``run_dir`` wrote in its lock file (None: no lock file,
    or no pid yet); whether that process still holds it is ``is_held``'s answer."""
    try:
        text = (Path(run_dir) / LOCK_FILE).read_text().strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None


def _holder(run_dir: Path) -> str:
    pid = lock_pid(run_dir)
    return "another process" if pid is None else f"pid {pid}"


def _try_lock(fd: int, mode: int) -> bool | None:
    """True: locked; False: someone else holds it; None: this file system has no flock."""
    try:
        fcntl.flock(fd, mode | fcntl.LOCK_NB)
    except OSError as e:
        if e.errno in BUSY:
            return False
        if e.errno in UNSUPPORTED:
            return None
        raise
    return True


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
        deadline = time.monotonic() + ACQUIRE_S
        while (got := _try_lock(fd, fcntl.LOCK_EX)) is False and time.monotonic() < deadline:
            time.sleep(0.05)
        if got is False:
            raise RunInUse(
                f"{run_dir} is in use by {_holder(run_dir)}: wait for that run to end or stop it"
            )
        if got is None:
            print(
                f"latentnn: warning: no file locking under {run_dir}; nothing stops a second "
                "process from training in this folder",
                file=sys.stderr,
            )
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        yield run_dir
    finally:
        os.close(fd)  # releases the lock; the file stays (removing it would race a new holder)


def is_held(run_dir: Path) -> bool:
    """True while some process holds ``run_dir`` (this one included); False where the file
    system has no flock."""
    path = Path(run_dir) / LOCK_FILE
    if not path.exists():
        return False
    fd = os.open(path, os.O_RDONLY)
    try:
        return _try_lock(fd, fcntl.LOCK_SH) is False
    finally:
        os.close(fd)
