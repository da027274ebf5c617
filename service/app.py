"""The FastAPI application: ``create_app(settings)`` wires settings, Redis, storage, routes.

The app holds no job state of its own (records live in Redis, files in the
storage), so any number of API processes can serve the same queue. Errors
leave as problem details (:mod:`service.problems`) with a ``detail`` a person
can read: a 4xx says what to fix, a lost Redis or storage is a 503 saying
which, and nothing else ever shows a traceback (the log has it).
"""

from __future__ import annotations

import logging
import re
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI, Request, Response
from fastapi.middleware.cors import CORSMiddleware
from redis import Redis
from redis.asyncio import Redis as AsyncRedis
from redis.exceptions import ConnectionError as RedisConnectionError
from redis.exceptions import TimeoutError as RedisTimeoutError

import selfsample
from service import problems
from service.context import Services
from service.metrics import Metrics, MetricsMiddleware
from service.problems import problem
from service.routes import health, jobs
from service.security_headers import SecurityHeadersMiddleware
from service.uploads import sweep_stale_uploads
from worker import queue as jobqueue
from worker import webhooks
from worker.records import JobRecords
from worker.settings import Settings, get_settings
from worker.storage import StorageError, StorageFull, open_storage

log = logging.getLogger("selfsample.service")

DESCRIPTION = """
Consolidates 3D point-cloud scans with *Self-Sampling for Neural Point Cloud
Consolidation* (Metzer et al., 2021). POST a scan to `/v1/jobs`, follow the
job at `/v1/jobs/{id}` (or its `/events` stream), download `/result`.
Send the API key in the `X-API-Key` header.

Every error answers with a problem (RFC 9457, `application/problem+json`):
`detail` says what went wrong in one readable line, and a validation error
also lists each invalid field in `errors`.
"""


class ConfigError(RuntimeError):
    """The settings cannot run an API (the message says which variable to set)."""


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or get_settings()
    if not settings.redis_url:
        raise ConfigError("SELFSAMPLE_REDIS_URL is not set (or run `selfsample serve`, which embeds a Redis)")
    if not settings.auth_enabled and not settings.allow_anonymous:
        raise ConfigError(
            "no API keys: set SELFSAMPLE_API_KEYS=key1,key2 (or SELFSAMPLE_ALLOW_ANONYMOUS=true "
            "for a single machine nobody else can reach)"
        )
    svc = _services(settings, settings.redis_url)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        if not settings.auth_enabled:
            log.warning("API keys are OFF: anyone who can reach this port can submit and delete jobs")
        removed = sweep_stale_uploads(svc.staging_dir)
        if removed:
            log.warning("removed %d half-received upload(s) left by an API process that died", removed)
        _index_owners(svc)
        stop_drainer = None
        if settings.webhook_allowed_hosts:  # the API drains the webhook outbox too: a notice waits for no worker
            _, stop_drainer = webhooks.start_drainer(svc.records, settings)
        yield
        if stop_drainer is not None:
            stop_drainer.set()
        await svc.aredis.aclose()
        svc.redis.close()

    app = problems.ProblemApp(
        title="selfsample",
        version=selfsample.__version__,
        description=DESCRIPTION,
        lifespan=lifespan,
        docs_url=None,  # served from local files by service/api_docs.py, not a CDN
        redoc_url=None,
    )
    app.state.settings = settings
    app.state.services = svc
    app.add_middleware(SecurityHeadersMiddleware)
    app.add_middleware(MetricsMiddleware, metrics=svc.metrics)
    _allow_origins(app, settings.cors_origins)
    app.include_router(health.router)
    app.include_router(jobs.router)
    app.add_exception_handler(RedisConnectionError, _redis_down)
    app.add_exception_handler(RedisTimeoutError, _redis_down)
    app.add_exception_handler(StorageError, _storage_failed)
    app.add_exception_handler(StorageFull, _storage_full)
    _handle_s3_errors(app)
    app.add_exception_handler(405, _method_not_allowed)
    app.add_exception_handler(Exception, _unexpected)
    _mount_dashboard(app)
    return app


