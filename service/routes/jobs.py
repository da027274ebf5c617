"""``/v1/jobs``: submit a scan, follow the job, fetch what it made, cancel, delete.

Routing only: what a submission does (idempotency replay, per-key admission,
all-or-nothing creation) is :func:`worker.submission.submit`, and what cancel
and delete do is :mod:`worker.lifecycle`; this module maps their refusals to
responses, and the OpenAPI declarations are in
:mod:`service.schemas`.
"""

from __future__ import annotations

import re
from enum import Enum
from pathlib import Path
from typing import Literal

from fastapi import APIRouter, Depends, Header, HTTPException, Query, Request, Response
from sse_starlette.sse import EventSourceResponse
from starlette.concurrency import run_in_threadpool

from service.auth import CallerDep, require_api_key
from service.context import Services, ServicesDep
from service.downloads import DOWNLOAD_RESPONSES, file_download
from service.events import job_events
from service.result_formats import ResultFormat, extension, result_file
from service.schemas import (
    AUTH,
    CREATE_RESPONSES,
    ERRORS,
    FOUND,
    RETRY_AFTER,
    JobList,
    JobView,
    job_view,
    upload_body,
)
from service.tenancy import checked_record, job_access, list_owner, no_such_job
from service.uploads import CheckedUpload, UploadRejected, check_upload, receive_upload
from worker import lifecycle, submission
from worker.keys import CURVE, LABELS, MESH_FILES, PREVIEW_INPUT, PREVIEW_RESULT, job_key
from worker.lifecycle import LifecycleRefused
from worker.records import JobRecord, JobState
from worker.submission import IdempotencyConflict, IdempotencyPending, QueueFull, SubmissionRefused, Submitted

# job_access: another key's job is 404, as one that never existed (service/tenancy.py)
router = APIRouter(prefix="/v1", tags=["jobs"], dependencies=[Depends(require_api_key), Depends(job_access)])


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
    openapi_extra=upload_body(),
    responses=CREATE_RESPONSES,
)
async def create_job(
    request: Request,
    response: Response,
    caller: CallerDep,
    svc: ServicesDep,
    idempotency_key: str | None = Header(
        None,
        alias="Idempotency-Key",
        max_length=200,
        description="a retried POST with the same key returns the same job instead of a new one",
    ),
) -> JobView:
    """Upload a scan with its job parameters as form fields; the job is queued at once."""
    try:
        staged = await receive_upload(request, svc.settings, svc.staging_dir)
        try:
            checked = await run_in_threadpool(check_upload, staged, svc.settings)
            done = await run_in_threadpool(_submit, svc, checked, caller.id, idempotency_key)
        finally:
            staged.discard()
    except UploadRejected as exc:
        svc.metrics.uploads_rejected.labels(exc.reason).inc()
        raise
    view = job_view(done.record)
    response.headers["Location"] = view.links.self
    if done.replayed:
        response.headers["Idempotent-Replayed"] = "true"
    _retry_after(response, view.state)
    return view


def _submit(svc: Services, checked: CheckedUpload, owner: str, idempotency_key: str | None) -> Submitted:
    """Create the record, store the file, queue the job; or return the job a key already names."""
    try:
        done = submission.submit(
            svc.redis,
            svc.records,
            svc.storage,
            svc.settings,
            owner=owner,
            idempotency_key=idempotency_key,
            fingerprint=checked.fingerprint(),
            input_path=checked.staged.path,
            fmt=checked.format,
            params=checked.params,
            input_info={
                "filename": checked.staged.filename,
                "bytes": checked.staged.size,
                "sha256": checked.staged.sha256,
                **checked.cloud_summary,
            },
        )
    except SubmissionRefused as exc:
        raise _refusal(exc) from None
    if not done.replayed:
        svc.metrics.jobs_submitted.labels(checked.params.mode.value).inc()
        svc.metrics.upload_bytes.inc(checked.staged.size)
    return done


