"""Where a job's files live in the storage, and their names, in one place for the API and the workers.

``jobs/<id>/`` holds ``input.<format>`` (the upload: ``input.ply``, ``input.xyz`` for
any text, ``input.las``, ``input.laz``, ``input.e57``, ``input.obj``, ``input.off``), ``checkpoint.pt`` (while
training), and at the end ``result.ply``, ``result.xyz``, ``labels.ply``,
``curve.json``, the bounded ``preview_input.ply`` / ``preview_result.ply``, and
``mesh.ply``, ``mesh.obj`` and ``mesh.stl`` when the job asked for a mesh.
The names are also the keys of a job's ``result.files`` (and of the API's
``sha256`` map), so they are part of the wire format: change them here only.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

PREVIEW_POINTS = 200_000
"""Most points in the previews the dashboard's 3D view loads."""

CHECKPOINT = "checkpoint.pt"
"""The training checkpoint, while a job runs (a restarted worker resumes from it)."""

LABELS = "labels.ply"
"""Every input point with its ``label`` vertex property."""

CURVE = "curve.json"
"""Loss and novelty per evaluation."""

MESH_FILES = {"ply": "mesh.ply", "obj": "mesh.obj", "stl": "mesh.stl"}
"""The surface over the result's points, in each format it is served in (``params.mesh``)."""

PREVIEW_INPUT = "preview_input.ply"
PREVIEW_RESULT = "preview_result.ply"
"""The bounded previews of input (labelled) and result, for a 3D view."""


def scan_ext(fmt: str) -> str:
    """The file extension of a scan format: ``ply``, else the text format's ``xyz``."""
    return "ply" if fmt == "ply" else "xyz"


_READ_ONLY_FORMATS = ("las", "laz", "e57", "obj", "off")


def input_name(fmt: str) -> str:
    """The uploaded scan, as stored: ``input.ply``, ``input.xyz``, or ``input.las`` etc. for the read-only formats."""
    return f"input.{fmt if fmt in _READ_ONLY_FORMATS else scan_ext(fmt)}"


def result_name(fmt: str) -> str:
    """The consolidated cloud in one format: ``result.ply`` or ``result.xyz``."""
    return f"result.{scan_ext(fmt)}"


RESULT_PLY = result_name("ply")
RESULT_XYZ = result_name("xyz")

ResultFormat = Literal["ply", "ply-ascii", "xyz", "las", "laz", "e57"]
"""What ``GET /v1/jobs/{id}/result?format=`` serves (:mod:`service.result_formats`)."""
STORED_RESULTS = {"ply": RESULT_PLY, "xyz": RESULT_XYZ}
"""The formats the worker stores, and their files; the others are converted from the PLY when asked for."""
_RESULT_SUFFIXES = {".xyz": "xyz", ".txt": "xyz", ".pts": "xyz", ".las": "las", ".laz": "laz", ".e57": "e57"}


def result_format_of(path: str | Path) -> str:
    """The result format a local file's name asks for: its extension's, PLY for any other."""
    return _RESULT_SUFFIXES.get(Path(path).suffix.lower(), "ply")


def job_prefix(job_id: str) -> str:
    return f"jobs/{job_id}"


def job_key(job_id: str, name: str) -> str:
    """Storage key of one of a job's files."""
    return f"{job_prefix(job_id)}/{name}"
