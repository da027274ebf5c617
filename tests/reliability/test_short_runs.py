"""The CI-sized versions of the long fuzz and load runs in ``benchmarks/reliability``."""

from __future__ import annotations

import base64
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from harness import REPO

pytestmark = pytest.mark.slow


def _run(*args: str, timeout: float) -> tuple[int, list[dict]]:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    done = subprocess.run(
        [sys.executable, "-m", *args], cwd=REPO, env=env, capture_output=True, text=True, timeout=timeout
    )
    text = done.stdout
    objects, decoder, i = [], json.JSONDecoder(), 0
    while (start := text.find("{", i)) >= 0:
        obj, i = decoder.raw_decode(text, start)
        objects.append(obj)
    assert objects, done.stdout + done.stderr
    return done.returncode, objects


def _failing_inputs(kept: Path) -> str:
    """The inputs the fuzzer kept, base64 in the failure message: CI keeps nothing else."""
    return "\n".join(
        f"{p.name} ({p.stat().st_size} bytes): {base64.b64encode(p.read_bytes()[:8192]).decode()}"
        for p in sorted(kept.glob("*"))
    )


def test_short_fuzz_of_readers_and_uploads_finds_no_crash_and_no_server_error(tmp_path):
    rc, reports = _run("benchmarks.reliability.fuzz", "--seconds", "24", "--keep", str(tmp_path), timeout=240)
    readers, upload, summary = reports
    assert rc == 0, json.dumps(reports, indent=1) + "\n" + _failing_inputs(tmp_path)
    assert readers["crashes"] == 0 and readers["inputs"] > 1000
    assert upload["server_errors"] == 0 and upload["connection_failures"] == 0 and upload["inputs"] > 100
    assert summary["failed"] is False


def test_short_load_serves_polls_and_streams_without_errors_while_a_job_trains():
    rc, (report,) = _run(
        "benchmarks.reliability.load", "--seconds", "5", "--pollers", "4", "--streams", "2", timeout=240
    )
    assert rc == 0, report
    polls, streams = report["polls"], report["streams"]
    assert polls["errors"] == 0 and polls["requests"] > 50 and polls["p99_ms"] < 2000
    assert streams["errors"] == 0 and streams["opened"] >= 2 and streams["events"] >= 2
    assert report["training_iterations_during_load"] > 0, "the job kept training under load"
