"""Workers that die mid-training lose no job: it is re-queued and resumed from its checkpoint.

Real ``rq worker`` processes, killed with SIGKILL, against a real redis-server;
the liveness timings are the test settings' (seconds, not RQ's minutes).
"""

from __future__ import annotations

import os
import signal
import time
import uuid
from pathlib import Path

import pytest
from redis import Redis

from harness.jobs import LONG_JOB, TINY_JOB
from harness.shapes import write_cube
from harness.waiting import wait_until
from worker.keys import CHECKPOINT, job_key
from worker.records import JobRecords, JobState
from worker.request import JobRequest
from worker.storage import open_storage
from worker.submission import create_job

pytestmark = pytest.mark.slow

RESUMABLE = {**TINY_JOB, "max_iterations": "40", "eval_interval": "5"}


@pytest.fixture(scope="module")
def stack(service_settings):
    conn = Redis.from_url(service_settings.redis_url)
    return conn, JobRecords(conn, service_settings.redis_prefix), open_storage(service_settings.storage_url)


def submit(stack, settings, tmp_path: Path, fields: dict) -> str:
    conn, records, storage = stack
    scan = write_cube(tmp_path / f"{uuid.uuid4().hex}.ply")
    job_id = uuid.uuid4().hex
    create_job(
        conn,
        records,
        storage,
        settings,
        job_id=job_id,
        input_path=scan,
        fmt="ply",
        params=JobRequest.model_validate(fields),
        input_info={"filename": scan.name, "points": 2000},
    )
    return job_id


def wait_for_checkpoint(stack, job_id: str, min_iteration: int = 10):
    """Until training is past ``min_iteration`` and a checkpoint reached the storage."""
    _, records, storage = stack

    def ready():
        record = records.get(job_id)
        it = (record.progress or {}).get("iteration", 0)
        return record.state == JobState.training and it >= min_iteration and storage.exists(job_key(job_id, CHECKPOINT))

    wait_until(ready, 120, interval=0.1, what="a stored checkpoint")


def wait_done(stack, job_id: str, timeout: float):
    _, records, _ = stack
    return wait_until(
        lambda: (r := records.get(job_id)) and r.state.terminal and r, timeout, what=f"job {job_id} to finish"
    )


def test_job_survives_kill_9_of_its_worker_mid_clean_up_and_resumes_from_checkpoint(
    stack, service_settings, workers, tmp_path
):
    first = workers.start()
    job_id = submit(stack, service_settings, tmp_path, RESUMABLE)
    wait_for_checkpoint(stack, job_id)
    assert first.horse_pids(), "the job should be running in a work horse"
    first.kill9()
    killed_at = time.monotonic()
    _leave_cleanup_locks(service_settings)  # as a worker killed mid-clean-up would

    workers.start()
    _, records, storage = stack
    wait_until(
        lambda: records.get(job_id).attempts >= 2,
        service_settings.abandoned_after() + 30,
        what="the abandoned job to start again",
    )
    detected_after = time.monotonic() - killed_at
    print(
        f"\nre-queued and restarted {detected_after:.1f} s after kill -9 "
        f"(bound: {service_settings.abandoned_after()} s + worker start)"
    )
    record = wait_done(stack, job_id, 120)

    assert record.state == JobState.succeeded, record.error
    assert detected_after <= service_settings.abandoned_after() + 15
    assert record.attempts == 2
    assert record.resumed_from is not None and record.resumed_from >= 5
    assert record.result["resumed_from"] == record.resumed_from
    assert record.result["iterations"] == 40
    messages = " ".join(e["message"] or "" for e in record.log)
    assert "stopped sending heartbeats" in messages and "re-queued" in messages
    assert "resuming from the last stored checkpoint" in messages
    assert not storage.exists(job_key(job_id, CHECKPOINT))  # cleaned up after success


def _leave_cleanup_locks(settings) -> None:
    """The locks RQ holds while a worker cleans the queue's registries (899 s and 300 s)."""
    from worker import queue as jobqueue

    queue = jobqueue.get_queue(Redis.from_url(settings.redis_url), settings)
    for key in (queue.registry_cleaning_key, queue.started_job_registry.cleanup_lock_key):
        queue.connection.set(key, 1, ex=899)


