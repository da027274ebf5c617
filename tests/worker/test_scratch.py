"""A killed job process's scratch folder is reclaimed, a live one's never: real processes, real flocks."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

from harness import REPO
from harness.waiting import wait_until
from worker import scratch

HOLDER = """
import sys, time
from pathlib import Path
from worker import scratch
folder = Path(sys.argv[1]); folder.mkdir()
scratch.hold(folder)
(folder / "input.ply").write_bytes(b"ply")
print("held", flush=True)
time.sleep(600)
"""


def _holder(folder: Path) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen([sys.executable, "-c", HOLDER, str(folder)], env=env, stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None and proc.stdout.readline().strip() == "held"
    return proc


def test_the_folder_of_a_killed_attempt_is_reclaimed_and_a_live_ones_kept(tmp_path):
    dead, live = tmp_path / "job-a-x1", tmp_path / "job-b-x2"
    killed, running = _holder(dead), _holder(live)
    fresh = tmp_path / "job-c-x3"
    fresh.mkdir()  # created a moment ago, its lock not yet taken
    (tmp_path / "uploads").mkdir()  # the API's staging folder has its own sweep
    try:
        assert scratch.reclaim(tmp_path) == [], "nothing is dead yet"
        killed.kill()  # SIGKILL: no clean-up ran
        killed.wait(10)
        assert dead.exists()
        assert scratch.reclaim(tmp_path) == [dead]
        assert not dead.exists() and (live / "input.ply").exists() and fresh.exists()
        assert (tmp_path / "uploads").exists()
    finally:
        running.kill()
        running.wait(10)
    assert scratch.reclaim(tmp_path, dry_run=True) == [live] and live.exists(), "a dry run removes nothing"
    old = time.time() - scratch.UNLOCKED_GRACE - 1
    os.utime(fresh, (old, old))
    assert sorted(scratch.reclaim(tmp_path)) == sorted([live, fresh])
    wait_until(lambda: not live.exists(), 2, what="the reclaim")
