"""kill -9 workers at every stage of a job's life and check that nothing was lost.

A *kill plan* names, for one job, the stages at which its worker dies and how:

* ``worker``: the ``rq worker`` parent and its job process at once (a machine
  loss); another worker is started and RQ's abandoned-job sweep re-queues it;
* ``horse``: only the job process (the OOM killer); its live parent re-queues it.

Stages: ``preparing`` (the job process is fetching and labelling the scan),
``training`` (a random iteration), ``synthesising`` and ``writing`` (the
results are being written, a random few milliseconds in). After each kill the
storage is checked for partial files, and while the next attempt trains its
iteration must never fall below the checkpoint that was stored at the kill.

Run the long version (the figures in docs/reliability.md)::

    python -m benchmarks.reliability.chaos --jobs 5 --seed 1 --redis-restarts 5

It ends with Redis restarts (SIGTERM, AOF on, as in docker-compose.yml) while
jobs are queued and running, and counts the jobs that were lost.

The CI version is ``tests/reliability/test_worker_kills.py``.
"""

from __future__ import annotations

import argparse
import json
import random
import tempfile
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from redis import Redis

STAGES = ("preparing", "training", "synthesising", "writing")
KINDS = ("worker", "horse")

CHAOS_JOB = {
    "mode": "sharp",
    "points": "60000",
    "max_iterations": "60",
    "min_iterations": "60",
    "eval_interval": "5",
    "subset_size": "128",
    "batch_size": "1",
    "time_budget": "300",
    "device": "cpu",
    # The flat points' bilateral pass without the crease projection, and no
    # 2x oversampling for edge weighting: synthesis still takes seconds (it
    # is hit every time), but 4 s rather than 16 s, and the CI test
    # synthesises three times.
    "post_filter": "bilateral_flat",
    "edge_weight": "1",
}
"""Seconds of work per attempt, with a synthesis and a result write long enough to be hit."""


@dataclass
class Kill:
    stage: str
    kind: str
    attempt: int
    iteration: int | None
    checkpoint_iteration: int | None
    seconds_to_next_attempt: float | None = None


@dataclass
class JobOutcome:
    job_id: str
    kills: list[Kill] = field(default_factory=list)
    state: str | None = None
    error: str | None = None
    attempts: int = 0
    resumed_from: int | None = None
    iterations: int | None = None
    result_points: int | None = None
    partial_files: list[str] = field(default_factory=list)
    stray_temporaries: int = 0
    regressions: list[str] = field(default_factory=list)

    @property
    def survived(self) -> bool:
        return self.state == "succeeded" and not self.partial_files and not self.regressions


def checkpoint_iteration(path: Path) -> int | None:
    """The iteration a stored checkpoint resumes from (None when there is none)."""
    if not path.is_file():
        return None
    import torch  # only here: the caller may not need torch otherwise

    return int(torch.load(path, map_location="cpu", weights_only=False)["iteration"])


def visible_problems(job_dir: Path, expected_points: int) -> tuple[list[str], int]:
    """(files under a final name that do not parse completely, count of hidden temporaries)."""
    from selfsample.io import ScanError, read_scan

    problems, temporaries = [], 0
    for path in sorted(job_dir.glob("*")) if job_dir.is_dir() else []:
        if path.name.startswith("."):
            temporaries += 1
            continue
        try:
            if path.suffix in (".ply", ".xyz"):
                cloud = read_scan(path, min_points=1)
                if path.stem == "result" and len(cloud) != expected_points:
                    problems.append(f"{path.name}: {len(cloud)} points, expected {expected_points}")
            elif path.suffix == ".json":
                json.loads(path.read_text())
            elif path.suffix == ".pt":
                checkpoint_iteration(path)
        except (ScanError, ValueError, RuntimeError, EOFError, KeyError) as exc:
            problems.append(f"{path.name}: {exc}")
    return problems, temporaries