def _refusal(exc: SubmissionRefused) -> HTTPException:
    """A refused submission as its response (an UploadRejected is counted in the metrics by reason)."""
    if isinstance(exc, QueueFull):
        return UploadRejected(
            429,
            f"this API key already has {exc.limit} queued or running jobs, the most this server allows; "
            "submit again when one has finished",
            "too_many_jobs",
            headers={"Retry-After": str(exc.retry_after)},
        )
    if isinstance(exc, IdempotencyConflict):
        return UploadRejected(
            422, "this Idempotency-Key was used for a different file or different parameters", "idempotency"
        )
    if isinstance(exc, IdempotencyPending):
        return HTTPException(
            409, "a request with this Idempotency-Key is still being processed, or its job was deleted"
        )
    raise TypeError(f"no response for {type(exc).__name__}") from exc


# -- read ---------------------------------------------------------------------


@router.get("/jobs", response_model=JobList, responses=AUTH)
def list_jobs(
    caller: CallerDep,
    svc: ServicesDep,
    state: list[JobState] | None = Query(None, description="only jobs in these states (repeatable)"),
    limit: int = Query(50, ge=1, le=500),
    offset: int = Query(0, ge=0, le=10**9, description="jobs to skip (Redis ranks are 64-bit)"),
) -> JobList:
    """The caller's jobs (an operator's: everyone's), newest first, one page at a time."""
    owner = list_owner(caller)
    records, total = svc.records.list(state, offset=offset, limit=limit, owner=owner)
    nxt = offset + limit if offset + limit < total else None
    return JobList(
        items=[job_view(r) for r in records],
        total=total,
        offset=offset,
        limit=limit,
        next_offset=nxt,
        scope="own" if owner else "all",
    )


@router.get(
    "/jobs/{job_id}",
    response_model=JobView,
    responses={200: {"headers": {"Retry-After": RETRY_AFTER}}, **AUTH, **FOUND},
)
async def get_job(request: Request, response: Response, job_id: str) -> JobView:
    """State, progress, parameters, input and result summaries, and the error if it failed."""
    # The router's job_access read the record; nothing here waits, so no thread-pool hop.
    record = checked_record(request)
    _retry_after(response, record.state)
    return job_view(record)


@router.get(
    "/jobs/{job_id}/events",
    responses={**AUTH, **FOUND, 200: {"content": {"text/event-stream": {}}, "description": "SSE stream"}},
)
def job_event_stream(
    job_id: str,
    svc: ServicesDep,
    last_event_id: str | None = Header(
        None,
        alias="Last-Event-ID",
        max_length=40,
        description="resume after this event (browsers send it on reconnect)",
    ),
) -> EventSourceResponse:
    """The job's changes as Server-Sent Events: ``state`` and ``progress``, then ``end``."""
    if last_event_id is not None and not _STREAM_ID.fullmatch(last_event_id):
        raise HTTPException(422, "Last-Event-ID must be an event id this server sent")
    return EventSourceResponse(job_events(svc.records, svc.aredis, job_id, last_event_id), ping=15)


_STREAM_ID = re.compile(r"\d+-\d+")


class Artifact(str, Enum):
    labels = "labels"
    curve = "curve"
    preview_input = "preview_input"
    preview_result = "preview_result"


ARTIFACT_FILES = {  # the stored file, its media type, the download's name (after the scan's)
    Artifact.labels: (LABELS, "application/octet-stream", "labels.ply"),
    Artifact.curve: (CURVE, "application/json", "curve.json"),
    Artifact.preview_input: (PREVIEW_INPUT, "application/octet-stream", "preview-input.ply"),
    Artifact.preview_result: (PREVIEW_RESULT, "application/octet-stream", "preview-result.ply"),
}


