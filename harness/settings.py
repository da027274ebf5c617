"""Settings for tests and benchmarks, and the environment that hands them to a subprocess."""

from __future__ import annotations

import os
from pathlib import Path

from harness import REPO


def fast_settings(tmp: Path, redis_url: str, **overrides):
    """Settings with tiny liveness timings, so faults are noticed in seconds."""
    from worker.settings import Settings

    values = dict(
        redis_url=redis_url,
        storage_url=str(tmp / "storage"),
        work_dir=str(tmp / "work"),
        data_dir=str(tmp / "data"),
        api_keys="test-key",
        max_upload_bytes=4 * 1024 * 1024,
        job_timeout=600,
        checkpoint_interval=5,
        checkpoint_sync_seconds=0,
        progress_interval=0.1,
        cancel_poll_seconds=0.1,
        job_monitoring_interval=1,
        abandoned_grace=3,
        maintenance_interval=2,
        max_retries=2,
        device="cpu",
    )
    values.update(overrides)
    return Settings(**values)


def subprocess_env(settings) -> dict[str, str]:
    """This process's environment with ``settings`` as SELFSAMPLE_* variables (and no others),
    the repository on PYTHONPATH, and one OpenMP thread per job."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("SELFSAMPLE_")}
    env.update(settings.to_env())
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")])
    env["OMP_NUM_THREADS"] = "1"  # two shared cores: keep each job to one
    return env
