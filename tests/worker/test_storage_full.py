"""Storage that runs out of space mid-write, everywhere (no tmpfs mount needed): a job fails clearly, nothing partial.

``tests/reliability/test_disk_full.py`` does this on a real 8 MiB tmpfs where
the machine lets a test mount one; here a :class:`LocalStorage` whose writes
raise ``OSError(ENOSPC)`` once a byte budget is spent stands in for the disk,
so the rule is pinned on every machine. The job runs in this process on real
Redis records and real files.
"""

from __future__ import annotations

import errno
import uuid
from pathlib import Path
from typing import Any

import pytest

from harness.api import serve_app, stop_app
from harness.jobs import TINY_JOB
from harness.settings import fast_settings
from harness.shapes import write_cube
from selfsample.params import JobParams
from worker.job import JobRun
from worker.keys import RESULT_PLY, input_name, job_key
from worker.records import JobRecords, JobState
from worker.storage import LocalStorage


class FillingStorage(LocalStorage):
    """Local storage whose disk is full ``free`` bytes after the write of ``fills_at`` begins
    (``fills_at=None``: ``free`` counts from now)."""

    def __init__(self, root: Path, free: int | None = None, fills_at: str | None = None) -> None:
        super().__init__(root)
        self.free = free
        self.fills_at = fills_at

    def _write(self, key: str, fill) -> None:
        if self.fills_at is not None and key.endswith(self.fills_at):
            self.fills_at = None  # the budget counts from here
        armed = self.free is not None and self.fills_at is None

        def counted(dst) -> None:
            fill(_Counting(dst, self) if armed else dst)

        super()._write(key, counted)


class _Counting:
    def __init__(self, out: Any, storage: FillingStorage) -> None:
        self.out, self.storage = out, storage

    def write(self, data: bytes) -> int:
        assert self.storage.free is not None
        if len(data) > self.storage.free:
            self.out.write(data[: self.storage.free])  # what fits lands, as on a real disk
            self.storage.free = 0
            raise OSError(errno.ENOSPC, "No space left on device")
        self.storage.free -= len(data)
        return self.out.write(data)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.out, name)


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _queued(records: JobRecords, storage: LocalStorage, scan: Path) -> str:
    job_id = uuid.uuid4().hex
    storage.put_file(job_key(job_id, input_name("ply")), scan)
    params = JobParams.model_validate(TINY_JOB).model_dump(mode="json")
    info = {"key": job_key(job_id, input_name("ply")), "filename_local": "input.ply", "format": "ply", "points": 2000}
    records.create(job_id, params=params, input=info)
    return job_id


def test_storage_filling_while_results_are_written_fails_the_job_clearly_and_stores_no_partial(redis_server, tmp_path):
    settings = fast_settings(tmp_path, redis_server.url, redis_prefix="storagefull")
    records = JobRecords(redis_server.client(), "storagefull")
    storage = FillingStorage(tmp_path / "storage")
    scan = write_cube(tmp_path / "cube.ply")
    other = tmp_path / "storage" / "jobs" / "other-job"
    other.mkdir(parents=True)
    (other / "result.ply").write_bytes(b"ply\n" + b"x" * 50_000)  # another job's finished files
    before = _files(other)
    job_id = _queued(records, storage, scan)
    storage.free, storage.fills_at = 1000, RESULT_PLY  # full 1000 bytes into result.ply

    outcome = JobRun(job_id, records, storage, settings).run()

    record = records.get(job_id)
    assert outcome["state"] == "failed" and record.state == JobState.failed, record
    assert "the job storage is full" in record.error and "could not be saved" in record.error, record.error
    assert "internal error" not in record.error
    left = _files(tmp_path / "storage" / "jobs" / job_id)
    assert RESULT_PLY not in left and not any(name.endswith(".part") for name in left), sorted(left)
    assert left[input_name("ply")] == scan.read_bytes(), "the input stays whole"
    assert record.result is None, "no result is ever announced"
    assert _files(other) == before, "another job's files are untouched"


def test_the_api_on_a_full_storage_refuses_uploads_with_507_and_keeps_answering(redis_server, tmp_path):
    from service.app import create_app

    settings = fast_settings(tmp_path, redis_server.url, redis_prefix="storagefullapi")
    app = create_app(settings)
    full = FillingStorage(Path(settings.storage_url), free=0)
    app.state.services.storage = full
    live = serve_app(settings, app)
    try:
        with live.client() as c:
            r = c.post("/v1/jobs", files={"file": ("cube.ply", write_cube(tmp_path / "c.ply").read_bytes())})
            assert r.status_code == 507, r.text
            assert r.headers["content-type"].startswith("application/problem+json")
            assert "storage is full" in r.json()["detail"]
            assert c.get("/healthz").status_code == 200
            assert c.get("/v1/jobs").json()["total"] == 0, "nothing was queued"
    finally:
        stop_app(live)
    assert not any(p.name.endswith(".part") for p in Path(settings.storage_url).rglob("*"))


@pytest.fixture(autouse=True)
def _no_stray_settings(monkeypatch):
    """The job reads only the settings given to it; keep the environment's out of the way."""
    monkeypatch.delenv("SELFSAMPLE_STORAGE_URL", raising=False)
