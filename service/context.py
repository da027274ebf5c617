"""What every request handler needs, built once per app in its lifespan."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from fastapi import Request
from redis import Redis
from redis.asyncio import Redis as AsyncRedis

from worker.records import JobRecords
from worker.settings import Settings
from worker.storage import Storage

from service.metrics import Metrics


@dataclass
class Services:
    settings: Settings
    redis: Redis
    aredis: AsyncRedis  # for the event streams: they wait on Redis without holding a thread
    records: JobRecords
    storage: Storage
    metrics: Metrics

    @property
    def staging_dir(self) -> Path:
        """Where uploads land while they are checked (local to the API process)."""
        return Path(self.settings.work_dir).expanduser().resolve() / "uploads"


def services(request: Request) -> Services:
    return request.app.state.services
