"""Where a job's files live in the storage, in one place for the API and the workers.

``jobs/<id>/`` holds ``input.ply|xyz`` (the upload), ``checkpoint.pt`` (while
training), and at the end ``result.ply``, ``result.xyz``, ``labels.ply``,
``curve.json`` and the bounded ``preview_input.ply`` / ``preview_result.ply``.
"""

from __future__ import annotations

PREVIEW_POINTS = 200_000
"""Most points in the previews the dashboard's 3D view loads."""

CHECKPOINT = "checkpoint.pt"


def job_prefix(job_id: str) -> str:
    return f"jobs/{job_id}"


def job_key(job_id: str, name: str) -> str:
    """Storage key of one of a job's files."""
    return f"{job_prefix(job_id)}/{name}"
