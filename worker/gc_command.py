"""``selfsample gc``: the retention sweep, now, from a shell or a cron job.

The workers already sweep every ``SELFSAMPLE_GC_INTERVAL`` seconds
(:mod:`worker.rqworker`); this is for a deployment with no worker running,
for a first sweep of a long backlog in one go, and for seeing what would go
(``--dry-run``, with ``--now`` a date in the future to see what will).
It reads the same ``SELFSAMPLE_*`` settings as the API and the workers.
"""

from __future__ import annotations

import argparse
import sys
from datetime import UTC, datetime
from typing import Any

from pydantic import ValidationError
from redis import Redis
from redis.exceptions import RedisError

from worker import scratch
from worker.records import JobRecords
from worker.retention import sweep
from worker.settings import describe_invalid_settings, get_settings
from worker.storage import StorageError, open_storage


def _when(text: str) -> float:
    """Unix seconds, or an ISO 8601 date/time (UTC unless it names an offset)."""
    try:
        return float(text)
    except ValueError:
        pass
    try:
        moment = datetime.fromisoformat(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a time: {text!r} (Unix seconds or ISO 8601)") from None
    if moment.tzinfo is None:
        moment = moment.replace(tzinfo=UTC)
    return moment.timestamp()


def add_gc_parser(subparsers: Any) -> None:
    """``selfsample gc [--dry-run] [--now WHEN]`` (:mod:`service.cli` wires it in)."""
    p = subparsers.add_parser(
        "gc",
        help="remove finished jobs older than SELFSAMPLE_RETENTION_DAYS (records and files)",
        description="Remove every finished job (succeeded, failed, canceled) that finished more than "
        "SELFSAMPLE_RETENTION_DAYS days ago: its files in the storage, then its record. Expired jobs "
        "answer 410 for 30 days. The workers run the same sweep every SELFSAMPLE_GC_INTERVAL seconds.",
    )
    p.add_argument("--dry-run", action="store_true", help="list the jobs that would be removed; remove nothing")
    p.add_argument(
        "--now",
        type=_when,
        default=None,
        metavar="WHEN",
        help="sweep as if it were WHEN (Unix seconds or ISO 8601), e.g. to see what goes next week",
    )
    p.set_defaults(func=run_gc)


def run_gc(args: argparse.Namespace) -> int:
    try:
        settings = get_settings()
    except ValidationError as exc:
        print(f"selfsample gc: invalid settings: {describe_invalid_settings(exc)}", file=sys.stderr)
        return 2
    if not settings.redis_url:
        print(
            "selfsample gc: SELFSAMPLE_REDIS_URL is not set (under `selfsample serve` its workers sweep)",
            file=sys.stderr,
        )
        return 2
    if settings.retention_days <= 0:
        print("selfsample gc: retention is off (SELFSAMPLE_RETENTION_DAYS=0); nothing removed", file=sys.stderr)
        return 0
    try:
        records = JobRecords(Redis.from_url(settings.redis_url, socket_timeout=30), settings.redis_prefix)
        report = sweep(
            records,
            open_storage(settings.storage_url, create=not args.dry_run),  # a dry run makes no folder either
            settings.retention_days,
            now=args.now,
            dry_run=args.dry_run,
        )
    except RedisError as exc:
        print(f"selfsample gc: error: the job database (Redis) failed: {exc}", file=sys.stderr)
        return 1
    except StorageError as exc:
        print(f"selfsample gc: error: the storage cannot be opened: {exc}", file=sys.stderr)
        return 1
    for folder in scratch.reclaim(settings.work_dir, dry_run=args.dry_run):
        print(
            f"selfsample gc: {'would remove' if args.dry_run else 'removed'} scratch folder {folder}", file=sys.stderr
        )
    assert report.cutoff is not None  # retention is on (checked above): the sweep had a cutoff
    cutoff = datetime.fromtimestamp(report.cutoff, tz=UTC).strftime("%Y-%m-%d %H:%M:%S UTC")
    for job_id in report.expired:
        print(job_id)
    for job_id, problem in report.failed.items():
        print(f"selfsample gc: kept job {job_id}: {problem}", file=sys.stderr)
    verb = "would remove" if args.dry_run else "removed"
    print(
        f"selfsample gc: {verb} {len(report.expired)} job(s) that finished before {cutoff} "
        f"(retention {settings.retention_days:g} days)"
        + (f"; {len(report.failed)} kept, their files could not be removed" if report.failed else ""),
        file=sys.stderr,
    )
    return 1 if report.failed else 0