@router.get(
    "/jobs/{job_id}/result",
    responses={
        **ERRORS,
        **DOWNLOAD_RESPONSES,
        200: {"content": {"application/octet-stream": {}}, "description": "the cloud"},
        410: {"description": "the job's files are gone from storage"},
        503: {"description": "no room in storage to keep a converted format"},
    },
)
def download_result(
    request: Request,
    job_id: str,
    svc: ServicesDep,
    format: ResultFormat = Query(
        "ply",
        description="ply (binary), ply-ascii, xyz (text: x y z nx ny nz), las, laz or e57; "
        "each holds the attributes it can (see docs/api.md)",
    ),
) -> Response:
    """The consolidated cloud with oriented normals and the scan's attributes; 409 until it succeeded.
    ``ETag`` is its SHA-256; ``Range`` and ``If-None-Match`` are honoured (see service/downloads.py)
    in every format. The first request for a format other than ply and xyz converts the result
    and keeps the file, so that one takes longer."""
    record = _finished(checked_record(request))
    key, sha256 = result_file(svc.storage, record, format, lambda: svc.records.exists(job_id))
    download = f"{_stem(record)}-consolidated.{extension(format)}"
    return file_download(
        request, svc.storage, key, sha256=sha256, media_type="application/octet-stream", filename=download
    )


@router.get(
    "/jobs/{job_id}/artifacts/{name}",
    responses={
        **ERRORS,
        **DOWNLOAD_RESPONSES,
        200: {"content": {"application/octet-stream": {}, "application/json": {}}},
    },
)
def download_artifact(request: Request, job_id: str, name: Artifact, svc: ServicesDep) -> Response:
    """``labels``: the input with a per-point ``label`` (PLY); ``curve``: loss and novelty per
    evaluation (JSON); ``preview_input`` / ``preview_result``: bounded PLY previews for a viewer."""
    record = _finished(checked_record(request))
    filename, media, download = ARTIFACT_FILES[name]
    return _stream(request, svc, record, filename, media, f"{_stem(record)}-{download}")


MeshFormat = Literal["ply", "obj", "stl"]
MESH_MEDIA = {"ply": "application/octet-stream", "obj": "text/plain", "stl": "model/stl"}


@router.get(
    "/jobs/{job_id}/mesh",
    responses={
        **ERRORS,
        **DOWNLOAD_RESPONSES,
        200: {
            "content": {"application/octet-stream": {}, "text/plain": {}, "model/stl": {}},
            "description": "the mesh",
        },
    },
)
def download_mesh(
    request: Request,
    job_id: str,
    svc: ServicesDep,
    format: MeshFormat = Query("ply", description="ply (binary), obj or stl"),
) -> Response:
    """The surface reconstructed over the result's points, for a job submitted with ``mesh``
    other than ``none``; 404 with the reason for a job that asked for none."""
    record = _finished(checked_record(request))
    name = MESH_FILES[format]
    if name not in (record.result or {}).get("files", {}):
        raise HTTPException(404, "this job asked for no mesh: submit it with mesh=advancing_front or mesh=alpha_wrap")
    return _stream(request, svc, record, name, MESH_MEDIA[format], f"{_stem(record)}-mesh.{format}")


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
    return file_download(
        request, svc.storage, job_key(record.id, name), sha256=sha256, media_type=media, filename=download
    )


# -- change -------------------------------------------------------------------


@router.post("/jobs/{job_id}/cancel", status_code=202, response_model=JobView, responses=ERRORS)
def cancel_job(job_id: str, svc: ServicesDep) -> JobView:
    """Queued: it never runs. Running: the worker stops it at its next check (well under a second
    of training) and the job ends ``canceled``."""
    try:
        record = lifecycle.cancel_job(svc.records, svc.settings, _get(svc, job_id))
    except LifecycleRefused as exc:
        raise HTTPException(409, str(exc)) from None
    if record is None:
        raise no_such_job(job_id)
    return job_view(record)


@router.delete("/jobs/{job_id}", status_code=204, responses=ERRORS)
def delete_job(job_id: str, svc: ServicesDep) -> Response:
    """Remove the job, its record and all its files; a running job must be canceled first."""
    try:
        lifecycle.delete_job(svc.records, svc.storage, _get(svc, job_id))
    except LifecycleRefused as exc:
        raise HTTPException(409, str(exc)) from None
    return Response(status_code=204)
