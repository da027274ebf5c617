"""Retention in a real redis-server with real files: finished jobs past the setting go, nothing else.

Jobs are made old by sweeping with a ``now`` in the future, not by waiting;
only the last tests (a real ``rq worker``, the ``selfsample gc`` command)
run the sweep as deployed.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
import uuid

import pytest
from redis import Redis

from harness import REPO
from harness.settings import fast_settings, subprocess_env
from harness.waiting import wait_until
from worker.keys import job_key
from worker.records import ACTIVE_STATES, JobRecords, JobState
from worker.retention import (
    DAY,
    TOMBSTONE_TTL,
    periodic_sweep,
    read_tombstone,
    sweep,
    tombstone_key,
)
from worker.storage import LocalStorage


@pytest.fixture
def records(redis_server) -> JobRecords:
    return JobRecords(redis_server.client(), prefix=f"t{uuid.uuid4().hex[:8]}")


@pytest.fixture
def storage(tmp_path) -> LocalStorage:
    return LocalStorage(tmp_path / "storage")


def _job(records: JobRecords, storage, state: JobState = JobState.succeeded, owner: str = "key-a", **fields) -> str:
    """A job with an input and (when it succeeded) a result file, moved to ``state``."""
    job_id = uuid.uuid4().hex
    input_key = job_key(job_id, "input.ply")
    storage.put_bytes(input_key, b"ply")
    records.create(job_id, params={"mode": "sharp"}, input={"key": input_key}, owner=owner)
    if state == JobState.succeeded:
        result_key = job_key(job_id, "result.ply")
        storage.put_bytes(result_key, b"result")
        fields["result"] = {"points": 1, "files": {"result.ply": {"key": result_key, "bytes": 6}}}
    if state != JobState.queued:
        records.transition(job_id, state, allowed_from=ACTIVE_STATES, **fields)
    return job_id


def _files(storage: LocalStorage, job_id: str) -> list[str]:
    folder = storage.root / "jobs" / job_id
    return sorted(p.name for p in folder.iterdir()) if folder.exists() else []


def test_finished_jobs_past_retention_lose_record_and_files_and_leave_a_tombstone(records, storage):
    done = _job(records, storage)
    failed = _job(records, storage, JobState.failed, error="boom")
    canceled = _job(records, storage, JobState.canceled)
    assert sweep(records, storage, 1.0, now=time.time() + 0.9 * DAY).expired == []
    report = sweep(records, storage, 1.0, now=time.time() + 1.1 * DAY)
    assert sorted(report.expired) == sorted([done, failed, canceled]) and not report.failed
    for job_id in (done, failed, canceled):
        assert records.get(job_id) is None and _files(storage, job_id) == []
        assert job_id not in {r.id for r in records.list()[0]}
    assert records.list(owner="key-a") == ([], 0)
    tombstone = read_tombstone(records, done)
    assert tombstone.owner == "key-a" and tombstone.state == "succeeded" and tombstone.retention_days == 1.0
    assert read_tombstone(records, failed).state == "failed"


def test_active_jobs_are_never_swept_however_old(records, storage):
    queued = _job(records, storage, JobState.queued)
    training = _job(records, storage, JobState.training)
    assert sweep(records, storage, 1.0, now=time.time() + 365 * DAY).expired == []
    assert records.get(queued).state == JobState.queued and _files(storage, queued) == ["input.ply"]
    assert records.get(training).state == JobState.training


def test_the_finish_time_not_the_creation_time_decides(records, storage):
    created = time.time()
    late = _job(records, storage, finished_at=created + 2 * DAY)  # queued and trained for two days
    assert sweep(records, storage, 1.0, now=created + 2.5 * DAY).expired == []
    assert records.get(late) is not None
    assert sweep(records, storage, 1.0, now=created + 3.5 * DAY).expired == [late]


def test_zero_retention_keeps_everything(records, storage):
    job_id = _job(records, storage)
    report = sweep(records, storage, 0, now=time.time() + 3650 * DAY)
    assert report.cutoff is None and report.expired == [] and records.get(job_id) is not None


def test_dry_run_names_the_due_jobs_and_removes_nothing(records, storage):
    job_id = _job(records, storage)
    report = sweep(records, storage, 1.0, now=time.time() + 2 * DAY, dry_run=True)
    assert report.expired == [job_id]
    assert records.get(job_id) is not None and _files(storage, job_id) == ["input.ply", "result.ply"]
    assert read_tombstone(records, job_id) is None


def test_a_bounded_sweep_says_more_are_due_and_the_next_one_goes_on(records, storage):
    ids = [_job(records, storage) for _ in range(5)]
    later = time.time() + 2 * DAY
    first = sweep(records, storage, 1.0, now=later, limit=3)
    assert len(first.expired) == 3 and first.more
    second = sweep(records, storage, 1.0, now=later, limit=3)
    assert len(second.expired) == 2 and not second.more
    assert sorted(first.expired + second.expired) == sorted(ids)


def test_a_job_whose_files_cannot_be_removed_keeps_its_record_for_the_next_sweep(records, storage, tmp_path):
    import boto3
    from botocore.config import Config

    from harness.ports import free_port
    from worker.storage_s3 import S3Storage

    job_id = _job(records, storage)
    unreachable = S3Storage(
        "s3://jobs/deploy",
        client=boto3.client(
            "s3",
            endpoint_url=f"http://127.0.0.1:{free_port()}",
            region_name="us-east-1",
            aws_access_key_id="x",
            aws_secret_access_key="y",
            config=Config(retries={"max_attempts": 1}, connect_timeout=2, read_timeout=2),
        ),
    )
    report = sweep(records, unreachable, 1.0, now=time.time() + 2 * DAY)
    assert report.expired == [] and "storage failed" in report.failed[job_id]
    assert records.get(job_id) is not None and read_tombstone(records, job_id) is None
    assert sweep(records, storage, 1.0, now=time.time() + 2 * DAY).expired == [job_id]


def test_tombstones_expire_on_their_own(records, storage):
    job_id = _job(records, storage)
    sweep(records, storage, 1.0, now=time.time() + 2 * DAY)
    ttl = records.conn.ttl(tombstone_key(records, job_id))
    assert TOMBSTONE_TTL - 60 < ttl <= TOMBSTONE_TTL


def test_periodic_sweep_runs_once_per_interval_across_workers(redis_server, tmp_path):
    settings = fast_settings(
        tmp_path, redis_server.url, redis_prefix=f"p{uuid.uuid4().hex[:8]}", retention_days=1, gc_interval=60
    )
    conn = redis_server.client()
    assert periodic_sweep(conn, settings) is not None
    assert periodic_sweep(conn, settings) is None, "another worker's turn within the interval"
    off = settings.model_copy(update={"retention_days": 0, "redis_prefix": settings.redis_prefix + "x"})
    assert periodic_sweep(conn, off) is None


# -- as deployed --------------------------------------------------------------


@pytest.fixture(scope="module")
def service_settings(redis_server, tmp_path_factory):
    """A retention of about a second, swept every second: the worker test waits seconds, not days."""
    return fast_settings(
        tmp_path_factory.mktemp("retention"),
        redis_server.url,
        redis_prefix="retention",
        queue_name="retention",
        retention_days=1.2e-5,
        gc_interval=1,
    )


def _deployed(settings) -> tuple[JobRecords, LocalStorage]:
    return JobRecords(Redis.from_url(settings.redis_url), settings.redis_prefix), LocalStorage(settings.storage_url)


def test_rq_worker_maintenance_sweeps_expired_jobs(service_settings, workers):
    records, storage = _deployed(service_settings)
    job_id = _job(records, storage)
    kept = _job(records, storage, JobState.queued)
    workers.start()
    wait_until(lambda: records.get(job_id) is None, 60, interval=0.5, what="the worker's retention sweep")
    assert read_tombstone(records, job_id).owner == "key-a" and _files(storage, job_id) == []
    assert records.get(kept) is not None


@pytest.fixture
def gc_settings(service_settings):
    """A day's retention under a prefix of its own (the module's worker sweeps only its own)."""
    return service_settings.model_copy(update={"retention_days": 1.0, "redis_prefix": f"gc{uuid.uuid4().hex[:8]}"})


def _gc(settings, *args: str, **env: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "service.cli", "gc", *args],
        cwd=REPO,
        env={**subprocess_env(settings), **env},
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_gc_command_lists_with_dry_run_then_removes_what_is_due(gc_settings):
    records, storage = _deployed(gc_settings)
    job_id = _job(records, storage)
    now = _gc(gc_settings, "--dry-run")
    assert now.returncode == 0 and "would remove 0 job(s)" in now.stderr, now.stderr
    in_two_days = str(time.time() + 2 * DAY)
    dry = _gc(gc_settings, "--dry-run", "--now", in_two_days)
    assert dry.returncode == 0 and dry.stdout.split() == [job_id] and "would remove 1 job(s)" in dry.stderr
    assert records.get(job_id) is not None
    done = _gc(gc_settings, "--now", in_two_days)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == [job_id] and "removed 1 job(s)" in done.stderr
    assert records.get(job_id) is None and _files(storage, job_id) == []
    assert json.loads(records.conn.get(tombstone_key(records, job_id)))["id"] == job_id


def test_gc_command_refuses_bad_settings_with_a_clear_message(gc_settings):
    bad = _gc(gc_settings, SELFSAMPLE_RETENTION_DAYS="-3")
    assert bad.returncode == 2 and "SELFSAMPLE_RETENTION_DAYS" in bad.stderr and "Traceback" not in bad.stderr
    when = _gc(gc_settings, "--now", "next tuesday")
    assert when.returncode == 2 and "not a time" in when.stderr
    off = _gc(gc_settings, SELFSAMPLE_RETENTION_DAYS="0")
    assert off.returncode == 0 and "retention is off" in off.stderr


def test_gc_dry_run_creates_no_storage_folder(gc_settings, tmp_path):
    """A dry run changes nothing: a storage folder that does not exist yet stays absent."""
    missing = tmp_path / "not-yet" / "jobs"
    dry = _gc(gc_settings.model_copy(update={"storage_url": str(missing)}), "--dry-run")
    assert dry.returncode == 0 and "would remove 0 job(s)" in dry.stderr, dry.stderr
    assert not missing.exists() and not missing.parent.exists()
