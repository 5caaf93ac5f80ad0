"""Run-folder locks (``flock`` on ``.lock``), so that several processes share one grid."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    pass
from drmpc.experiments.grid.spec import LOCK_FILE


def _lock_run(path: Path, held: contextlib.ExitStack) -> str | None:
    """Lock ``path`` for the life of ``held``; who holds it, if another process does.

    Returns ``None`` once locked (or where ``fcntl`` does not exist, as on Windows, and so
    nothing is locked), else a description of the owner (``pid N``).
    """
    try:
        import fcntl
    except ImportError:
        return None
    path.mkdir(parents=True, exist_ok=True)
    fd = os.open(path / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        owner = os.pread(fd, 64, 0).decode(errors="replace").strip()
        os.close(fd)
        return f"pid {owner}" if owner.isdigit() else "another process"
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    held.callback(os.close, fd)  # closing the file releases the lock
    return None


def _is_locked(path: Path) -> bool:
    """Whether another process holds ``path``'s lock (read-only: nothing is created)."""
    try:
        import fcntl
    except ImportError:
        return False
    try:
        fd = os.open(path / LOCK_FILE, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except OSError:
        return True
    finally:
        os.close(fd)
    return False


@contextlib.contextmanager
def _waiting_lock(path: Path) -> Iterator[None]:
    """Hold an exclusive ``flock`` on ``path`` (waiting for it); nothing without ``fcntl``."""
    try:
        import fcntl
    except ImportError:
        yield
        return
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # closing the file releases the lock
