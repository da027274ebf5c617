"""``GET /v1/jobs/{id}/preview``: a bounded, compact point cloud for the dashboard's 3D view.

A scan can hold millions of points; a browser stays fluid with a few
hundred thousand. The API, not the client, bounds the count
(:data:`MAX_PREVIEW_POINTS`), and answers with raw little-endian arrays so
a 200k-point preview is 3.4 MB that the page maps straight into WebGL
buffers, instead of a PLY or JSON it would have to parse:

    float32 xyz[n][3]    coordinates minus X-Origin (float32 would lose
                         millimetres on survey coordinates; offsets keep them)
    float32 value[n]     displacement: distance to the nearest input point
                         (result only; zeros otherwise)
    uint8   label[n]     1 = positive (sharp / sparse) input point; for the
                         result, the label of the nearest input point

Headers: ``X-Point-Count`` (n), ``X-Total-Points`` (points in the full
cloud), ``X-Origin`` ("x,y,z", the same for input and result so the two
views line up), ``X-Has-Labels`` / ``X-Has-Displacement`` ("1" or "0").

The input preview exists from submission on (sampled from the uploaded
scan, unlabelled); once the job succeeded it comes from the worker's
labelled ``preview_input.ply``. Finished previews are cached in the job's
storage folder, so they go when the job is deleted, even one whose preview was
being built while the DELETE ran: the cache is written only while the record
exists, and checked again after the write (:func:`service.job_cache.write_cache`).
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import plyfile
from fastapi import APIRouter, Depends, HTTPException, Query, Response
from scipy.spatial import cKDTree

from selfsample.io import ScanError, read_scan
from service.auth import require_api_key
from service.context import ServicesDep
from service.job_cache import write_cache
from service.schemas import AUTH
from service.tenancy import job_access, no_such_job
from worker.keys import LABELS, PREVIEW_INPUT, PREVIEW_POINTS, PREVIEW_RESULT, job_key
from worker.preview import subsample
from worker.records import JobRecord, JobState
from worker.storage import Storage

MAX_PREVIEW_POINTS = PREVIEW_POINTS
"""The most points one preview holds, whatever the client asks for."""

MEDIA_TYPE = "application/octet-stream"

router = APIRouter(
    prefix="/v1",
    tags=["jobs"],
    dependencies=[Depends(require_api_key), Depends(job_access)],  # another key's job: 404
    responses=AUTH,
)


@dataclass
class Preview:
    points: np.ndarray  # (n, 3) float64, file coordinates
    labels: np.ndarray | None  # (n,) bool
    displacement: np.ndarray | None  # (n,) float
    total: int

    def encode(self, origin: np.ndarray) -> bytes:
        n = self.points.shape[0]
        xyz = (self.points - origin).astype("<f4")
        disp = (self.displacement if self.displacement is not None else np.zeros(n)).astype("<f4")
        lab = (self.labels if self.labels is not None else np.zeros(n, bool)).astype(np.uint8)
        return xyz.tobytes() + disp.tobytes() + lab.tobytes()


def _fetch(storage: Storage, key: str, tmp: Path) -> Path:
    local = tmp / Path(key).name
    storage.get_file(key, local)
    return local


def _read_labelled_ply(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """Points and the optional ``label`` property of a PLY the worker wrote."""
    vertex = plyfile.PlyData.read(str(path))["vertex"].data
    points = np.column_stack([vertex["x"], vertex["y"], vertex["z"]]).astype(np.float64)
    labels = vertex["label"].astype(bool) if "label" in vertex.dtype.names else None
    return points, labels


def _origin(record: JobRecord, fallback: np.ndarray) -> np.ndarray:
    lo, hi = record.input.get("bbox_min"), record.input.get("bbox_max")
    if lo is not None and hi is not None:
        return (np.asarray(lo, float) + np.asarray(hi, float)) / 2
    return (fallback.min(axis=0) + fallback.max(axis=0)) / 2


def input_preview(storage: Storage, record: JobRecord, limit: int, tmp: Path) -> Preview:
    files = (record.result or {}).get("files", {})
    total = int(record.input.get("points") or 0)
    if PREVIEW_INPUT in files:
        points, labels = _read_labelled_ply(_fetch(storage, files[PREVIEW_INPUT]["key"], tmp))
    else:
        local = _fetch(storage, record.input["key"], tmp)
        points = read_scan(local, fmt=record.input.get("format"), min_points=1).points
        labels = None
    keep = subsample(points.shape[0], limit)
    return Preview(points[keep], None if labels is None else labels[keep], None, total or points.shape[0])


def result_preview(storage: Storage, record: JobRecord, limit: int, tmp: Path) -> Preview:
    files = (record.result or {}).get("files", {})
    if record.state != JobState.succeeded or PREVIEW_RESULT not in files:
        raise HTTPException(409, f"the job has no result to show: it is {record.state.value}")
    points, _ = _read_labelled_ply(_fetch(storage, files[PREVIEW_RESULT]["key"], tmp))
    points = points[subsample(points.shape[0], limit)]
    labels = displacement = None
    if LABELS in files:
        # every input point, labelled: exact displacement and label transfer
        ref, ref_labels = _read_labelled_ply(_fetch(storage, files[LABELS]["key"], tmp))
        dist, idx = cKDTree(ref).query(points, k=1, workers=1)
        displacement = dist
        labels = ref_labels[idx] if ref_labels is not None else None
    total = (record.result or {}).get("points") or points.shape[0]
    return Preview(points, labels, displacement, int(total))


def _cache_key(record: JobRecord, which: str, limit: int) -> str | None:
    """Only previews that can no longer change are cached."""
    done = record.state == JobState.succeeded
    if which == "result" and done:
        return job_key(record.id, f"preview/result-{limit}.bin")
    if which == "input" and done:
        return job_key(record.id, f"preview/input-labelled-{limit}.bin")
    if which == "input":
        return job_key(record.id, f"preview/input-raw-{limit}.bin")
    return None


def _headers(n: int, total: int, origin: np.ndarray, labels: bool, disp: bool) -> dict[str, str]:
    return {
        "X-Point-Count": str(n),
        "X-Total-Points": str(total),
        "X-Origin": ",".join(f"{v:.17g}" for v in origin),
        "X-Has-Labels": "1" if labels else "0",
        "X-Has-Displacement": "1" if disp else "0",
        "Cache-Control": "private, no-cache",
    }


def build_preview(
    storage: Storage,
    record: JobRecord,
    which: str,
    limit: int,
    job_exists: Callable[[], bool] = lambda: True,
) -> tuple[bytes, dict[str, str]]:
    """The encoded preview and its headers, from the cache when possible; ``job_exists``
    says whether the job's record is still there (a DELETE may run while this builds)."""
    cache = _cache_key(record, which, limit)
    meta_key = f"{cache}.meta"
    if cache and storage.exists(cache) and storage.exists(meta_key):
        with storage.open_read(meta_key) as f:
            headers = dict(line.split("=", 1) for line in f.read().decode().splitlines() if "=" in line)
        with storage.open_read(cache) as f:
            return f.read(), headers
    with tempfile.TemporaryDirectory(prefix="preview-") as tmp:
        make = result_preview if which == "result" else input_preview
        preview = make(storage, record, limit, Path(tmp))
    origin = _origin(record, preview.points)
    body = preview.encode(origin)
    headers = _headers(
        preview.points.shape[0],
        preview.total,
        origin,
        preview.labels is not None,
        preview.displacement is not None,
    )
    if cache and meta_key:
        meta = "\n".join(f"{k}={v}" for k, v in headers.items()).encode()
        write_cache(storage, record.id, {cache: body, meta_key: meta}, job_exists)
    return body, headers


