"""One writer per study folder: an flock that dies with its process (and with no forked child),
and paths that are refused rather than followed through a link."""

from __future__ import annotations

import contextlib
import fcntl
import os
from pathlib import Path

from ..errors import StudyLocked, UnsafePath  # noqa: F401


def refuse_link(path: Path) -> None:
    """UnsafePath if `path` is a symbolic link (an absent path is fine)."""
    if path.is_symlink():
        raise UnsafePath(
            f"{path} is a symbolic link; nothing is written through one: remove it "
            "(a study folder and its recordings/ and figures/ are real folders)"
        )


def plain_name(name: str) -> bool:
    """Whether `name` is one folder inside a results root: no '/', '..', absolute path."""
    return bool(name) and name not in (".", "..") and "/" not in name and "\0" not in name


# the study locks this process holds (file descriptors): a process forked from it (a Dask
# worker started by the embedded cluster's nanny) closes its copies, without unlocking, so a
# study's lock still dies with the process that took it
HELD_LOCKS: set[int] = set()


def _close_inherited_locks() -> None:
    if not HELD_LOCKS:
        return
    null = os.open(os.devnull, os.O_RDONLY)
    for fd in HELD_LOCKS:  # the number stays valid (its file object closes it later), the lock's copy goes
        with contextlib.suppress(OSError):
            os.dup2(null, fd)
    os.close(null)
    HELD_LOCKS.clear()


os.register_at_fork(after_in_child=_close_inherited_locks)


@contextlib.contextmanager
def locked_file(path: Path, mode: int):
    """An advisory lock the operating system releases when the holder dies."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a+") as f:
        fcntl.flock(f.fileno(), mode)
        try:
            yield
        finally:
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)
