"""JobReporter: the engine's callbacks reach Redis and storage throttled, never per iteration.

A real redis-server and a real LocalStorage; time is a clock the test advances,
so the throttling is checked exactly rather than with sleeps.
"""

from __future__ import annotations

import time
import uuid

import pytest
from rq.timeouts import JobTimeoutException, UnixSignalDeathPenalty

from harness.settings import fast_settings
from selfsample.events import ProgressEvent, Stage, StopReason, training_progress
from worker.progress import JobReporter, progress_dict
from worker.records import JobRecords, JobState
from worker.storage import LocalStorage


class Clock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


@pytest.fixture
def setup(redis_server, tmp_path):
    settings = fast_settings(
        tmp_path, redis_server.url, progress_interval=1.0, cancel_poll_seconds=0.5, checkpoint_sync_seconds=10.0
    )
    records = JobRecords(redis_server.client(), prefix=f"t{uuid.uuid4().hex[:8]}")
    job_id = uuid.uuid4().hex
    records.create(job_id, params={}, input={})
    records.transition(job_id, JobState.preparing, allowed_from={JobState.queued})
    storage = LocalStorage(tmp_path / "storage")
    clock = Clock()
    ckpt = tmp_path / "work" / "checkpoint.pt"
    ckpt.parent.mkdir(parents=True)
    reporter = JobReporter(
        records,
        job_id,
        storage,
        settings,
        checkpoint_path=ckpt,
        checkpoint_key=f"jobs/{job_id}/checkpoint.pt",
        clock=clock,
    )
    return reporter, records, job_id, storage, clock, ckpt


def _train(i: int) -> ProgressEvent:
    return ProgressEvent(stage=Stage.training, iteration=i, max_iterations=100, loss=0.5)


def test_progress_writes_are_throttled_but_stage_changes_go_through(setup):
    reporter, records, job_id, _, clock, _ = setup
    reporter(_train(1))  # stage change: written at once
    assert records.get(job_id).state == JobState.training
    seq = records.seq(job_id)
    for i in range(2, 50):  # 48 events within the same second: no writes
        clock.now += 0.01
        reporter(_train(i))
    assert records.seq(job_id) == seq
    clock.now += 1.0
    reporter(_train(50))
    record = records.get(job_id)
    assert record.seq == seq + 1 and record.progress["iteration"] == 50
    assert record.progress["fraction"] == 0.5


def test_cancel_flag_is_read_at_most_every_poll_interval(setup):
    reporter, records, job_id, _, clock, _ = setup
    assert reporter.should_stop() is False
    records.request_cancel(job_id)
    assert reporter.should_stop() is False  # cached until the poll interval passes
    clock.now += 0.6
    assert reporter.should_stop() is True


def test_deleted_job_stops_the_training(setup):
    reporter, records, job_id, _, clock, _ = setup
    records.delete(job_id)
    clock.now += 5
    reporter(_train(3))
    assert reporter.should_stop() is True
    assert records.get(job_id) is None


def test_new_checkpoints_are_uploaded_when_they_change_and_before_synthesis(setup):
    reporter, _, job_id, storage, clock, ckpt = setup
    key = f"jobs/{job_id}/checkpoint.pt"
    reporter(_train(1))
    assert not storage.exists(key)  # nothing written by the engine yet
    ckpt.write_bytes(b"iteration 5")
    clock.now += 0.1
    reporter(_train(5))
    assert storage.path(key).read_bytes() == b"iteration 5"
    ckpt.write_bytes(b"iteration 10")
    import os

    os.utime(ckpt, ns=(1, 2))  # a different mtime, like a rewrite
    clock.now += 1
    reporter(_train(10))
    assert storage.path(key).read_bytes() == b"iteration 5"  # within checkpoint_sync_seconds
    reporter(ProgressEvent(stage=Stage.synthesising, iteration=10, stop_reason=StopReason.converged))
    assert storage.path(key).read_bytes() == b"iteration 10"  # forced before synthesis


def test_the_stored_share_is_the_time_share_when_the_budget_binds(setup):
    """230 s into a 300 s budget at 14 of 20000 iterations reads 77%, not 0.07%."""
    reporter, records, job_id, _, _, _ = setup
    fraction, remaining = training_progress(14, 20000, 230.0, 300.0, 230.0 / 14)
    reporter(
        ProgressEvent(
            stage=Stage.training,
            iteration=14,
            max_iterations=20000,
            elapsed=230.0,
            remaining=remaining,
            time_budget=300.0,
            fraction=fraction,
        )
    )
    progress = records.get(job_id).progress
    assert progress["fraction"] == pytest.approx(230 / 300)
    assert progress["remaining"] == pytest.approx(70.0)
    assert progress["time_budget"] == 300.0


def test_an_event_without_a_share_gets_one_by_the_same_rule():
    event = ProgressEvent(stage=Stage.training, iteration=14, max_iterations=20000, elapsed=230.0, time_budget=300.0)
    assert progress_dict(event)["fraction"] == pytest.approx(230 / 300)
    assert progress_dict(ProgressEvent(stage=Stage.preparing))["fraction"] == 0.0


class SlowStorage(LocalStorage):
    """A store whose uploads take longer than the job may run."""

    def put_file(self, key, src_path) -> None:
        time.sleep(5)
        super().put_file(key, src_path)


def test_the_job_timeout_raised_during_a_checkpoint_upload_ends_the_job(setup, tmp_path):
    # A failing upload is logged and retried, but RQ's timeout (raised from
    # its alarm handler, here in the middle of the upload) must get through.
    reporter, *_, ckpt = setup
    ckpt.write_bytes(b"weights")
    reporter.storage = SlowStorage(tmp_path / "slow")
    started = time.monotonic()
    with pytest.raises(JobTimeoutException), UnixSignalDeathPenalty(1, JobTimeoutException, job_id="t"):
        reporter.sync_checkpoint(force=True)
    assert time.monotonic() - started < 4


def test_the_job_timeout_is_raised_at_the_next_stop_poll_when_rqs_alarm_was_lost(setup):
    reporter, _, _, _, clock, _ = setup
    assert reporter.should_stop() is False
    clock.now += reporter.settings.job_timeout - 1
    assert reporter.should_stop() is False
    clock.now += 2
    with pytest.raises(JobTimeoutException, match=f"limit of {reporter.settings.job_timeout} s"):
        reporter.should_stop()
