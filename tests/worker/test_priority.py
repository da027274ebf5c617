"""A job lowers its own CPU priority (worker.job.lower_priority), so the API keeps answering
while jobs train: real processes, their real niceness and scheduler group read from /proc."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

AUTOGROUP = Path("/proc/self/autogroup")
CHILD = (
    "import os; from worker.job import lower_priority; lower_priority(7); "
    "print(os.getpriority(os.PRIO_PROCESS, 0)); "
    "print(open('/proc/self/autogroup').read().strip() if os.path.exists('/proc/self/autogroup') else '-')"
)


def _child_report(*, own_session_parent: bool) -> list[str]:
    """Run CHILD as a job would run: under a parent that leads its own session (how
    ``selfsample serve`` starts workers), or in the caller's session (a shell's worker)."""
    if own_session_parent:
        parent = f"import subprocess, sys; subprocess.run([sys.executable, '-c', {CHILD!r}], check=True)"
        argv, new_session = [sys.executable, "-c", parent], True
    else:
        argv, new_session = [sys.executable, "-c", CHILD], False
    done = subprocess.run(argv, capture_output=True, text=True, timeout=60, start_new_session=new_session, check=True)
    return done.stdout.split("\n")


@pytest.mark.skipif(not AUTOGROUP.exists(), reason="this kernel groups no sessions for the scheduler")
def test_a_job_under_a_session_leading_worker_lowers_the_whole_sessions_weight():
    nice, group = _child_report(own_session_parent=True)[:2]
    assert int(nice) >= 7
    assert group.endswith(f"nice {nice}")


def test_a_job_in_someone_elses_session_lowers_only_its_own_priority():
    before = AUTOGROUP.read_text() if AUTOGROUP.exists() else "-"
    nice, _ = _child_report(own_session_parent=False)[:2]
    assert int(nice) >= 7
    assert (AUTOGROUP.read_text() if AUTOGROUP.exists() else "-") == before  # the caller's session is untouched
