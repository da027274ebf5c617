"""The RQ job function: fetch the scan, train, synthesise, store the results.

``run_job(job_id)`` is all RQ knows. It runs in the work horse, which is the
only process that imports the engine's torch code (the import is inside the
function): a worker parent that imported torch and ran a threaded op
deadlocks its forked children in OpenMP, and CUDA cannot be re-initialised
after a fork. :class:`worker.rqworker.Worker` spawns a fresh interpreter per
job on top of that.

Everything the job needs comes from its record and the storage, everything
it produces goes back there, so any worker machine can run any job, and a
job whose worker died resumes on another one from the last checkpoint that
reached the storage.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import socket
import tempfile
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from redis import Redis
from redis.exceptions import RedisError

from selfsample.events import JobCanceled, ProgressEvent, Step, step_event
from selfsample.io import PointCloud, ScanError, read_scan, write_scan
from selfsample.params import JobParams
from worker import scratch, webhooks
from worker.keys import (
    CHECKPOINT,
    CURVE,
    LABELS,
    MESH_FILES,
    PREVIEW_INPUT,
    PREVIEW_RESULT,
    RESULT_PLY,
    RESULT_XYZ,
    job_key,
)
from worker.preview import write_preview
from worker.progress import JobReporter, progress_dict
from worker.records import ACTIVE_STATES, JobRecord, JobRecords, JobState
from worker.request import stored_params
from worker.settings import Settings, get_settings
from worker.storage import Storage, StorageFull, file_sha256, open_storage

log = logging.getLogger(__name__)

FINISH_RETRY_DELAYS = (1, 2, 4, 8, 15, 30, 60)
"""Seconds between tries to record a job's outcome while Redis is unreachable (~2 min)."""


def run_job(job_id: str) -> dict[str, Any]:
    """Entry point RQ calls (by name, ``worker.job.run_job``)."""
    settings = get_settings()
    lower_priority(settings.job_nice)
    conn = _connection(settings)
    records = JobRecords(conn, settings.redis_prefix)
    storage = open_storage(settings.storage_url)
    return JobRun(job_id, records, storage, settings).run()


def lower_priority(nice: int) -> None:
    """Let training yield the cores to the API: raise this job process's niceness by ``nice``.

    Where Linux groups a session's processes for the scheduler (autogroup, on by default
    on many systems), it weighs the groups' niceness against each other, not the
    processes', so a niced job would still take its share of the cores from an API in a
    session of its own. Where the job's session is its worker's own (``selfsample serve``
    starts each worker so), that group's niceness is set too; a worker started from a
    shell shares the shell's session, which is left alone."""
    if nice <= 0 or not hasattr(os, "nice"):
        return
    os.nice(nice)
    autogroup = Path("/proc/self/autogroup")
    if not autogroup.exists() or os.getsid(0) != os.getppid():
        return
    try:
        autogroup.write_text(str(os.getpriority(os.PRIO_PROCESS, 0)))
    except OSError:  # a read-only /proc: the process niceness stands
        log.debug("could not set the worker session's niceness", exc_info=True)


def _connection(settings: Settings) -> Redis:
    from rq import get_current_job

    current = get_current_job()
    if current is not None:
        return current.connection
    if not settings.redis_url:
        raise RuntimeError("SELFSAMPLE_REDIS_URL is not set")
    return Redis.from_url(settings.redis_url)


