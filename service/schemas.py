"""The API's resources as pydantic models: what clients get, and what OpenAPI documents.

A job resource is derived from the worker's :class:`~worker.records.JobRecord`
by :func:`job_view`; storage keys and other internals stay out of it. The
routes' OpenAPI declarations (their error responses, headers and the upload's
multipart body) are at the end, so the route modules hold only routing.
"""

from __future__ import annotations

import copy
from datetime import UTC, datetime
from typing import Any, Literal

from pydantic import BaseModel, Field

from selfsample.io import FORMATS
from service.uploads import FILE_FIELD, FORMAT_FIELD
from worker.records import JobRecord, JobState
from worker.request import JobRequest


class Progress(BaseModel):
    stage: str | None = None
    iteration: int = 0
    max_iterations: int = 0
    fraction: float | None = Field(
        None,
        description="share of training done, 0..1: the larger of elapsed / time_budget and "
        "iteration / max_iterations (training ends at whichever limit comes first)",
    )
    loss: float | None = None
    novelty: float | None = None
    elapsed: float = Field(0.0, description="seconds of training so far")
    remaining: float | None = Field(None, description="estimated seconds of training left")
    time_budget: float | None = Field(None, description="the job's training time budget, seconds")
    stop_reason: str | None = None
    message: str | None = None
    step: str | None = Field(
        None,
        description="the unit of work under way: reading, outliers, labels, training, synthesis, "
        "post_filter, orientation, mesh or writing",
    )
    step_fraction: float | None = Field(
        None, description="share of that step done, 0..1 (for training: the same as fraction)"
    )


class InputSummary(BaseModel):
    filename: str | None = None
    format: str | None = None
    points: int | None = None
    has_normals: bool | None = None
    scans: int | None = Field(None, description="scans in the file, merged into one cloud (E57 can hold several)")
    attributes: list[str] | None = Field(
        None,
        description="per-point fields of the scan carried to every output point of the PLY result "
        "(colour as red, green, blue; intensity; classification; other scalar fields by their own names)",
    )
    bytes: int | None = None
    sha256: str | None = None
    bbox_min: list[float] | None = None
    bbox_max: list[float] | None = None


class ResultSummary(BaseModel):
    points: int
    input_points: int
    positives: int = Field(description="input points labelled positive (sharp / sparse)")
    outliers: int = Field(0, description="input points removed as outliers before training")
    iterations: int
    stop_reason: str | None
    train_seconds: float
    resumed_from: int | None = Field(None, description="iteration a resumed run started from")
    device: str
    bbox_min: list[float] | None = None
    bbox_max: list[float] | None = None
    files: dict[str, int] = Field(default_factory=dict, description="artefact name -> bytes")
    sha256: dict[str, str] = Field(
        default_factory=dict, description="artefact name -> SHA-256 (hex), also the download's ETag"
    )


class LogEntry(BaseModel):
    at: datetime
    state: str
    message: str | None = None


class WebhookAttempt(BaseModel):
    at: datetime
    status_code: int | None = Field(None, description="the receiver's HTTP status (none: no answer)")
    error: str | None = Field(None, description="why this try did not deliver (none: delivered)")
    seconds: float = 0.0


class WebhookStatus(BaseModel):
    status: str = Field(description="delivering, retrying, delivered, failed (gave up) or refused (not sent)")
    delivery_id: str = Field(description="the same in every try's body, for receivers to drop duplicates")
    error: str | None = Field(None, description="why it was not sent, when refused")
    attempts: list[WebhookAttempt] = Field(default_factory=list)


class JobLinks(BaseModel):
    self: str
    events: str
    cancel: str
    result_ply: str
    result_xyz: str
    labels: str
    curve: str
    preview_input: str
    preview_result: str


class JobView(BaseModel):
    id: str
    state: JobState
    label: str | None = None
    owner: str | None = Field(None, description="id of the API key that submitted the job (a hash, never the key)")
    created_at: datetime
    updated_at: datetime
    started_at: datetime | None = None
    finished_at: datetime | None = None
    params: dict[str, Any] = Field(description="the job parameters as submitted (null: the mode's default)")
    input: InputSummary
    progress: Progress | None = None
    result: ResultSummary | None = None
    error: str | None = Field(None, description="why the job failed, for a person")
    cancel_requested: bool = False
    attempts: int = Field(0, description="times a worker started this job")
    resumed_from: int | None = None
    log: list[LogEntry] = Field(default_factory=list)
    webhook: WebhookStatus | None = Field(
        None, description="the completion webhook to callback_url, once the job ended"
    )
    links: JobLinks


class JobList(BaseModel):
    items: list[JobView]
    total: int
    offset: int
    limit: int
    next_offset: int | None
    scope: Literal["own", "all"] = Field(
        "own", description="own: the caller's jobs; all: every key's (an operator key, or a server without keys)"
    )


class Info(BaseModel):
    version: str
    auth: bool
    max_upload_bytes: int
    max_points: int
    max_output_points: int
    job_timeout: int
    formats: list[str]


class Ready(BaseModel):
    ready: bool
    redis: bool
    storage: bool
    workers: int
    queued: int | None = None
    problems: list[str] = Field(default_factory=list)


def _time(ts: float | None) -> datetime | None:
    return None if ts is None else datetime.fromtimestamp(ts, tz=UTC)


