"""Settings from SELFSAMPLE_* variables, and the worker class that turns them into RQ timings."""

from __future__ import annotations

import pytest
from pydantic import ValidationError
from rq import defaults
from rq.job import Job

from worker.settings import Settings


def test_settings_read_the_environment_with_comma_separated_keys(monkeypatch):
    monkeypatch.setenv("SELFSAMPLE_API_KEYS", "alpha, beta,,gamma ")
    monkeypatch.setenv("SELFSAMPLE_JOB_TIMEOUT", "7200")
    monkeypatch.setenv("SELFSAMPLE_REDIS_URL", "redis://example:6380/2")
    s = Settings()
    assert s.api_keys == ["alpha", "beta", "gamma"] and s.auth_enabled
    assert s.job_timeout == 7200 and s.redis_url == "redis://example:6380/2"


def test_admin_keys_are_keys_too_and_enable_auth_alone():
    s = Settings(admin_keys="op-1, op-2")
    assert s.admin_keys == ["op-1", "op-2"] and s.api_keys == [] and s.auth_enabled


@pytest.mark.parametrize("bad", ["-1", "-0.5", "nan", "inf", "a week"])
def test_negative_or_non_finite_retention_is_refused_naming_the_setting(bad):
    with pytest.raises(ValidationError, match="retention_days"):
        Settings(retention_days=bad)


def test_retention_defaults_to_seven_days_and_zero_means_off():
    assert Settings().retention_days == 7
    assert Settings(retention_days="0").retention_days == 0
    assert Settings(retention_days="0.25").retention_days == 0.25


def test_to_env_round_trips(monkeypatch, tmp_path):
    original = Settings(
        api_keys="k1,k2",
        admin_keys="op",
        redis_url="redis://h:1/0",
        work_dir=tmp_path,
        allow_anonymous=True,
        retention_days=0.5,
    )
    for name, value in original.to_env().items():
        monkeypatch.setenv(name, value)
    assert Settings() == original


def test_worker_class_bounds_abandoned_job_detection_by_the_settings(redis_server, monkeypatch):
    from worker.rqworker import Worker
    from worker.settings import get_settings

    monkeypatch.setenv("SELFSAMPLE_JOB_MONITORING_INTERVAL", "4")
    monkeypatch.setenv("SELFSAMPLE_ABANDONED_GRACE", "6")
    monkeypatch.setenv("SELFSAMPLE_MAINTENANCE_INTERVAL", "9")
    get_settings.cache_clear()
    try:
        conn = redis_server.client()
        # what `rq worker` passes when no flags are given: RQ's defaults
        w = Worker(
            ["q"],
            connection=conn,
            worker_ttl=defaults.DEFAULT_WORKER_TTL,
            maintenance_interval=defaults.DEFAULT_MAINTENANCE_TASK_INTERVAL,
            job_monitoring_interval=defaults.DEFAULT_JOB_MONITORING_INTERVAL,
        )
        assert (w.job_monitoring_interval, w.maintenance_interval, w.worker_ttl) == (4, 9, 24)
        assert w.dequeue_timeout == 9  # an idle worker sweeps every maintenance interval
        job = Job.create("worker.job.run_job", args=("x",), connection=conn, timeout=3600)
        assert w.get_heartbeat_ttl(job) == 4 + 6  # RQ's own: interval + 60
        explicit = Worker(["q"], connection=conn, maintenance_interval=120)
        assert explicit.maintenance_interval == 120  # a flag on the command line wins
    finally:
        get_settings.cache_clear()
