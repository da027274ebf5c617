"""What every request handler needs, built once per app in its lifespan.

A route takes it as a parameter, ``svc: ServicesDep``: FastAPI resolves the
dependency (once per request, shared with other dependencies that ask).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

from fastapi import Depends, Request
from redis import Redis
from redis.asyncio import Redis as AsyncRedis

from service.metrics import Metrics
from worker.records import JobRecords
from worker.settings import Settings
from worker.storage import Storage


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


async def services(request: Request) -> Services:
    """The app's services (``app.state.services``, set by :func:`service.app.create_app`);
    ``async`` so that FastAPI calls it on the event loop, not through its thread pool."""
    return request.app.state.services


ServicesDep = Annotated[Services, Depends(services)]
"""A route parameter that receives the app's :class:`Services`."""
