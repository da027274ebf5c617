"""Writes are atomic (:mod:`selfsample.io.atomic`): a failed write leaves the old file
and no temporary file behind."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from selfsample.io import ScanError, write_scan
from tests.engine.io.scans import cloud


def test_written_file_is_readable_by_others_like_a_plain_open(tmp_path):
    path = write_scan(tmp_path / "out.ply", cloud())
    assert path.stat().st_mode & 0o777 == 0o644


def test_write_into_a_missing_folder_is_a_scan_error(tmp_path):
    with pytest.raises(ScanError, match="does not exist"):
        write_scan(tmp_path / "nope" / "out.ply", cloud())


def test_write_over_a_directory_fails_and_removes_its_temp_file(tmp_path):
    (tmp_path / "out.ply").mkdir()
    with pytest.raises(ScanError, match="cannot write"):
        write_scan(tmp_path / "out.ply", cloud())
    assert [p.name for p in tmp_path.iterdir()] == ["out.ply"]
    assert (tmp_path / "out.ply").is_dir()


@pytest.mark.parametrize("name", ["out.ply", "out.xyz"])
def test_write_that_fails_midway_keeps_the_old_file_and_leaves_no_temp(tmp_path, name):
    """A file-size limit makes the OS refuse the write half way, as a full disk would."""
    target = tmp_path / name
    target.write_text("old contents\n")
    script = textwrap.dedent(
        f"""
        import resource, signal, sys
        import numpy as np
        from selfsample.io import ScanError, write_scan
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (20000, resource.RLIM_INFINITY))
        try:
            write_scan({str(target)!r}, np.random.default_rng(0).normal(size=(50000, 3)))
        except ScanError as exc:
            print("ScanError:", exc)
            sys.exit(3)
        """
    )
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert run.returncode == 3, run.stderr
    assert "cannot write" in run.stdout
    assert [p.name for p in tmp_path.iterdir()] == [name]
    assert target.read_text() == "old contents\n"
