"""``/v1/jobs``: submit a scan, follow the job, fetch what it made, cancel, delete."""

from __future__ import annotations

import copy
import re
import uuid
from enum import Enum
from pathlib import Path
from typing import Any, Literal

from fastapi import APIRouter, Depends, Header, HTTPException, Query, Request, Response
from sse_starlette.sse import EventSourceResponse
from starlette.concurrency import run_in_threadpool

from selfsample.params import JobParams

from worker import queue as jobqueue
from worker.keys import job_key, job_prefix
from worker.records import ACTIVE_STATES, JobRecord, JobState
from worker import submission, webhooks

from service.auth import Caller, require_api_key, require_caller
from service.context import Services, services
from service.downloads import DOWNLOAD_RESPONSES, file_download
from service.tenancy import job_access, list_owner, no_such_job
from service.events import job_events
from service.schemas import JobList, JobView, job_view
from service.uploads import (
    FILE_FIELD,
    FORMAT_FIELD,
    CheckedUpload,
    UploadRejected,
    check_upload,
    receive_upload,
)

# job_access: another key's job is 404, as one that never existed (service/tenancy.py)
router = APIRouter(prefix="/v1", tags=["jobs"], dependencies=[Depends(require_api_key), Depends(job_access)])


def _inline(schema: dict[str, Any]) -> dict[str, Any]:
    """JobParams' JSON schema with its ``$defs`` references resolved in place (for OpenAPI);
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


def _upload_body() -> dict[str, Any]:
    params = _inline(JobParams.model_json_schema())
    properties = {
        FILE_FIELD: {"type": "string", "format": "binary", "description": "the scan: .ply, or .xyz/.txt/.pts/.csv text"},
        FORMAT_FIELD: {"type": "string", "enum": ["ply", "xyz"], "description": "overrides the format the file name implies"},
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


# Each route documents the errors it can answer (all of them problems, service/problems.py).
AUTH = {401: {"description": "missing or invalid API key"}}
FOUND = {
    404: {"description": "no such job (or another key's)"},
    410: {"description": "the job expired: retention removed it (the reason is in detail)"},
}
ERRORS = {**AUTH, **FOUND, 409: {"description": "the job is not in a state that allows this"}}
RETRY_AFTER = {
    "description": "seconds until polling the job is worth it; only while it is queued or running",
    "schema": {"type": "integer"},
}


def _get(svc: Services, job_id: str) -> JobRecord:
    record = svc.records.get(job_id)
    if record is None:
        raise no_such_job(job_id)
    return record


def _retry_after(response: Response, state: JobState) -> None:
    """How soon polling a job is worth it (none once it is finished)."""
    if state == JobState.queued:
        response.headers["Retry-After"] = "5"
    elif state.running:
        response.headers["Retry-After"] = "2"


# -- create -------------------------------------------------------------------


@router.post(
    "/jobs",
    status_code=202,
    response_model=JobView,
    openapi_extra=_upload_body(),
    responses={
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
    },
)
async def create_job(
    request: Request,
    response: Response,
    caller: str = Depends(require_api_key),
    idempotency_key: str | None = Header(
        None,
        alias="Idempotency-Key",
        max_length=200,
        description="a retried POST with the same key returns the same job instead of a new one",
    ),
) -> JobView:
    """Upload a scan with its job parameters as form fields; the job is queued at once."""
    svc = services(request)
    try:
        staged = await receive_upload(request, svc.settings, svc.staging_dir)
        try:
            checked = await run_in_threadpool(check_upload, staged, svc.settings)
            view, replayed = await run_in_threadpool(_submit, svc, checked, caller, idempotency_key)
        finally:
            staged.discard()
    except UploadRejected as exc:
        svc.metrics.uploads_rejected.labels(exc.reason).inc()
        raise
    response.headers["Location"] = view.links.self
    if replayed:
        response.headers["Idempotent-Replayed"] = "true"
    _retry_after(response, view.state)
    return view


def _submit(
    svc: Services, checked: CheckedUpload, caller: str, idempotency_key: str | None
) -> tuple[JobView, bool]:
    """Create the record, store the file, queue the job; or return the job a key already names."""
    job_id = uuid.uuid4().hex
    fingerprint = checked.fingerprint()
    if idempotency_key:
        existing = svc.records.claim_idempotency_key(
            caller, idempotency_key, job_id, svc.settings.idempotency_ttl
        )
        if existing is not None:
            return _replay(svc, existing, fingerprint), True
    try:
        _admit(svc, caller, job_id)
        try:
            record = _create(svc, job_id, checked, fingerprint, caller)
        except BaseException:
            svc.records.release_slot(caller, job_id)
            raise
    except BaseException:
        if idempotency_key:
            svc.records.release_idempotency_key(caller, idempotency_key, job_id)
        raise
    svc.metrics.jobs_submitted.labels(checked.params.mode.value).inc()
    svc.metrics.upload_bytes.inc(checked.staged.size)
    return job_view(record), False


def _admit(svc: Services, caller: str, job_id: str) -> None:
    """Hold one of the caller's active-job slots for ``job_id``, or refuse with 429.

    One station (or a leaked key) must not fill the queue for everyone: each key
    may have ``max_active_jobs_per_key`` jobs queued or running at once.
    """
    limit = svc.settings.max_active_jobs_per_key
    if limit and not svc.records.reserve_slot(caller, job_id, limit):
        raise UploadRejected(
            429,
            f"this API key already has {limit} queued or running jobs, the most this server allows; "
            "submit again when one has finished",
            "too_many_jobs",
            headers={"Retry-After": "30"},
        )


def _replay(svc: Services, job_id: str, fingerprint: str) -> JobView:
    record = svc.records.get(job_id)
    if record is None:
        raise HTTPException(
            409, "a request with this Idempotency-Key is still being processed, or its job was deleted"
        )
    if record.fingerprint != fingerprint:
        raise UploadRejected(
            422, "this Idempotency-Key was used for a different file or different parameters", "idempotency"
        )
    return job_view(record)


def _create(svc: Services, job_id: str, checked: CheckedUpload, fingerprint: str, owner: str) -> JobRecord:
    return submission.create_job(
        svc.redis,
        svc.records,
        svc.storage,
        svc.settings,
        job_id=job_id,
        input_path=checked.staged.path,
        fmt=checked.format,
        params=checked.params,
        input_info={
            "filename": checked.staged.filename,
            "bytes": checked.staged.size,
            "sha256": checked.staged.sha256,
            **checked.cloud_summary,
        },
        fingerprint=fingerprint,
        owner=owner,
    )


# -- read ---------------------------------------------------------------------


@router.get("/jobs", response_model=JobList, responses=AUTH)
def list_jobs(
    request: Request,
    caller: Caller = Depends(require_caller),
    state: list[JobState] | None = Query(None, description="only jobs in these states (repeatable)"),
    limit: int = Query(50, ge=1, le=500),
    offset: int = Query(0, ge=0, le=10**9, description="jobs to skip (Redis ranks are 64-bit)"),
) -> JobList:
    """The caller's jobs (an operator's: everyone's), newest first, one page at a time."""
    owner = list_owner(caller)
    records, total = services(request).records.list(state, offset=offset, limit=limit, owner=owner)
    nxt = offset + limit if offset + limit < total else None
    return JobList(items=[job_view(r) for r in records], total=total, offset=offset, limit=limit, next_offset=nxt,
                   scope="own" if owner else "all")