class JobRun:
    """One attempt at one job; a re-queued job gets a new attempt."""

    def __init__(self, job_id: str, records: JobRecords, storage: Storage, settings: Settings) -> None:
        self.job_id = job_id
        self.records = records
        self.storage = storage
        self.settings = settings
        # One folder per attempt: an orphaned earlier attempt on this machine cleans up
        # its own folder, never the one the current attempt works in.
        root = Path(settings.work_dir).expanduser().resolve()
        root.mkdir(parents=True, exist_ok=True)
        self.work_dir = Path(tempfile.mkdtemp(prefix=f"{job_id}-", dir=root))
        # Held while this attempt lives: a worker starting later reclaims the folder of a
        # killed attempt, whose lock the kernel dropped (worker.scratch).
        self._scratch_lock = scratch.hold(self.work_dir)
        self.checkpoint_path = self.work_dir / CHECKPOINT

    def run(self) -> dict[str, Any]:
        record = self.records.get(self.job_id)
        try:
            if record is None:
                return {"state": "deleted"}
            if record.state.terminal:
                return {"state": record.state.value}
            if record.cancel_requested:
                self._finish(JobState.canceled, "canceled before it started")
                return {"state": "canceled"}
            started = self._start(record)
            if started is None:
                return {"state": "skipped"}
            return self._attempt(started)
        finally:
            shutil.rmtree(self.work_dir, ignore_errors=True)
            scratch.release(self._scratch_lock)

    def _start(self, record: JobRecord) -> JobRecord | None:
        attempt = record.attempts + 1
        message = f"attempt {attempt} on {socket.gethostname()}"
        if self.storage.exists(job_key(self.job_id, CHECKPOINT)):
            message += ", resuming from the last stored checkpoint"
        fields: dict[str, Any] = {"attempts": attempt, "worker": os.environ.get("RQ_WORKER_ID")}
        if record.started_at is None:
            fields["started_at"] = time.time()
        return self.records.transition(
            self.job_id, JobState.preparing, allowed_from=ACTIVE_STATES, message=message, **fields
        )

    def _attempt(self, record: JobRecord) -> dict[str, Any]:
        reporter: JobReporter | None = None
        try:
            reporter = JobReporter(
                self.records,
                self.job_id,
                self.storage,
                self.settings,
                checkpoint_path=self.checkpoint_path,
                checkpoint_key=job_key(self.job_id, CHECKPOINT),
                attempt=record.attempts,
            )
            reporter(step_event(Step.reading, 0.0, record.input.get("filename")))
            cloud, params = self._load(record)
            reporter(step_event(Step.reading, 1.0, f"{len(cloud.points):,} points"))
            from selfsample.pipeline import consolidate  # torch: only in the work horse

            result = consolidate(
                cloud,
                params,
                on_event=reporter,
                should_stop=reporter.should_stop,
                checkpoint_path=self.checkpoint_path,
                checkpoint_every=self.settings.checkpoint_interval,
            )
            if reporter.should_stop():
                raise JobCanceled()
            done = reporter.last_event
            summary = self._store_results(record, cloud, result, reporter)
            if done is not None:
                reporter(done)  # the record's last word is the finished job, not the upload
        except JobCanceled:
            if reporter is not None and reporter.superseded:
                log.warning("job %s: a newer attempt took over; this one stops", self.job_id)
                return {"state": "superseded"}
            self._finish(JobState.canceled, "canceled while running", progress_of=reporter)
            return {"state": "canceled"}
        except (ScanError, ValueError) as exc:
            self._finish(JobState.failed, str(exc), error=str(exc))
            return {"state": "failed", "error": str(exc)}
        except Exception as exc:  # every failure must land in the record, as words
            log.exception("job %s failed", self.job_id)
            error = describe_failure(exc, self.settings)
            self._finish(JobState.failed, error, error=error)
            return {"state": "failed", "error": error}
        self.storage.delete_prefix(job_key(self.job_id, CHECKPOINT))
        self._finish(
            JobState.succeeded,
            f"stopped: {summary['stop_reason']}",
            result=summary,
            resumed_from=summary["resumed_from"],
            progress_of=reporter,
        )
        return {"state": "succeeded", "points": summary["points"]}

    def _load(self, record: JobRecord) -> tuple[PointCloud, JobParams]:
        local_input = self.work_dir / record.input["filename_local"]
        self.storage.get_file(record.input["key"], local_input)
        checkpoint_key = job_key(self.job_id, CHECKPOINT)
        if self.storage.exists(checkpoint_key):
            self.storage.get_file(checkpoint_key, self.checkpoint_path)
        cloud = read_scan(local_input, fmt=record.input["format"], max_points=self.settings.max_points)
        # resolved at submission (worker.submission): the engine's own resolve is then a no-op
        params = stored_params(record.resolved_params or record.params)
        if params.device == "auto" and self.settings.device != "auto":
            params = params.model_copy(update={"device": self.settings.device})
        return cloud, params

    def _store_results(
        self, record: JobRecord, cloud: PointCloud, result: Any, reporter: JobReporter
    ) -> dict[str, Any]:
        out = self.work_dir / "out"
        out.mkdir(parents=True, exist_ok=True)
        writers: dict[str, Callable[[Path], Path]] = {
            RESULT_PLY: lambda path: write_scan(path, result.points, result.normals, extra=result.attributes),
            RESULT_XYZ: lambda path: write_scan(path, result.points, result.normals),
            LABELS: lambda path: write_scan(path, cloud.points, extra={"label": np.asarray(result.labels, bool)}),
            PREVIEW_INPUT: lambda path: write_preview(path, cloud.points, result.labels),
            PREVIEW_RESULT: lambda path: write_preview(path, result.points, None),
            CURVE: lambda path: _write_text(path, json.dumps(_jsonable(_curve(result)))),
        }
        if result.mesh is not None:
            writers.update({name: _mesh_writer(result.mesh) for name in MESH_FILES.values()})
        # Half of the writing step is making the files, half storing them.
        steps = 2 * len(writers)
        files = {}
        for i, (name, write) in enumerate(writers.items()):
            reporter(_writing(reporter, i / steps, name))
            files[name] = write(out / name)
        stored = {}
        for i, (name, path) in enumerate(files.items()):
            reporter(_writing(reporter, (len(writers) + i) / steps, name))
            self.storage.put_file(job_key(self.job_id, name), path)
            stored[name] = {
                "key": job_key(self.job_id, name),
                "bytes": path.stat().st_size,
                "sha256": file_sha256(path),
            }
        stop_reason = getattr(result.stop_reason, "value", result.stop_reason)
        return {
            "points": int(result.points.shape[0]),
            "input_points": int(result.input_points),
            "positives": int(np.count_nonzero(result.labels)),
            "outliers": int(result.outliers),
            "iterations": int(result.iterations),
            "stop_reason": stop_reason,
            "train_seconds": float(result.train_seconds),
            "resumed_from": result.resumed_from,
            "device": str(result.device),
            "bbox_min": result.points.min(axis=0).tolist(),
            "bbox_max": result.points.max(axis=0).tolist(),
            "files": stored,
        }

    def _finish(
        self,
        state: JobState,
        message: str,
        progress_of: JobReporter | None = None,
        **fields: Any,
    ) -> None:
        if progress_of is not None and progress_of.last_event is not None:
            fields.setdefault("progress", progress_dict(progress_of.last_event))
        for delay in FINISH_RETRY_DELAYS:
            try:
                self.records.transition(self.job_id, state, allowed_from=ACTIVE_STATES, message=message, **fields)
                break
            except RedisError:  # the outcome is in storage; wait for Redis rather than lose it
                log.warning("job %s: Redis unreachable, recording %s again in %s s", self.job_id, state.value, delay)
                time.sleep(delay)
        else:
            self.records.transition(self.job_id, state, allowed_from=ACTIVE_STATES, message=message, **fields)
        webhooks.notify(self.records, self.job_id, self.settings)  # the horse waits for it (worker.rqworker)


