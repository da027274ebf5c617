"""The bridge between the engine's callbacks and Redis/storage, for one job.

The training loop calls ``on_event`` and ``should_stop`` as often as it
likes; this class decides how often that reaches the outside world: a
progress write at most every ``progress_interval`` seconds (stage and step
changes and the final event always go through), a cancel-flag read at most every
``cancel_poll_seconds``, and a checkpoint upload whenever the engine has
written a new checkpoint file, at most every ``checkpoint_sync_seconds``.
So the loop never talks to Redis itself and never waits on it per iteration.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from redis.exceptions import RedisError
from rq.timeouts import BaseTimeoutException, JobTimeoutException

from selfsample.events import ProgressEvent, Stage, training_progress
from worker.records import ACTIVE_STATES, JobRecords, JobState
from worker.settings import Settings
from worker.storage import Storage

log = logging.getLogger(__name__)

STAGE_STATES = {
    Stage.preparing: JobState.preparing,
    Stage.training: JobState.training,
    Stage.synthesising: JobState.synthesising,
}


class JobReporter:
    """Throttled progress, cancel polling and checkpoint syncing for one job."""

    def __init__(
        self,
        records: JobRecords,
        job_id: str,
        storage: Storage,
        settings: Settings,
        *,
        checkpoint_path: Path,
        checkpoint_key: str,
        attempt: int = 0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.records = records
        self.job_id = job_id
        self.storage = storage
        self.settings = settings
        self.checkpoint_path = checkpoint_path
        self.checkpoint_key = checkpoint_key
        self.attempt = attempt
        self.clock = clock
        self.state = JobState.preparing
        self.superseded = False
        self.last_event: ProgressEvent | None = None
        self._last_write = float("-inf")
        self._last_poll = float("-inf")
        self._last_sync = float("-inf")
        self._synced_mtime: int | None = None
        self._stop = False
        self._written: ProgressEvent | None = None
        self._deadline = clock() + settings.job_timeout

    # -- engine callbacks ---------------------------------------------------

    def __call__(self, event: ProgressEvent) -> None:
        now = self.clock()
        previous, self.last_event = self.last_event, event
        state = STAGE_STATES.get(event.stage)
        if state == JobState.synthesising and self.state != state:
            self.sync_checkpoint(force=True)
        try:
            if state is not None and state != self.state:
                # Throttling must not swallow a stage's last word: a short
                # training run could otherwise leave no progress record at all.
                if (
                    previous is not None
                    and previous is not self._written
                    and self.state is not None
                    and STAGE_STATES.get(previous.stage) == self.state
                ):
                    self._write(previous, now)
                self._enter(state, event)
            elif (
                event.stage == Stage.done
                or (previous is not None and event.step != previous.step)  # a new step shows at once
                or now - self._last_write >= self.settings.progress_interval
            ):
                self._write(event, now)
        except RedisError:  # a Redis blip must not kill hours of training; the next event retries
            log.warning("job %s: progress not recorded (Redis unreachable)", self.job_id)
            self._last_write = now
        self.sync_checkpoint()

    def should_stop(self) -> bool:
        """Whether the engine should stop: a cancel, a deletion or a newer attempt.

        Past the job's time limit it raises RQ's own timeout instead. RQ's alarm
        fires once, wherever it lands; any handler that catches ``Exception``
        there (a logging handler, a library's clean-up) swallows it, and the job
        trains on until the worker kills it and the record blames a crash. The
        engine asks this every iteration, from a place nothing wraps.
        """
        now = self.clock()
        if now > self._deadline:
            log.warning("job %s: still training past its limit (RQ's alarm was lost); stopping it", self.job_id)
            raise JobTimeoutException(f"past the job's limit of {self.settings.job_timeout} s")
        if not self._stop and now - self._last_poll >= self.settings.cancel_poll_seconds:
            self._last_poll = now
            try:
                record = self.records.get(self.job_id)
            except RedisError:
                return self._stop  # keep training; ask again at the next poll
            # A newer attempt means this process was given up for dead (its worker lost
            # contact) while it kept running: step aside rather than race the new one.
            self.superseded = record is not None and record.attempts > self.attempt > 0
            self._stop = record is None or record.cancel_requested or record.state.terminal or self.superseded
        return self._stop

    # -- checkpoints --------------------------------------------------------

    def sync_checkpoint(self, force: bool = False) -> bool:
        """Upload the engine's checkpoint if it changed; True when one was uploaded."""
        now = self.clock()
        if not force and now - self._last_sync < self.settings.checkpoint_sync_seconds:
            return False
        try:
            mtime = self.checkpoint_path.stat().st_mtime_ns
        except FileNotFoundError:
            return False
        if mtime == self._synced_mtime:
            return False
        try:
            self.storage.put_file(self.checkpoint_key, self.checkpoint_path)
        except FileNotFoundError:
            return False  # the engine replaced it between stat and open; next event retries
        except BaseTimeoutException:
            # RQ's job timeout, raised from its SIGALRM handler wherever the
            # alarm lands; swallowed here (uploads run every few iterations)
            # the job trained on until RQ killed the work horse, and its
            # record blamed a crash instead of the time limit.
            raise
        except Exception:  # a slow or failing store must not kill the training run
            log.exception("job %s: checkpoint upload failed; will retry", self.job_id)
            return False
        self._synced_mtime = mtime
        self._last_sync = now
        return True

    # -- record writes ------------------------------------------------------

    def _enter(self, state: JobState, event: ProgressEvent) -> None:
        moved = self.records.transition(
            self.job_id,
            state,
            allowed_from=ACTIVE_STATES,
            progress=progress_dict(event),
        )
        if moved is None:  # canceled, finished elsewhere or deleted: stop working on it
            self._stop = True
            return
        self.state = state
        self._last_write = self.clock()

    def _write(self, event: ProgressEvent, now: float) -> None:
        if not self.records.update(self.job_id, progress=progress_dict(event)):
            self._stop = True
        self._last_write = now
        self._written = event


def progress_dict(event: ProgressEvent) -> dict[str, Any]:
    """The engine's event as stored in the record, with the share of training done.

    The engine sends the share (the larger of the time and iteration shares,
    :func:`selfsample.events.training_progress`); an event without one gets
    it computed from its fields here, so every record has the same rule.
    """
    data = {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in event.to_dict().items()}
    if data.get("fraction") is None:
        data["fraction"], _ = training_progress(event.iteration, event.max_iterations, event.elapsed, event.time_budget)
    return data
