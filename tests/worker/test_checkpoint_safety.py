"""A checkpoint planted in the storage cannot run code on a worker: a real ``rq worker`` refuses it.

Whoever can write the object store could swap a job's checkpoint for a pickle
that runs a command when loaded. The job is submitted with no worker running,
the storage's checkpoint replaced by such a pickle, then a worker started: the
job must fail with a clear reason and the command must not have run. The
engine-level refusal is pinned in ``tests/engine/test_train.py``.
"""

from __future__ import annotations

import os
import pickle
import uuid

import pytest
from redis import Redis

from harness.jobs import TINY_JOB
from harness.shapes import write_cube
from harness.waiting import wait_until
from worker.keys import CHECKPOINT, job_key
from worker.records import JobRecords, JobState
from worker.request import JobRequest
from worker.storage import open_storage
from worker.submission import create_job

pytestmark = pytest.mark.slow


class RunsCode:
    """Unpickling it touches ``marker``: the stand-in for any command an attacker would run."""

    def __init__(self, marker) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_a_planted_checkpoint_fails_the_job_with_a_reason_and_runs_nothing(service_settings, workers, tmp_path):
    conn = Redis.from_url(service_settings.redis_url)
    records = JobRecords(conn, service_settings.redis_prefix)
    storage = open_storage(service_settings.storage_url)
    scan = write_cube(tmp_path / "cube.ply")
    job_id = uuid.uuid4().hex
    create_job(
        conn,
        records,
        storage,
        service_settings,
        job_id=job_id,
        input_path=scan,
        fmt="ply",
        params=JobRequest.model_validate(TINY_JOB),
        input_info={"filename": scan.name, "points": 2000},
    )
    marker, planted = tmp_path / "ran", tmp_path / "checkpoint.pt"
    planted.write_bytes(pickle.dumps({"fingerprint": {}, "model": RunsCode(marker)}, protocol=2))
    storage.put_file(job_key(job_id, CHECKPOINT), planted)

    workers.start()
    record = wait_until(lambda: (r := records.get(job_id)) and r.state.terminal and r, 120, what="the job to end")
    assert record.state == JobState.failed, record
    assert "stored checkpoint was refused" in record.error and "could run code" in record.error
    assert not marker.exists(), "the planted checkpoint ran its command on the worker"
