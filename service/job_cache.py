"""Files the API adds to a finished job's folder (previews, the result in other formats), never behind a DELETE.

DELETE removes the record first and the files after it. So a cache file is
written only while the record exists, and the record is looked at again once
it is written; if the record went meanwhile, the writer removes the job's
folder itself. Either DELETE's removal comes after the write (and takes the
file) or the second look comes after the record's removal (and does).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path

from worker.keys import job_prefix
from worker.storage import Storage, StorageError

log = logging.getLogger(__name__)


def write_cache(storage: Storage, job_id: str, files: dict[str, bytes | Path], job_exists: Callable[[], bool]) -> bool:
    """Store ``files`` (bytes, or a local file's path) under their keys, in order; whether all
    were stored and the job is still there. A write that fails (a full storage) is logged and
    leaves the rest unwritten: callers treat the cache as absent."""
    if not job_exists():
        return False
    stored = True
    try:
        for key, data in files.items():
            if isinstance(data, Path):
                storage.put_file(key, data)
            else:
                storage.put_bytes(key, data)
    except (OSError, StorageError) as exc:
        log.warning("job %s: %s not cached (%s)", job_id, ", ".join(files), exc)
        stored = False
    if not job_exists():
        storage.delete_prefix(job_prefix(job_id))
        return False
    return stored
