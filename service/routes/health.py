"""Liveness, readiness, metrics and server limits.

``/healthz`` answers while the process runs (a restart is the only cure when
it does not). ``/readyz`` says whether sending work here makes sense now:
Redis answers, the storage takes a write, and how many workers listen; it
is 503 when Redis or the storage is down, so a load balancer stops routing
uploads to a replica that would lose them. No workers is reported but not a
failure: jobs queue up and run once a worker starts.
"""

from __future__ import annotations

from fastapi import APIRouter, Depends, Response
from fastapi.responses import JSONResponse, PlainTextResponse
from prometheus_client import CONTENT_TYPE_LATEST

import selfsample
from selfsample.io import FORMATS
from service.auth import require_api_key
from service.context import ServicesDep
from service.schemas import AUTH, Info, Ready
from worker import queue as jobqueue
from worker.storage import probe_writable

router = APIRouter(tags=["health"])


@router.get("/healthz")
def healthz() -> dict[str, str]:
    """The process is up."""
    return {"status": "ok"}


@router.get("/readyz", response_model=Ready, responses={503: {"model": Ready}})
def readyz(svc: ServicesDep) -> JSONResponse:
    """Redis reachable, storage writable, live workers counted."""
    problems: list[str] = []
    redis_ok = storage_ok = False
    workers = 0
    queued = None
    try:
        svc.redis.ping()
        redis_ok = True
        workers = jobqueue.live_workers(svc.redis, svc.settings)
        queued = jobqueue.queued_count(svc.redis, svc.settings)
    except Exception as exc:
        problems.append(f"redis: {exc}")
    try:
        probe_writable(svc.storage)
        storage_ok = True
    except Exception as exc:
        problems.append(f"storage: {exc}")
    if redis_ok and workers == 0:
        problems.append("no live workers: jobs will wait in the queue")
    ready = redis_ok and storage_ok
    body = Ready(ready=ready, redis=redis_ok, storage=storage_ok, workers=workers, queued=queued, problems=problems)
    return JSONResponse(body.model_dump(), status_code=200 if ready else 503)


@router.get("/metrics", response_class=PlainTextResponse)
def metrics(svc: ServicesDep) -> Response:
    """Prometheus exposition format."""
    return Response(svc.metrics.render(), media_type=CONTENT_TYPE_LATEST)


@router.get(
    "/v1/info",
    response_model=Info,
    dependencies=[Depends(require_api_key)],
    tags=["jobs"],
    responses=AUTH,
)
def info(svc: ServicesDep) -> Info:
    """This server's limits, so a client can check an upload before sending it."""
    s = svc.settings
    return Info(
        version=selfsample.__version__,
        auth=s.auth_enabled,
        max_upload_bytes=s.max_upload_bytes,
        max_points=s.max_points,
        max_output_points=s.max_output_points,
        job_timeout=s.job_timeout,
        formats=list(FORMATS),
    )