@router.get("/jobs/{job_id}", response_model=JobView,
            responses={200: {"headers": {"Retry-After": RETRY_AFTER}}, **AUTH, **FOUND})
def get_job(request: Request, response: Response, job_id: str) -> JobView:
    """State, progress, parameters, input and result summaries, and the error if it failed."""
    record = _get(services(request), job_id)
    _retry_after(response, record.state)
    return job_view(record)


@router.get(
    "/jobs/{job_id}/events",
    responses={**AUTH, **FOUND, 200: {"content": {"text/event-stream": {}}, "description": "SSE stream"}},
)
def job_event_stream(
    request: Request,
    job_id: str,
    last_event_id: str | None = Header(None, alias="Last-Event-ID", max_length=40,
                                       description="resume after this event (browsers send it on reconnect)"),
) -> EventSourceResponse:
    """The job's changes as Server-Sent Events: ``state`` and ``progress``, then ``end``."""
    svc = services(request)
    _get(svc, job_id)
    if last_event_id is not None and not _STREAM_ID.fullmatch(last_event_id):
        raise HTTPException(422, "Last-Event-ID must be an event id this server sent")
    return EventSourceResponse(job_events(svc.records, svc.aredis, job_id, last_event_id), ping=15)


_STREAM_ID = re.compile(r"\d+-\d+")


class Artifact(str, Enum):
    labels = "labels"
    curve = "curve"
    preview_input = "preview_input"
    preview_result = "preview_result"