def test_killed_job_process_is_retried_at_once_by_its_live_worker(stack, service_settings, workers, tmp_path):
    """The OOM-killer case: only the horse dies; the parent notices without waiting for heartbeats."""
    worker = workers.started[-1] if workers.started and workers.started[-1].proc.poll() is None else workers.start()
    job_id = submit(stack, service_settings, tmp_path, RESUMABLE)
    wait_for_checkpoint(stack, job_id)
    horses = worker.horse_pids()
    assert horses
    for pid in horses:
        os.kill(pid, signal.SIGKILL)
    record = wait_done(stack, job_id, 120)
    assert record.state == JobState.succeeded, record.error
    assert record.attempts == 2 and record.resumed_from >= 5
    assert "was killed" in " ".join(e["message"] or "" for e in record.log)


def test_orphaned_job_process_steps_aside_when_a_new_attempt_takes_over(stack, service_settings, workers, tmp_path):
    """Only the worker parent dies: its job process, in its own process group, runs on
    without heartbeats. Once the job is re-queued and restarted, the orphan must stop
    rather than race the new attempt."""
    for w in workers.started:
        w.stop()
    parent = workers.start()
    job_id = submit(stack, service_settings, tmp_path, {**LONG_JOB, "eval_interval": "5"})
    wait_for_checkpoint(stack, job_id)
    orphan = parent.horse_pids()[0]
    parent.proc.kill()
    parent.proc.wait(10)
    workers.start()
    _, records, _ = stack
    wait_until(
        lambda: records.get(job_id).attempts >= 2, service_settings.abandoned_after() + 30, what="the second attempt"
    )
    wait_until(lambda: not _alive(orphan), 30, what="the orphaned job process to stop")
    record = records.get(job_id)
    assert record.attempts == 2 and not record.cancel_requested and not record.state.terminal
    records.request_cancel(job_id)  # end the (long) second attempt
    assert wait_done(stack, job_id, 60).state == JobState.canceled


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_worker_parent_never_loads_torch(stack, service_settings, workers, tmp_path):
    """Torch lives only in the job process: a parent that loaded it deadlocks forks (OpenMP)."""
    worker = next(w for w in reversed(workers.started) if w.proc.poll() is None)
    job_id = submit(stack, service_settings, tmp_path, {**LONG_JOB, "eval_interval": "5"})
    wait_for_checkpoint(stack, job_id, min_iteration=1)
    horse = worker.horse_pids()[0]
    maps = Path(f"/proc/{worker.proc.pid}/maps").read_text()
    horse_maps = Path(f"/proc/{horse}/maps").read_text()
    assert "libtorch" in horse_maps
    assert "libtorch" not in maps
    stack[1].request_cancel(job_id)
    assert wait_done(stack, job_id, 60).state == JobState.canceled


def test_job_past_the_timeout_fails_with_a_reason(service_settings, tmp_path_factory, redis_server):
    """The settings' job_timeout applies (not RQ's 180 s), and the record says what happened."""
    from harness.settings import fast_settings
    from harness.workers import WorkerFactory

    settings = fast_settings(
        tmp_path_factory.mktemp("timeout"), redis_server.url, job_timeout=4, queue_name="short", max_retries=0
    )
    conn = Redis.from_url(settings.redis_url)
    stack = (conn, JobRecords(conn, settings.redis_prefix), open_storage(settings.storage_url))
    factory = WorkerFactory(settings, tmp_path_factory.mktemp("timeout-workers"))
    try:
        factory.start()
        job_id = submit(
            stack,
            settings,
            tmp_path_factory.mktemp("scan"),
            LONG_JOB,
        )
        from rq.job import Job

        assert Job.fetch(job_id, connection=conn).timeout == 4
        record = wait_done(stack, job_id, 90)
    finally:
        factory.stop_all()
    assert record.state == JobState.failed
    assert "limit of 4 s" in record.error