@router.get(
    "/jobs/{job_id}/preview",
    response_class=Response,
    responses={
        200: {"content": {MEDIA_TYPE: {}}, "description": "packed float32 xyz, float32 displacement, uint8 label"},
        404: {"description": "no such job (or another key's)"},
        409: {"description": "the result is asked for before the job succeeded"},
        410: {"description": "the job expired, or its files are gone from storage"},
    },
    summary="A bounded preview of the input or result cloud for 3D views",
)
def job_preview(
    job_id: str,
    svc: ServicesDep,
    which: Literal["input", "result"] = Query("input", description="the uploaded scan or the consolidated cloud"),
    max_points: int = Query(
        MAX_PREVIEW_POINTS, ge=1, description=f"most points wanted; the server caps it at {MAX_PREVIEW_POINTS}"
    ),
) -> Response:
    record = svc.records.get(job_id)
    if record is None:
        raise no_such_job(job_id)
    limit = min(max_points, MAX_PREVIEW_POINTS)
    try:
        body, headers = build_preview(svc.storage, record, which, limit, lambda: svc.records.exists(job_id))
    except FileNotFoundError:
        raise HTTPException(410, "the job's files are gone from storage (was it deleted?)") from None
    except ScanError as exc:
        raise HTTPException(422, f"the stored scan cannot be read: {exc}") from None
    return Response(content=body, media_type=MEDIA_TYPE, headers=headers)
