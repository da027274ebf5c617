"""Job records in a real redis-server: states only move forward, deleted jobs stay deleted."""

from __future__ import annotations

import time
import uuid

import pytest

from worker.idempotency import IdempotencyKeys
from worker.records import ACTIVE_STATES, JobRecords, JobState
from worker.slots import Slots


@pytest.fixture
def records(redis_server) -> JobRecords:
    return JobRecords(redis_server.client(), prefix=f"t{uuid.uuid4().hex[:8]}")


def _new(records: JobRecords, **kwargs) -> str:
    job_id = uuid.uuid4().hex
    records.create(job_id, params={"mode": "sharp"}, input={"points": 10}, **kwargs)
    return job_id


def test_created_record_reads_back_queued_with_its_fields(records):
    job_id = _new(records, label="scan 1", fingerprint="abc")
    record = records.get(job_id)
    assert record.state == JobState.queued
    assert record.params == {"mode": "sharp"} and record.input == {"points": 10}
    assert record.label == "scan 1" and record.fingerprint == "abc"
    assert record.log[0]["message"] == "submitted"


def test_terminal_state_is_never_left(records):
    job_id = _new(records)
    assert records.transition(job_id, JobState.canceled, allowed_from={JobState.queued})
    assert records.transition(job_id, JobState.training, allowed_from=ACTIVE_STATES) is None
    assert records.get(job_id).state == JobState.canceled
    assert records.get(job_id).finished_at is not None


def test_updates_never_recreate_a_deleted_record(records):
    job_id = _new(records)
    records.delete(job_id)
    assert records.update(job_id, progress={"iteration": 5}) is False
    assert records.transition(job_id, JobState.training, allowed_from=ACTIVE_STATES) is None
    assert records.get(job_id) is None
    assert not records.conn.exists(records.key(job_id))


def test_every_write_bumps_seq(records):
    job_id = _new(records)
    seqs = [records.seq(job_id)]
    records.update(job_id, progress={"iteration": 1})
    seqs.append(records.seq(job_id))
    records.transition(job_id, JobState.preparing, allowed_from=ACTIVE_STATES)
    seqs.append(records.seq(job_id))
    assert seqs == sorted(set(seqs))


def test_list_is_newest_first_filtered_by_state_and_paged(records):
    ids = []
    for _ in range(5):
        ids.append(_new(records))
        time.sleep(0.002)
    records.transition(ids[1], JobState.training, allowed_from=ACTIVE_STATES)
    records.transition(ids[3], JobState.failed, allowed_from=ACTIVE_STATES, error="x")
    page, total = records.list(limit=2)
    assert total == 5 and [r.id for r in page] == [ids[4], ids[3]]
    page, _ = records.list(offset=4, limit=2)
    assert [r.id for r in page] == [ids[0]]
    queued, total = records.list([JobState.queued])
    assert total == 3 and {r.id for r in queued} == {ids[0], ids[2], ids[4]}
    both, total = records.list([JobState.training, JobState.failed])
    assert total == 2 and [r.id for r in both] == [ids[3], ids[1]]
    assert records.count_by_state()["queued"] == 3


def test_idempotency_key_binds_once_per_caller(records):
    keys = IdempotencyKeys(records)
    assert keys.claim("key-a", "k1", "job1", ttl=60) is None
    assert keys.claim("key-a", "k1", "job2", ttl=60) == "job1"
    assert keys.claim("key-b", "k1", "job3", ttl=60) is None  # another station
    keys.release("key-a", "k1", "job1")
    assert keys.claim("key-a", "k1", "job4", ttl=60) is None


def test_slots_admit_up_to_the_limit_and_free_when_a_job_finishes_or_is_deleted(records):
    slots = Slots(records)
    done, deleted = _new(records, owner="key-a"), _new(records, owner="key-a")
    assert slots.reserve("key-a", done, 2) and slots.reserve("key-a", deleted, 2)
    assert not slots.reserve("key-a", "job3", 2)
    assert slots.reserve("key-b", "job3", 2)  # another station's slots are its own
    records.transition(done, JobState.succeeded, allowed_from=ACTIVE_STATES)
    assert slots.reserve("key-a", "job4", 2)
    assert not slots.reserve("key-a", "job5", 2)
    records.delete(deleted)
    assert slots.reserve("key-a", "job5", 2)


def test_records_have_no_ttl(records):
    job_id = _new(records)
    assert records.conn.ttl(records.key(job_id)) == -1


def test_list_narrows_to_one_owner_with_its_own_totals_filters_and_pages(records):
    mine = []
    for i in range(6):
        job_id = _new(records, owner="key-a" if i % 2 == 0 else "key-b")
        if i % 2 == 0:
            mine.append(job_id)
        time.sleep(0.002)
    records.transition(mine[1], JobState.failed, allowed_from=ACTIVE_STATES, error="x")
    page, total = records.list(owner="key-a", limit=2)
    assert total == 3 and [r.id for r in page] == [mine[2], mine[1]]
    page, _ = records.list(owner="key-a", offset=2, limit=2)
    assert [r.id for r in page] == [mine[0]]
    queued, total = records.list([JobState.queued], owner="key-a")
    assert total == 2 and [r.id for r in queued] == [mine[2], mine[0]]
    either, total = records.list([JobState.queued, JobState.failed], owner="key-a")
    assert total == 3 and all(r.owner == "key-a" for r in either)
    assert records.list(owner="key-c") == ([], 0)
    assert records.list()[1] == 6
    records.delete(mine[0])
    assert records.list(owner="key-a")[1] == 2


def test_owner_index_is_built_once_for_records_from_before_it(records):
    old = _new(records, owner="key-a")
    records.conn.delete(records.owner_key("key-a"))  # as a Redis written before the index existed
    assert records.list(owner="key-a")[1] == 0
    assert records.index_owners() == 1
    page, total = records.list(owner="key-a")
    assert total == 1 and page[0].id == old
    assert records.index_owners() == 0, "a second start does not scan again"