def _allow_origins(app: FastAPI, origins: list[str]) -> None:
    """CORS only for the origins the settings name: by default a page on another site
    cannot read this API's answers, even with a user's key."""
    if not origins:
        return
    app.add_middleware(
        CORSMiddleware,
        allow_origins=origins,
        allow_methods=["GET", "POST", "DELETE"],
        allow_headers=["X-API-Key", "Idempotency-Key", "Last-Event-ID", "Content-Type"],
        expose_headers=["Location", "Retry-After", "Idempotent-Replayed"],
    )


def _services(settings: Settings, redis_url: str) -> Services:
    conn = Redis.from_url(redis_url, health_check_interval=30, socket_timeout=10)
    records = JobRecords(conn, settings.redis_prefix)
    metrics = Metrics()
    metrics.watch_queue(
        lambda: (
            records.count_by_state(),
            jobqueue.queued_count(conn, settings),
            jobqueue.live_workers(conn, settings),
        )
    )
    return Services(
        settings=settings,
        redis=conn,
        aredis=AsyncRedis.from_url(redis_url, health_check_interval=30),
        records=records,
        storage=open_storage(settings.storage_url),
        metrics=metrics,
    )


def _index_owners(svc: Services) -> None:
    """Index the jobs of a Redis from before per-owner lists (once; a no-op after)."""
    try:
        indexed = svc.records.index_owners()
    except (RedisConnectionError, RedisTimeoutError) as exc:
        log.warning("could not check the per-owner job index (Redis unreachable: %s); next start retries", exc)
        return
    if indexed:
        log.info("indexed %d existing job(s) by owner", indexed)


def _mount_dashboard(app: FastAPI) -> None:
    """The operators' dashboard, its preview route and the API docs pages (whose files
    the dashboard's ``/static`` serves)."""
    from service.api_docs import mount_api_docs
    from service.dashboard import mount_dashboard
    from service.routes import preview

    app.include_router(preview.router)
    mount_dashboard(app)
    mount_api_docs(app)


def _handle_s3_errors(app: FastAPI) -> None:
    # worker.storage_s3 always imports: boto3, the optional extra, is loaded
    # only when an s3:// storage is opened.
    from worker.storage_s3 import S3StorageError

    app.add_exception_handler(S3StorageError, _storage_failed)


async def _redis_down(request: Request, exc: Exception) -> Response:
    log.error("Redis unreachable: %s", exc)
    return problem(503, "the job database (Redis) is unreachable; try again shortly")


async def _storage_failed(request: Request, exc: Exception) -> Response:
    log.error("storage failed: %s", exc)
    return problem(503, f"the file storage failed: {exc}")


async def _storage_full(request: Request, exc: Exception) -> Response:
    log.error("storage full: %s", exc)
    return problem(507, f"{exc}; nothing was queued, try again later")


async def _method_not_allowed(request: Request, exc: Exception) -> Response:
    """405 whose Allow header lists every method of the path, from the OpenAPI paths:
    Starlette names only the methods of the first route that matched the path."""
    allowed: set[str] = set()
    for template, operations in request.app.openapi()["paths"].items():
        pattern = re.sub(r"\\\{[^}]+\\\}", "[^/]+", re.escape(template))
        if re.fullmatch(pattern, request.url.path):
            allowed |= {m.upper() for m in operations}
    methods = ", ".join(sorted(allowed))
    headers = {"Allow": methods} if allowed else getattr(exc, "headers", None)
    allow = f" (this path allows {methods})" if allowed else ""
    return problem(405, f"{request.method} is not allowed here{allow}", headers=headers)


async def _unexpected(request: Request, exc: Exception) -> Response:
    log.exception("unhandled error on %s %s", request.method, request.url.path)
    return problem(500, "internal server error; the server log has the details")
