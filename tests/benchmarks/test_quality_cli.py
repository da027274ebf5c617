"""The benchmark's command line, end to end, on a stand-in mesh.

A box exported as ``fandisk.obj`` into a temporary data folder makes the
sharp case without the shared data, so these tests always run. One real
run (a subprocess, as a person would type it) is shared by the tests that
read its output; option errors go through ``main`` in-process.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import trimesh

from benchmarks.quality.__main__ import main

REPO = Path(__file__).resolve().parents[2]


def cli(*args: str) -> subprocess.CompletedProcess:
    """The real command line; cases of 2000 points keep each run to seconds."""
    return subprocess.run(
        [sys.executable, "-m", "benchmarks.quality", "--points", "2000", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )


@pytest.fixture(scope="module")
def box_data(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("data")
    trimesh.creation.box(extents=(1.0, 0.6, 0.4)).export(folder / "fandisk.obj")
    return folder


@pytest.fixture(scope="module")
def first_run(tmp_path_factory, box_data) -> tuple[Path, subprocess.CompletedProcess]:
    out = tmp_path_factory.mktemp("run") / "out"
    done = cli("--out", str(out), "--data", str(box_data), "--cases", "sharp,sparse", "--methods", "input")
    return out, done


def test_a_run_writes_results_report_and_figures(first_run):
    out, done = first_run
    assert done.returncode == 0, done.stderr
    row = json.loads((out / "results.json").read_text())["runs"]["sharp"]["input"]
    assert row["status"] == "ok"
    assert row["metrics"]["n_out"] == 2000
    assert 0.0 < row["metrics"]["f@0.005"] < 1.0
    assert (out / "cases" / "sharp.xyz").is_file()
    report = (out / "REPORT.md").read_text()
    assert "## Sharp features" in report and "| input |" in report
    assert (out / "figures" / "sharp-views.png").is_file()
    assert "| input |" in done.stdout


def test_a_case_without_its_data_is_skipped_with_the_reason(first_run):
    out, done = first_run
    skipped = json.loads((out / "results.json").read_text())["skipped_cases"]
    assert "spot.obj is absent" in skipped["sparse"]
    assert "skip case sparse" in done.stderr
    assert "spot.obj is absent" in (out / "REPORT.md").read_text()


def test_report_only_rebuilds_from_saved_results_and_a_partial_run_keeps_old_rows(first_run, box_data, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(first_run[0], out)
    (out / "REPORT.md").unlink()
    assert main(["--out", str(out), "--report-only"]) == 0
    assert "| input |" in (out / "REPORT.md").read_text()
    done = cli("--out", str(out), "--data", str(box_data), "--cases", "sharp", "--methods", "jet")
    assert done.returncode == 0, done.stderr
    runs = json.loads((out / "results.json").read_text())["runs"]["sharp"]
    assert set(runs) == {"input", "jet"}


def test_rows_of_a_case_built_at_another_size_are_dropped(first_run, box_data, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(first_run[0], out)
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "benchmarks.quality",
            "--points",
            "1000",
            "--out",
            str(out),
            "--data",
            str(box_data),
            "--cases",
            "sharp",
            "--methods",
            "jet",
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    assert "earlier rows are dropped" in done.stderr
    results = json.loads((out / "results.json").read_text())
    assert set(results["runs"]["sharp"]) == {"jet"}
    assert results["cases"]["sharp"]["n"] == 1000


@pytest.mark.parametrize(
    "args, message",
    [
        (("--cases", "sharpish"), "unknown case sharpish"),
        (("--methods", "input,magic"), "unknown method magic"),
        (("--budget", "0"), "--budget must be positive"),
        (("--param", "lr"), "expected KEY=VALUE"),
        (("--points", "10"), "at least 500"),
    ],
)
def test_bad_options_exit_with_a_message_not_a_traceback(tmp_path, capsys, args, message):
    with pytest.raises(SystemExit) as exit_:
        main(["--out", str(tmp_path / "out"), *args])
    assert exit_.value.code == 2
    assert message in capsys.readouterr().err


def test_report_only_without_results_says_so(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["--out", str(tmp_path / "empty"), "--report-only"])
    assert exit_.value.code == 2
    assert "no results" in capsys.readouterr().err