def job_links(job_id: str) -> JobLinks:
    base = f"/v1/jobs/{job_id}"
    return JobLinks(
        self=base,
        events=f"{base}/events",
        cancel=f"{base}/cancel",
        result_ply=f"{base}/result?format=ply",
        result_xyz=f"{base}/result?format=xyz",
        labels=f"{base}/artifacts/labels",
        curve=f"{base}/artifacts/curve",
        preview_input=f"{base}/artifacts/preview_input",
        preview_result=f"{base}/artifacts/preview_result",
    )


def job_view(record: JobRecord) -> JobView:
    inp = {k: v for k, v in record.input.items() if k in InputSummary.model_fields}
    result = None
    if record.result:
        result = ResultSummary(
            **{
                k: v
                for k, v in record.result.items()
                if k in ResultSummary.model_fields and k not in ("files", "sha256")
            },
            files={name: f.get("bytes", 0) for name, f in record.result.get("files", {}).items()},
            sha256={name: f["sha256"] for name, f in record.result.get("files", {}).items() if f.get("sha256")},
        )
    return JobView(
        id=record.id,
        state=record.state,
        label=record.label,
        owner=record.owner,
        created_at=_time(record.created_at),
        updated_at=_time(record.updated_at),
        started_at=_time(record.started_at),
        finished_at=_time(record.finished_at),
        params=record.params,
        input=InputSummary(**inp),
        progress=Progress(**record.progress) if record.progress else None,
        result=result,
        error=record.error,
        cancel_requested=record.cancel_requested,
        attempts=record.attempts,
        resumed_from=record.resumed_from,
        log=[LogEntry(at=_time(e["at"]), state=e["state"], message=e.get("message")) for e in record.log],
        webhook=_webhook(record.webhook),
        links=job_links(record.id),
    )


def _webhook(raw: dict[str, Any] | None) -> WebhookStatus | None:
    if not raw:
        return None
    attempts = [WebhookAttempt(**{**a, "at": _time(a["at"])}) for a in raw.get("attempts", [])]
    return WebhookStatus(**{**raw, "attempts": attempts})


# -- OpenAPI declarations -------------------------------------------------------
# Each route documents the errors it can answer (all of them problems, service/problems.py).

Responses = dict[int | str, dict[str, Any]]
"""A route's ``responses=``: status code to its OpenAPI response object."""

AUTH: Responses = {401: {"description": "missing or invalid API key"}}
FOUND: Responses = {
    404: {"description": "no such job (or another key's)"},
    410: {"description": "the job expired: retention removed it (the reason is in detail)"},
}
ERRORS: Responses = {**AUTH, **FOUND, 409: {"description": "the job is not in a state that allows this"}}
RETRY_AFTER = {
    "description": "seconds until polling the job is worth it; only while it is queued or running",
    "schema": {"type": "integer"},
}

CREATE_RESPONSES: Responses = {
    202: {
        "description": "the job, queued (or, for a retried Idempotency-Key, the job it made)",
        "headers": {
            "Location": {"description": "the job's URL", "required": True, "schema": {"type": "string"}},
            "Retry-After": RETRY_AFTER,
            "Idempotent-Replayed": {
                "description": "`true` when this answers an earlier POST with the same Idempotency-Key",
                "schema": {"type": "string", "enum": ["true"]},
            },
        },
    },
    **AUTH,
    400: {"description": "malformed multipart body"},
    409: {"description": "a request with this Idempotency-Key is still being processed"},
    413: {"description": "upload larger than the server's limit"},
    415: {"description": "not a multipart/form-data request"},
    422: {"description": "invalid parameters or unusable scan (the reason is in detail)"},
    429: {
        "description": "this API key already has the most active jobs the server allows",
        "headers": {"Retry-After": {"description": "seconds to wait", "schema": {"type": "integer"}}},
    },
    507: {"description": "the server's disk is full; nothing was queued"},
}
"""``POST /v1/jobs``: the job, and every way an upload can be refused."""


def inline_refs(schema: dict[str, Any]) -> dict[str, Any]:
    """A JSON schema with its ``$defs`` references resolved in place (for OpenAPI);
    a reference's siblings (``mode``'s default and description) are kept."""
    defs = schema.pop("$defs", {})

    def walk(node: Any) -> Any:
        if isinstance(node, dict):
            if "$ref" in node:
                target = walk(copy.deepcopy(defs[node["$ref"].rsplit("/", 1)[-1]]))
                return {**target, **{k: walk(v) for k, v in node.items() if k != "$ref"}}
            return {k: walk(v) for k, v in node.items()}
        if isinstance(node, list):
            return [walk(v) for v in node]
        return node

    return walk(schema)


def upload_body() -> dict[str, Any]:
    """``POST /v1/jobs``'s multipart body (the route streams it itself, so FastAPI cannot
    derive it): the scan in ``file``, an optional ``format``, and every job parameter."""
    params = inline_refs(JobRequest.model_json_schema())
    properties = {
        FILE_FIELD: {
            "type": "string",
            "format": "binary",
            "description": "the scan: .ply, .xyz/.txt/.pts/.csv text, .las/.laz, .e57 (all scans merged), "
            ".obj/.off (vertices only); the format is detected from the content",
        },
        FORMAT_FIELD: {
            "type": "string",
            "enum": list(FORMATS),
            "description": "overrides the format the file's content and name imply",
        },
        **params["properties"],
    }
    return {
        "requestBody": {
            "required": True,
            "content": {
                "multipart/form-data": {
                    "schema": {"type": "object", "required": [FILE_FIELD], "properties": properties},
                    "encoding": {FILE_FIELD: {"contentType": "application/octet-stream"}},
                }
            },
        }
    }
