"""Job scratch folders that a killed worker leaves behind are reclaimed, never a live one.

Each job attempt works in ``<work_dir>/<job id>-<random>/`` and removes it when it
ends; a worker killed with SIGKILL (or a machine reset) cannot. So an attempt
holds an exclusive ``flock`` on ``.lock`` in its folder for as long as it runs:
the kernel drops it when the process dies, however it dies. A starting worker
and ``selfsample gc`` delete every folder whose lock they can take. A folder
with no lock file yet (created a moment ago, its lock not yet taken) is left
alone until it is older than :data:`UNLOCKED_GRACE`.
"""

from __future__ import annotations

import fcntl
import logging
import os
import shutil
import time
from pathlib import Path

log = logging.getLogger(__name__)

LOCK_NAME = ".lock"
UNLOCKED_GRACE = 600.0
"""Seconds a scratch folder without a lock file is given before it counts as abandoned."""


def hold(folder: Path) -> int:
    """Take the folder's lock for this process's lifetime (or until :func:`release`); returns its fd."""
    fd = os.open(folder / LOCK_NAME, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o600)
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    return fd


def release(fd: int) -> None:
    """Give the lock back (closing the fd drops the flock)."""
    os.close(fd)


def _abandoned(folder: Path, now: float) -> bool:
    lock = folder / LOCK_NAME
    try:
        fd = os.open(lock, os.O_RDWR | os.O_CLOEXEC)
    except FileNotFoundError:
        return now - folder.stat().st_mtime > UNLOCKED_GRACE
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False  # a live attempt holds it
    finally:
        os.close(fd)
    return True


def reclaim(work_dir: str | Path, dry_run: bool = False) -> list[Path]:
    """Remove the scratch folders under ``work_dir`` whose attempt is dead; returns them.
    Only folders directly below ``work_dir`` are looked at (the API's ``uploads`` staging
    folder holds no lock file and has its own sweep, so it is skipped by name)."""
    root = Path(work_dir).expanduser()
    if not root.is_dir():
        return []
    removed: list[Path] = []
    now = time.time()
    for folder in root.iterdir():
        if not folder.is_dir() or folder.is_symlink() or folder.name == "uploads":
            continue
        try:
            if not _abandoned(folder, now):
                continue
        except OSError:
            continue
        if not dry_run:
            shutil.rmtree(folder, ignore_errors=True)
        removed.append(folder)
    if removed:
        log.warning(
            "%s %d scratch folder(s) left by killed job processes", "found" if dry_run else "removed", len(removed)
        )
    return removed
