"""``rq worker`` processes for tests and benchmarks: the standard command line, killable like a machine.

Workers are the same ``rq worker`` command a deployment runs (``.ci/compose_check.sh``
checks that docker-compose.yml's worker services run exactly this argument list),
with the service's worker class and the given settings in their environment.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

from redis import Redis

from harness.settings import subprocess_env
from harness.waiting import wait_until


@dataclass
class WorkerProcess:
    """One ``rq worker`` command in a subprocess (and, while busy, its horse)."""

    proc: subprocess.Popen
    log_path: Path

    def horse_pids(self) -> list[int]:
        """Children of the worker: its job process while one runs."""
        pids = []
        for stat in Path("/proc").glob("[0-9]*/stat"):
            try:
                fields = stat.read_text().rsplit(")", 1)[1].split()
            except (OSError, IndexError):
                continue
            if int(fields[1]) == self.proc.pid:
                pids.append(int(stat.parent.name))
        return pids

    def kill9(self) -> None:
        """What a machine loss looks like: horse and parent gone at once, no clean-up."""
        horses = self.horse_pids()
        self.proc.kill()
        for pid in horses:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        self.proc.wait(10)

    def stop(self) -> None:
        if self.proc.poll() is not None:
            return
        horses = self.horse_pids()
        self.proc.send_signal(signal.SIGTERM)  # warm: an idle worker exits at once
        try:
            self.proc.wait(1.5)
        except subprocess.TimeoutExpired:
            self.proc.send_signal(signal.SIGTERM)  # cold (>1 s later, or RQ ignores it): kill the job
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5)
        for pid in horses:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")


@dataclass
class WorkerFactory:
    """Starts ``rq worker`` processes for one settings object; ``stop_all`` stops every one it started."""

    settings: object
    log_dir: Path
    started: list[WorkerProcess] = field(default_factory=list)

    def start(self, wait: bool = True) -> WorkerProcess:
        from worker import queue as jobqueue

        log_path = self.log_dir / f"worker-{len(self.started)}.log"
        before = self._count(jobqueue)
        with open(log_path, "wb") as log:
            proc = subprocess.Popen(
                [sys.executable, "-m", "rq.cli", "worker", "-c", "worker.rqconfig", "-w", "worker.rqworker.Worker"],
                env=subprocess_env(self.settings),
                cwd=self.log_dir,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        handle = WorkerProcess(proc, log_path)
        self.started.append(handle)
        if wait:
            wait_until(
                lambda: self._count(jobqueue) > before or proc.poll() is not None, 60, what="the rq worker to register"
            )
            assert proc.poll() is None, handle.log()
        return handle

    def _count(self, jobqueue) -> int:
        conn = Redis.from_url(self.settings.redis_url)
        return jobqueue.live_workers(conn, self.settings)

    def stop_all(self) -> None:
        for w in self.started:
            w.stop()
