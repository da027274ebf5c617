"""Parameters are resolved once, at submission; the worker runs what the record stores,
and the engine's own resolve (kept for the CLI) changes nothing of it."""

from __future__ import annotations

import shutil
import uuid

import numpy as np
import pytest

from harness.settings import fast_settings
from selfsample.io import write_scan
from selfsample.params import JobParams, Mode
from worker import scratch
from worker.job import JobRun
from worker.records import JobRecords
from worker.request import JobRequest
from worker.storage import LocalStorage
from worker.submission import create_job

ASKED = [
    *({"mode": mode} for mode in Mode),
    {"mode": "sparse", "chamfer": "squared", "edge_weight": 2},
    {"mode": "sharp", "even_density": True, "synthesis_factor": 1, "max_iterations": 50},
    {"mode": "denoise", "k": 12, "lr": 0.001, "post_filter_passes": 2},
]


@pytest.mark.parametrize("asked", ASKED, ids=lambda a: ",".join(f"{k}={v}" for k, v in a.items()))
def test_resolving_resolved_params_is_a_no_op(asked):
    once = JobParams.model_validate(asked).resolved()
    assert once.resolved() == once
    stored = JobParams.model_validate(once.model_dump(mode="json"))  # as the worker reads the record
    assert stored == once and stored.resolved() == once


@pytest.fixture
def settings(redis_server, tmp_path):
    tag = uuid.uuid4().hex[:8]
    return fast_settings(tmp_path, redis_server.url, redis_prefix=f"t{tag}", queue_name=f"q{tag}")


@pytest.fixture
def records(redis_server, settings) -> JobRecords:
    return JobRecords(redis_server.client(), settings.redis_prefix)


def _submit(records, settings, tmp_path, params: JobRequest):
    scan = tmp_path / "scan.ply"
    write_scan(scan, np.random.default_rng(0).random((500, 3)))
    return create_job(
        records.conn,
        records,
        LocalStorage(settings.storage_url),
        settings,
        job_id=uuid.uuid4().hex,
        input_path=scan,
        fmt="ply",
        params=params,
        input_info={"filename": scan.name},
    )


def test_submission_stores_the_clients_params_and_the_resolved_ones(records, settings, tmp_path):
    params = JobRequest(mode="sparse", max_iterations=40)
    record = _submit(records, settings, tmp_path, params)
    stored = records.get(record.id)
    assert stored is not None
    assert stored.params == params.model_dump(mode="json")  # what the API shows is what was sent
    assert stored.params["k"] is None
    assert stored.resolved_params == params.engine_params().resolved().model_dump(mode="json")
    assert stored.resolved_params["k"] is not None and stored.resolved_params["even_density"] is True


def _loaded_params(records, settings, job_id) -> JobParams:
    run = JobRun(job_id, records, LocalStorage(settings.storage_url), settings)
    try:
        record = records.get(job_id)
        assert record is not None
        return run._load(record)[1]
    finally:
        shutil.rmtree(run.work_dir, ignore_errors=True)
        scratch.release(run._scratch_lock)


def test_the_worker_runs_the_stored_resolved_params(records, settings, tmp_path):
    record = _submit(records, settings, tmp_path, JobRequest(mode="sharp"))
    records.update(record.id, resolved_params={**record.resolved_params, "k": 7})  # what the record says wins
    params = _loaded_params(records, settings, record.id)
    assert params.k == 7 and params.chamfer == "plane"
    assert params.device == "cpu"  # the worker's device setting still fills in "auto"


def test_a_record_without_resolved_params_runs_its_params(records, settings, tmp_path):
    record = _submit(records, settings, tmp_path, JobRequest(mode="sharp", k=9))
    records.conn.hdel(records.key(record.id), "resolved_params")  # a job queued before they were stored
    assert records.get(record.id).resolved_params is None
    params = _loaded_params(records, settings, record.id)
    assert params.k == 9 and params.chamfer is None  # the engine resolves the rest, as before


def test_the_service_fields_stay_in_params_and_never_reach_the_engine(records, settings, tmp_path):
    asked = JobRequest(mode="sharp", k=11, label="station 3", callback_url="https://station.example/done")
    record = _submit(records, settings, tmp_path, asked)
    assert record.params["label"] == "station 3" and record.params["callback_url"] == "https://station.example/done"
    assert "label" not in record.resolved_params and "callback_url" not in record.resolved_params
    records.conn.hdel(records.key(record.id), "resolved_params")  # the worker falls back to params, as submitted
    params = _loaded_params(records, settings, record.id)
    assert type(params) is JobParams and params.k == 11