def describe_failure(exc: Exception, settings: Settings) -> str:
    """A sentence for the job's error field: what went wrong, without a traceback."""
    from rq.timeouts import JobTimeoutException

    if isinstance(exc, JobTimeoutException):
        return f"the job ran longer than the service's limit of {settings.job_timeout} s and was stopped"
    if isinstance(exc, MemoryError):
        return "the worker ran out of memory; try fewer output points or a smaller subset_size"
    if isinstance(exc, FileNotFoundError):
        return "the job's input file is missing from storage"
    if isinstance(exc, StorageFull):
        return f"{exc}, so the results could not be saved; free space, then submit the job again"
    return f"internal error while running the job ({type(exc).__name__}: {exc})"


def _writing(reporter: JobReporter, share: float, name: str) -> ProgressEvent:
    """A writing-step event that keeps what the last event said of training."""
    last = reporter.last_event
    event = step_event(Step.writing, share, name)
    if last is None:
        return event
    return replace(last, stage=event.stage, step=event.step, step_fraction=event.step_fraction, message=name)


def _mesh_writer(mesh: Any) -> Callable[[Path], Path]:
    from selfsample.mesh import write_mesh

    def write(path: Path) -> Path:
        write_mesh(path, mesh)
        return path

    return write


def _write_text(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def _curve(result: Any) -> dict[str, Any]:
    stop_reason = getattr(result.stop_reason, "value", result.stop_reason)
    return {
        "history": [dict(h) for h in result.history],
        "stop_reason": stop_reason,
        "iterations": int(result.iterations),
        "resumed_from": result.resumed_from,
    }


def _jsonable(value: Any) -> Any:
    """Plain JSON: numpy scalars to Python, NaN/inf to null (browsers reject NaN)."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (np.generic,)):
        value = value.item()
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value
