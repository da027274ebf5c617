"""Cancel and delete (worker.lifecycle) against a real redis-server, a real RQ queue and real files."""

from __future__ import annotations

import uuid

import pytest
from rq.job import Job, JobStatus

from harness.settings import fast_settings
from worker import lifecycle
from worker import queue as jobqueue
from worker.keys import job_key, job_prefix
from worker.lifecycle import AlreadyFinished, LifecycleRefused, StillRunning
from worker.records import ACTIVE_STATES, JobRecord, JobRecords, JobState
from worker.request import JobRequest
from worker.storage import LocalStorage
from worker.submission import create_job


@pytest.fixture
def settings(redis_server, tmp_path):
    tag = uuid.uuid4().hex[:8]
    return fast_settings(tmp_path, redis_server.url, redis_prefix=f"t{tag}", queue_name=f"q{tag}")


@pytest.fixture
def records(redis_server, settings) -> JobRecords:
    return JobRecords(redis_server.client(), settings.redis_prefix)


@pytest.fixture
def storage(settings) -> LocalStorage:
    return LocalStorage(settings.storage_url)


def _queued(records: JobRecords, storage: LocalStorage, settings, tmp_path) -> JobRecord:
    """A job as a submission leaves it: input stored, record queued, RQ job on the queue."""
    scan = tmp_path / f"{uuid.uuid4().hex}.ply"
    scan.write_bytes(b"ply")
    record = create_job(
        records.conn,
        records,
        storage,
        settings,
        job_id=uuid.uuid4().hex,
        input_path=scan,
        fmt="ply",
        params=JobRequest(),
        input_info={"filename": scan.name},
    )
    storage.put_bytes(job_key(record.id, "preview/input-raw-10.bin"), b"cached")
    return record


def _moved(records: JobRecords, job_id: str, state: JobState) -> JobRecord:
    moved = records.transition(job_id, state, allowed_from=ACTIVE_STATES)
    assert moved is not None
    return moved


def _on_queue(records: JobRecords, settings, job_id: str) -> bool:
    return job_id in jobqueue.get_queue(records.conn, settings).job_ids


def _files(storage: LocalStorage, job_id: str) -> list:
    folder = storage.root / job_prefix(job_id)
    return sorted(p for p in folder.rglob("*") if p.is_file()) if folder.exists() else []


def test_cancel_of_a_queued_job_takes_it_off_the_queue_and_records_it_canceled(records, storage, settings, tmp_path):
    record = _queued(records, storage, settings, tmp_path)
    assert _on_queue(records, settings, record.id)

    after = lifecycle.cancel_job(records, settings, record)

    assert after is not None and after.state == JobState.canceled and after.cancel_requested
    assert after.log[-1]["message"] == "canceled while queued"
    assert not _on_queue(records, settings, record.id)
    assert _files(storage, record.id)  # cancel keeps the files; delete removes them


def test_cancel_of_a_running_job_only_flags_it_for_its_worker(records, storage, settings, tmp_path):
    record = _moved(records, _queued(records, storage, settings, tmp_path).id, JobState.training)

    after = lifecycle.cancel_job(records, settings, record)

    assert after is not None and after.state == JobState.training and after.cancel_requested
    assert records.cancel_requested(record.id)


@pytest.mark.parametrize("state", [JobState.succeeded, JobState.failed, JobState.canceled])
def test_cancel_of_a_finished_job_is_refused_and_changes_nothing(records, storage, settings, tmp_path, state):
    record = _moved(records, _queued(records, storage, settings, tmp_path).id, state)

    with pytest.raises(AlreadyFinished, match=f"the job already {state.value}; nothing to cancel"):
        lifecycle.cancel_job(records, settings, record)

    after = records.get(record.id)
    assert after is not None and after.state == state and not after.cancel_requested and after.seq == record.seq


def test_cancel_answers_none_for_a_job_deleted_meanwhile(records, storage, settings, tmp_path):
    record = _moved(records, _queued(records, storage, settings, tmp_path).id, JobState.training)
    records.delete(record.id)

    assert lifecycle.cancel_job(records, settings, record) is None
    assert not records.exists(record.id)  # the cancel flag did not recreate it


def test_delete_of_a_finished_job_removes_its_record_rq_data_and_every_file(records, storage, settings, tmp_path):
    record = _moved(records, _queued(records, storage, settings, tmp_path).id, JobState.succeeded)
    assert len(_files(storage, record.id)) == 2

    lifecycle.delete_job(records, storage, record)

    assert records.get(record.id) is None
    assert _files(storage, record.id) == []
    assert Job.exists(record.id, connection=records.conn) is False


def test_delete_of_a_queued_job_takes_it_off_the_queue_first(records, storage, settings, tmp_path):
    record = _queued(records, storage, settings, tmp_path)

    lifecycle.delete_job(records, storage, record)

    assert not _on_queue(records, settings, record.id)
    assert records.get(record.id) is None and _files(storage, record.id) == []


@pytest.mark.parametrize("state", [JobState.preparing, JobState.training, JobState.synthesising])
def test_delete_of_a_running_job_is_refused_and_keeps_everything(records, storage, settings, tmp_path, state):
    record = _moved(records, _queued(records, storage, settings, tmp_path).id, state)

    with pytest.raises(StillRunning, match=f"the job is {state.value}; cancel it first, then delete it"):
        lifecycle.delete_job(records, storage, record)

    assert records.get(record.id) is not None and len(_files(storage, record.id)) == 2


def test_delete_of_a_queued_job_a_worker_just_started_is_refused_but_flags_it(records, storage, settings, tmp_path):
    record = _queued(records, storage, settings, tmp_path)
    Job.fetch(record.id, connection=records.conn).set_status(JobStatus.STARTED)  # a worker took it just now

    with pytest.raises(StillRunning, match="the job has just started; cancel it, then delete it"):
        lifecycle.delete_job(records, storage, record)

    after = records.get(record.id)
    assert after is not None and after.cancel_requested  # so the worker that took it stops
    assert len(_files(storage, record.id)) == 2


def test_every_refusal_is_a_lifecycle_refusal_naming_the_job_and_its_state():
    for exc in (AlreadyFinished("j1", JobState.failed), StillRunning("j1", JobState.training)):
        assert isinstance(exc, LifecycleRefused) and exc.job_id == "j1" and str(exc)
