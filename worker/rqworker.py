"""The RQ worker class for training jobs: spawned horses, bounded loss detection.

Run it with the standard command (settings from ``SELFSAMPLE_*``)::

    rq worker -c worker.rqconfig -w worker.rqworker.Worker

Why a subclass rather than RQ's defaults:

* **Spawned, not forked, horses.** RQ forks a work horse per job. A parent
  that has imported torch and run a threaded op deadlocks the forked child in
  OpenMP, and CUDA cannot be initialised again after a fork. ``SpawnWorker``
  starts each horse as a fresh interpreter, so each job imports torch
  (a second or two) and owns a clean CUDA context.
* **A dead worker is noticed in about a minute, not ten.** RQ marks a running
  job abandoned when its execution heartbeat, refreshed by the worker parent
  every ``job_monitoring_interval``, is older than that interval plus a
  hard-coded 60 s, and only looks every ``maintenance_interval`` (600 s by
  default), which an idle worker checks only between blocking dequeues of
  ``worker_ttl - 15`` s (405 s). Here all three come from the settings, and
  the 60 s margin is ``abandoned_grace``, so the bound is
  ``job_monitoring_interval + abandoned_grace + maintenance_interval``.
  The abandoned job is retried (it was enqueued with ``Retry``) and the next
  worker resumes it from its checkpoint.

* **A worker killed while cleaning up holds nobody back.** RQ locks a queue's
  registry clean-up for 899 s and its started-job registry's for 300 s,
  released when the clean-up ends. A worker killed in between (kill -9, a
  lost machine) leaves them standing, and no worker would re-queue an
  abandoned job for up to 15 minutes. Each worker cuts those locks down to
  one maintenance interval before it cleans up (RQ makes the same
  assumption, that a clean-up ends within an interval, for its group
  registries' lock).

* **No orphaned job process under ``serve``.** A worker started by
  ``selfsample serve`` holds a lifeline to it and passes one on to each horse
  (:mod:`worker.lifeline`): a SIGKILLed ``serve`` takes its workers and
  their jobs with it.

* **Webhooks at least once.** The worker parent drains the webhook outbox in
  a thread (:func:`worker.webhooks.start_drainer`), so a notice whose sender
  was killed is sent by whichever worker is alive.

* **Retention.** The same maintenance also runs the retention sweep
  (:func:`worker.retention.periodic_sweep`): one worker of all of them, once
  per ``gc_interval``, removes finished jobs past ``retention_days``.

Values given on the ``rq worker`` command line that differ from RQ's defaults
win over the settings.
"""

from __future__ import annotations

from typing import Any

from redis.exceptions import ConnectionError as RedisConnectionError
from redis.exceptions import TimeoutError as RedisTimeoutError
from rq import defaults
from rq.job import Job
from rq.worker import SpawnWorker

from worker import lifeline
from worker.settings import get_settings


def _pick(given: Any, rq_default: Any, ours: Any) -> Any:
    return ours if given in (None, rq_default) else given