class Chaos:
    """Drives one job at a time through a kill plan against real workers."""

    def __init__(self, settings, factory, *, poll: float = 0.003, rng: random.Random | None = None) -> None:
        from worker.records import JobRecords
        from worker.storage import open_storage

        self.settings = settings
        self.factory = factory
        self.poll = poll
        self.rng = rng or random.Random(0)
        self.conn = Redis.from_url(settings.redis_url)
        self.records = JobRecords(self.conn, settings.redis_prefix)
        self.storage = open_storage(settings.storage_url)
        self.storage_root = Path(settings.storage_url)
        self.work_root = Path(settings.work_dir).expanduser().resolve()

    # -- workers ----------------------------------------------------------------

    def live_workers(self) -> list:
        return [w for w in self.factory.started if w.proc.poll() is None]

    def ensure_worker(self) -> None:
        if not self.live_workers():
            self.factory.start()

    def _busy_worker(self, timeout: float = 30.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for w in self.live_workers():
                if w.horse_pids():
                    return w
            time.sleep(self.poll)
        raise AssertionError("no worker is running a job")

    def _kill(self, kind: str) -> None:
        import os
        import signal

        worker = self._busy_worker()
        if kind == "worker":
            worker.kill9()
            self.factory.start(wait=False)  # the machine that takes over
        else:
            for pid in worker.horse_pids():
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass

    # -- one job ----------------------------------------------------------------

    def submit(self, scan: Path, params: dict[str, str]) -> str:
        from worker.request import JobRequest
        from worker.submission import create_job

        job_id = uuid.uuid4().hex
        create_job(
            self.conn,
            self.records,
            self.storage,
            self.settings,
            job_id=job_id,
            input_path=scan,
            fmt=scan.suffix.lstrip("."),
            params=JobRequest.model_validate(params),
            input_info={"filename": scan.name},
        )
        return job_id

    def run(
        self, scan: Path, plan: list[tuple[str, str]], params: dict[str, str] | None = None, timeout: float = 300.0
    ) -> JobOutcome:
        """Submit a job, kill its worker at each (stage, kind) of ``plan``, wait for its end."""
        params = params or CHAOS_JOB
        self.ensure_worker()
        job_id = self.submit(scan, params)
        outcome = JobOutcome(job_id)
        job_dir = self.storage_root / "jobs" / job_id
        expected = int(params["points"])
        max_it = int(params["max_iterations"])
        floor: int | None = None  # the checkpoint the current attempt must not fall below
        seen_dirs: set[Path] = set()
        deadline = time.monotonic() + timeout
        for attempt, (stage, kind) in enumerate(plan, start=1):
            target = self.rng.randint(6, max(6, max_it - 6)) if stage == "training" else None
            record = self._wait_for(job_id, attempt, stage, target, seen_dirs, floor, outcome, deadline)
            if record is None:  # the job ended before the stage was reached
                break
            if stage == "writing":
                time.sleep(self.rng.uniform(0, 0.08))
            self._kill(kind)
            killed_at = time.monotonic()
            seen_dirs.update(self.work_root.glob(f"{job_id}-*"))
            ckpt = checkpoint_iteration(job_dir / "checkpoint.pt")
            iteration = (record.progress or {}).get("iteration")
            outcome.kills.append(Kill(stage, kind, attempt, iteration, ckpt))
            problems, _ = visible_problems(job_dir, expected)
            outcome.partial_files += [f"after kill {attempt} ({stage}): {p}" for p in problems]
            floor = ckpt
            self._wait_attempt(job_id, attempt + 1, deadline)
            outcome.kills[-1].seconds_to_next_attempt = round(time.monotonic() - killed_at, 2)
        record = self._wait_end(job_id, floor, outcome, deadline)
        outcome.state = record.state.value
        outcome.error = record.error
        outcome.attempts = record.attempts
        outcome.resumed_from = record.resumed_from
        if record.result:
            outcome.iterations = record.result.get("iterations")
            outcome.result_points = record.result.get("points")
        problems, outcome.stray_temporaries = visible_problems(job_dir, expected)
        outcome.partial_files += [f"at the end: {p}" for p in problems]
        return outcome

    def _check_floor(self, record, attempt: int, floor: int | None, outcome: JobOutcome) -> None:
        """A resumed attempt that trains below the stored checkpoint restarted from scratch."""
        if floor is None or record.attempts != attempt or record.state.value != "training":
            return
        it = (record.progress or {}).get("iteration") or 0
        if it < floor:
            outcome.regressions.append(f"attempt {attempt} trained at iteration {it} below checkpoint {floor}")

    def _reached(self, record, stage: str, target: int | None, seen_dirs: set[Path]) -> bool:
        state = record.state.value
        if stage == "preparing":
            return state == "preparing"
        if stage == "training":
            return state == "training" and (record.progress or {}).get("iteration", 0) >= (target or 0)
        if stage == "synthesising":
            return state == "synthesising"
        fresh = [d for d in self.work_root.glob(f"{record.id}-*") if d not in seen_dirs]
        return state == "synthesising" and any((d / "out").is_dir() for d in fresh)

    def _wait_for(self, job_id, attempt, stage, target, seen_dirs, floor, outcome, deadline):
        while time.monotonic() < deadline:
            record = self.records.get(job_id)
            if record.state.terminal:
                return None
            if record.attempts == attempt:
                self._check_floor(record, attempt, floor, outcome)
                if self._reached(record, stage, target, seen_dirs):
                    return record
            time.sleep(self.poll)
        raise AssertionError(f"job {job_id} never reached {stage} in attempt {attempt}")

    def _wait_attempt(self, job_id: str, attempt: int, deadline: float) -> None:
        while time.monotonic() < deadline:
            record = self.records.get(job_id)
            if record.attempts >= attempt or record.state.terminal:
                return
            self.ensure_worker()
            time.sleep(0.05)
        raise AssertionError(f"job {job_id} was not restarted after a kill")

    def _wait_end(self, job_id, floor, outcome, deadline):
        while time.monotonic() < deadline:
            record = self.records.get(job_id)
            if record.state.terminal:
                return record
            self._check_floor(record, record.attempts, floor, outcome)
            time.sleep(0.02)
        raise AssertionError(f"job {job_id} did not finish")


def redis_restarts(
    stack, scan: Path, restarts: int, jobs: int, params: dict[str, str] | None = None, timeout: float = 600.0
) -> dict[str, Any]:
    """Restart Redis (SIGTERM, as `docker restart` does; AOF on) ``restarts`` times while
    ``jobs`` jobs are queued and running; count the jobs that did not succeed."""
    chaos = Chaos(stack.settings, stack.workers)
    chaos.ensure_worker()
    params = params or {**CHAOS_JOB, "points": "3000"}
    ids = [chaos.submit(scan, params) for _ in range(jobs)]
    deadline = time.monotonic() + timeout
    done_restarts = 0
    running_at_restart = []
    while done_restarts < restarts and time.monotonic() < deadline:
        records = [chaos.records.get(i) for i in ids]
        running = [r.id for r in records if r.state.running]
        if running or all(r.state.terminal for r in records):
            running_at_restart.append(len(running))
            stack.redis.restart(down_seconds=1.0)
            done_restarts += 1
            time.sleep(chaos.rng.uniform(0.5, 3.0))
        time.sleep(0.05)
    while time.monotonic() < deadline:
        records = [chaos.records.get(i) for i in ids]
        if all(r is not None and r.state.terminal for r in records):
            break
        time.sleep(0.2)
    records = [chaos.records.get(i) for i in ids]
    return {
        "redis_restarts": done_restarts,
        "jobs_running_at_each_restart": running_at_restart,
        "redis_jobs": jobs,
        "redis_jobs_succeeded": sum(1 for r in records if r is not None and r.state.value == "succeeded"),
        "jobs_lost": sum(1 for r in records if r is None or r.state.value != "succeeded"),
        "workers_that_exited": sum(1 for w in stack.workers.started if w.proc.poll() is not None),
    }


def random_plan(rng: random.Random, kills: int) -> list[tuple[str, str]]:
    """Kills in stage order (a kill can only hit a stage the job has not passed)."""
    stages = sorted(rng.choices(STAGES, k=kills), key=STAGES.index)
    return [(s, rng.choice(KINDS)) for s in stages]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--jobs", type=int, default=5, help="jobs to run, one after the other")
    parser.add_argument("--kills", type=int, default=4, help="kills per job")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--redis-restarts", type=int, default=5, help="Redis restarts after the kills")
    parser.add_argument("--redis-jobs", type=int, default=4, help="jobs queued and running across them")
    args = parser.parse_args(argv)

    from benchmarks.reliability.stack import Stack
    from harness.shapes import write_cube

    rng = random.Random(args.seed)
    with tempfile.TemporaryDirectory(prefix="chaos-") as tmp, Stack(Path(tmp), max_retries=args.kills + 2) as stack:
        chaos = Chaos(stack.settings, stack.workers, rng=rng)
        scan = write_cube(Path(tmp) / "cube.ply")
        outcomes = []
        for n in range(args.jobs):
            plan = random_plan(rng, args.kills) if n else [(s, KINDS[i % 2]) for i, s in enumerate(STAGES)]
            started = time.monotonic()
            out = chaos.run(scan, plan)
            outcomes.append(out)
            print(
                f"job {n + 1}: {out.state} after {len(out.kills)} kills "
                f"({', '.join(f'{k.stage}/{k.kind}@{k.iteration}' for k in out.kills)}), "
                f"resumed_from={out.resumed_from}, attempts={out.attempts}, "
                f"partial={len(out.partial_files)}, regressions={len(out.regressions)}, "
                f"{time.monotonic() - started:.0f} s",
                flush=True,
            )
            for problem in out.partial_files + out.regressions:
                print("   ", problem)
        restarts = redis_restarts(stack, scan, args.redis_restarts, args.redis_jobs) if args.redis_restarts else {}
    kills = sum(len(o.kills) for o in outcomes)
    survived = sum(len(o.kills) for o in outcomes if o.survived)
    waits = sorted(
        k.seconds_to_next_attempt for o in outcomes for k in o.kills if k.seconds_to_next_attempt is not None
    )
    by_stage = {s: sum(1 for o in outcomes for k in o.kills if k.stage == s) for s in STAGES}
    print(
        json.dumps(
            {
                "jobs": len(outcomes),
                "jobs_succeeded": sum(o.state == "succeeded" for o in outcomes),
                "kills": kills,
                "kills_survived": survived,
                "kills_by_stage": by_stage,
                "partial_files_seen": sum(len(o.partial_files) for o in outcomes),
                "training_regressions": sum(len(o.regressions) for o in outcomes),
                "stray_temporaries": sum(o.stray_temporaries for o in outcomes),
                "restart_seconds_max": max(waits) if waits else None,
                **restarts,
            },
            indent=2,
        )
    )
    return 0 if all(o.survived for o in outcomes) and not restarts.get("jobs_lost") else 1


if __name__ == "__main__":
    raise SystemExit(main())