ARTIFACT_FILES = {
    Artifact.labels: ("labels.ply", "application/octet-stream", "labels.ply"),
    Artifact.curve: ("curve.json", "application/json", "curve.json"),
    Artifact.preview_input: ("preview_input.ply", "application/octet-stream", "preview-input.ply"),
    Artifact.preview_result: ("preview_result.ply", "application/octet-stream", "preview-result.ply"),
}


@router.get(
    "/jobs/{job_id}/result",
    responses={**ERRORS, **DOWNLOAD_RESPONSES,
               200: {"content": {"application/octet-stream": {}}, "description": "the cloud"}},
)
def download_result(
    request: Request, job_id: str, format: Literal["ply", "xyz"] = Query("ply")
) -> Response:
    """The consolidated cloud (PLY binary with oriented normals, or XYZ text); 409 until it succeeded.
    ``ETag`` is its SHA-256; ``Range`` and ``If-None-Match`` are honoured (see service/downloads.py)."""
    svc = services(request)
    record = _finished(_get(svc, job_id))
    name = f"result.{format}"
    return _stream(request, svc, record, name, "application/octet-stream", f"{_stem(record)}-consolidated.{format}")


@router.get(
    "/jobs/{job_id}/artifacts/{name}",
    responses={**ERRORS, **DOWNLOAD_RESPONSES,
               200: {"content": {"application/octet-stream": {}, "application/json": {}}}},
)
def download_artifact(request: Request, job_id: str, name: Artifact) -> Response:
    """``labels``: the input with a per-point ``label`` (PLY); ``curve``: loss and novelty per
    evaluation (JSON); ``preview_input`` / ``preview_result``: bounded PLY previews for a viewer."""
    svc = services(request)
    record = _finished(_get(svc, job_id))
    filename, media, download = ARTIFACT_FILES[name]
    return _stream(request, svc, record, filename, media, f"{_stem(record)}-{download}")


def _finished(record: JobRecord) -> JobRecord:
    if record.state == JobState.succeeded:
        return record
    if record.state == JobState.failed:
        raise HTTPException(409, f"the job failed, so there is no result: {record.error}")
    if record.state == JobState.canceled:
        raise HTTPException(409, "the job was canceled, so there is no result")
    raise HTTPException(409, f"the job is {record.state.value}; the result is available once it has succeeded")


def _stem(record: JobRecord) -> str:
    name = record.input.get("filename") or record.id
    stem = Path(name).stem or record.id
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in stem)[:80]


def _stream(request: Request, svc: Services, record: JobRecord, name: str, media: str, download: str) -> Response:
    sha256 = ((record.result or {}).get("files", {}).get(name) or {}).get("sha256")
    return file_download(request, svc.storage, job_key(record.id, name), sha256=sha256, media_type=media,
                         filename=download)


# -- change -------------------------------------------------------------------


@router.post("/jobs/{job_id}/cancel", status_code=202, response_model=JobView, responses=ERRORS)
def cancel_job(request: Request, job_id: str) -> JobView:
    """Queued: it never runs. Running: the worker stops it at its next check (well under a second
    of training) and the job ends ``canceled``."""
    svc = services(request)
    record = _get(svc, job_id)
    if record.state.terminal:
        raise HTTPException(409, f"the job already {record.state.value}; nothing to cancel")
    svc.records.request_cancel(job_id)  # first, so a worker starting it right now sees it
    if record.state == JobState.queued and jobqueue.cancel_queued(svc.redis, job_id):
        svc.records.transition(
            job_id, JobState.canceled, allowed_from={JobState.queued}, message="canceled while queued"
        )
        webhooks.notify(svc.records, job_id, svc.settings)  # no worker will see this job
    return job_view(_get(svc, job_id))


@router.delete("/jobs/{job_id}", status_code=204, responses=ERRORS)
def delete_job(request: Request, job_id: str) -> Response:
    """Remove the job, its record and all its files; a running job must be canceled first."""
    svc = services(request)
    record = _get(svc, job_id)
    if record.state == JobState.queued:
        svc.records.request_cancel(job_id)
        if not jobqueue.cancel_queued(svc.redis, job_id):
            raise HTTPException(409, "the job has just started; cancel it, then delete it")
    elif record.state in ACTIVE_STATES:
        raise HTTPException(409, f"the job is {record.state.value}; cancel it first, then delete it")
    svc.records.delete(job_id)
    jobqueue.forget(svc.redis, job_id)
    svc.storage.delete_prefix(job_prefix(job_id))
    return Response(status_code=204)