# Some of rq's Worker methods carry no annotations; mypy's untyped_calls_exclude
# (pyproject.toml) does not reach calls through super(), so those few calls
# below carry "type: ignore[no-untyped-call]".
class Worker(SpawnWorker):
    """SpawnWorker whose liveness timings come from the service settings."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        settings = get_settings()
        kwargs["job_monitoring_interval"] = _pick(
            kwargs.get("job_monitoring_interval"),
            defaults.DEFAULT_JOB_MONITORING_INTERVAL,
            settings.job_monitoring_interval,
        )
        kwargs["maintenance_interval"] = _pick(
            kwargs.get("maintenance_interval"),
            defaults.DEFAULT_MAINTENANCE_TASK_INTERVAL,
            settings.maintenance_interval,
        )
        # An idle worker sweeps for abandoned jobs only between dequeues, which
        # block for worker_ttl - 15 s: tie that to the maintenance interval.
        kwargs["worker_ttl"] = _pick(
            kwargs.get("worker_ttl"),
            defaults.DEFAULT_WORKER_TTL,
            kwargs["maintenance_interval"] + 15,
        )
        kwargs.pop("default_worker_ttl", None)
        super().__init__(*args, **kwargs)
        self.abandoned_grace = settings.abandoned_grace

    def work(self, *args: Any, **kwargs: Any) -> bool:
        """RQ's work loop, with the webhook outbox drained beside it (only in the worker
        parent: a horse is rebuilt with ``find_by_key`` and never calls this)."""
        from worker import webhooks
        from worker.records import JobRecords

        settings = get_settings()
        from worker import scratch

        scratch.reclaim(settings.work_dir)  # scratch folders of job processes killed earlier
        _, stop = webhooks.start_drainer(JobRecords(self.connection, settings.redis_prefix), settings)
        try:
            return super().work(*args, **kwargs)
        finally:
            stop.set()

    def clean_registries(self) -> None:
        """RQ's registry clean-up, after cutting short the locks a killed worker may have left."""
        limit = max(int(self.maintenance_interval), 1)
        for queue in self.queues:
            for key in (queue.registry_cleaning_key, queue.started_job_registry.cleanup_lock_key):
                if self.connection.ttl(key) > limit:
                    self.connection.expire(key, limit)
        super().clean_registries()  # type: ignore[no-untyped-call]

    def run_maintenance_tasks(self) -> None:
        """RQ's registry clean-up, then (when it is this worker's turn) the retention sweep."""
        super().run_maintenance_tasks()  # type: ignore[no-untyped-call]
        from worker.retention import periodic_sweep

        try:
            report = periodic_sweep(self.connection, get_settings())
        except Exception:  # Redis or storage trouble: the next turn retries; the worker goes on
            self.log.exception("Worker %s: retention sweep failed", self.name)
            return
        if report is not None and (report.expired or report.failed):
            self.log.info(
                "Worker %s: retention removed %d finished job(s), kept %d it could not remove%s",
                self.name,
                len(report.expired),
                len(report.failed),
                "; more are due" if report.more else "",
            )

    def fork_work_horse(self, job: Job, queue: Any) -> None:
        """Spawn the horse with this worker named as the parent it must not outlive
        (only under ``serve``: see :mod:`worker.lifeline`)."""
        lifeline.pass_on()
        super().fork_work_horse(job, queue)

    def setup_work_horse_signals(self) -> None:
        """RQ's horse signals, then, in the horse, the lifeline to this worker."""
        super().setup_work_horse_signals()  # type: ignore[no-untyped-call]
        lifeline.hold_from_environment()

    def get_heartbeat_ttl(self, job: Job, working_time: float = 0.0) -> int:
        """How long a running job's heartbeat stays valid: interval + grace, not + 60 s."""
        interval = self.job_monitoring_interval
        if job.timeout and job.timeout > 0:
            interval = min(job.timeout - working_time, interval)
        return int(max(interval, 1)) + self.abandoned_grace

    def maintain_heartbeats(self, job: Job, execution: Any) -> None:
        """Skip a heartbeat while Redis is unreachable instead of dying with it.

        RQ lets the ConnectionError escape, which ends the worker parent: one
        Redis restart would kill every busy worker and leave its queue unserved
        until something restarts it. The job process rides through the outage
        on its own (its progress writes and its final record retry), and the
        next heartbeat, once Redis is back, renews the job's lease.
        """
        try:
            super().maintain_heartbeats(job, execution)
        except (RedisConnectionError, RedisTimeoutError) as exc:
            self.log.warning("Worker %s: heartbeat for job %s missed, Redis unreachable (%s)", self.name, job.id, exc)

    def perform_job(self, job: Job, queue: Any, execution: Any) -> bool:
        """Run the job (in the work horse), then give its webhook deliveries up to their
        budget: the horse ends with ``os._exit``, which would cut a delivery off. RQ has
        recorded the job as finished by then; only the next dequeue waits."""
        try:
            return super().perform_job(job, queue, execution)
        finally:
            from worker import webhooks

            webhooks.wait_for_deliveries(get_settings().webhook_budget() + 1)

    def handle_work_horse_killed(self, job: Job, retpid: int, ret_val: int, rusage: Any) -> None:
        """The horse died under a live parent (OOM killer, a signal): say so in the record."""
        super().handle_work_horse_killed(job, retpid, ret_val, rusage)  # type: ignore[no-untyped-call]
        from worker.callbacks import record_worker_loss

        try:
            record_worker_loss(self.connection, job, "the process training this job was killed")
        except Exception:
            self.log.exception("could not record the loss of job %s", job.id)
