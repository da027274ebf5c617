"""Prometheus metrics at ``/metrics``: requests, uploads, and the queue as Redis sees it.

Each app gets its own registry (tests build many apps in one process). Job
counts per state, queue length and live workers are read from Redis at
scrape time by a collector, so every API replica reports the same, current
numbers instead of counts that drift with restarts.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterator

from prometheus_client import CollectorRegistry, Counter, Histogram, generate_latest
from prometheus_client.core import GaugeMetricFamily
from prometheus_client.registry import Collector
from starlette.types import ASGIApp, Message, Receive, Scope, Send

log = logging.getLogger(__name__)


class _QueueCollector(Collector):
    def __init__(self, read: Callable[[], tuple[dict[str, int], int, int]]) -> None:
        self.read = read

    def collect(self) -> Iterator[GaugeMetricFamily]:
        try:
            by_state, queued, workers = self.read()
        except Exception:  # Redis down: /readyz says so; the scrape still answers
            log.warning("metrics: could not read queue state from Redis")
            return
        jobs = GaugeMetricFamily("selfsample_jobs", "job records by state", labels=["state"])
        for state, n in by_state.items():
            jobs.add_metric([state], n)
        yield jobs
        yield GaugeMetricFamily("selfsample_queue_length", "jobs waiting in the RQ queue", value=queued)
        yield GaugeMetricFamily("selfsample_workers", "live RQ workers on the queue", value=workers)


class Metrics:
    """The app's registry and the instruments handlers update."""

    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        self.requests = Counter(
            "selfsample_http_requests", "HTTP requests", ["method", "route", "status"], registry=self.registry
        )
        self.latency = Histogram(
            "selfsample_http_request_seconds",
            "HTTP request latency (until the response starts)",
            ["method", "route"],
            registry=self.registry,
        )
        self.jobs_submitted = Counter("selfsample_jobs_submitted", "jobs created", ["mode"], registry=self.registry)
        self.uploads_rejected = Counter(
            "selfsample_uploads_rejected", "uploads refused", ["reason"], registry=self.registry
        )
        self.upload_bytes = Counter("selfsample_upload_bytes", "bytes of accepted scans", registry=self.registry)

    def watch_queue(self, read: Callable[[], tuple[dict[str, int], int, int]]) -> None:
        self.registry.register(_QueueCollector(read))

    def render(self) -> bytes:
        return generate_latest(self.registry)


class MetricsMiddleware:
    """Counts requests by route template (not raw path, which would explode label sets)."""

    def __init__(self, app: ASGIApp, metrics: Metrics) -> None:
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        start = time.perf_counter()
        status = {"code": 500}

        async def send_wrapper(message: Message) -> None:
            if message["type"] == "http.response.start":
                status["code"] = message["status"]
                route = _route(scope)
                self.metrics.latency.labels(scope["method"], route).observe(time.perf_counter() - start)
            await send(message)

        try:
            await self.app(scope, receive, send_wrapper)
        finally:
            self.metrics.requests.labels(scope["method"], _route(scope), str(status["code"])).inc()


def _route(scope: Scope) -> str:
    route = scope.get("route")
    path = getattr(route, "path", None)
    return path or "unmatched"
