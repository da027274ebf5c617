"""The one way a scan is written: to a temporary file, renamed over the target when complete.

A crash, a full disk or a bad array half way through then never leaves a
half-written scan, or a stray temporary file, behind; the old file stays.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from selfsample.io.cloud import ScanError


def atomic_write(path: Path, write: Callable[[Any], None]) -> None:
    """Write through a temp file in the same directory, then rename over ``path``."""
    directory = path.parent
    if not directory.is_dir():
        raise ScanError(f"cannot write {path}: the folder {directory} does not exist")
    try:
        fd, temp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=directory)
    except OSError as exc:
        raise ScanError(f"cannot write {path}: {exc.strerror or exc}") from None
    try:
        # mkstemp makes the file private (0600); give the result the target's
        # mode, or the usual 0644, as a plain open() would have.
        os.fchmod(fd, path.stat().st_mode & 0o777 if path.is_file() else 0o644)
        with os.fdopen(fd, "wb") as handle:
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temp_name, path)
    except BaseException as exc:
        try:
            os.unlink(temp_name)
        except FileNotFoundError:
            pass
        if isinstance(exc, OSError):
            raise ScanError(f"cannot write {path}: {exc.strerror or exc}") from None
        raise
