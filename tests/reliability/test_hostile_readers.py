"""The PLY and XYZ readers against hostile files: a cloud or a clean ScanError, fast, in bounded memory.

Hypothesis draws a valid seed of every layout (binary and text PLY, meshes,
XYZ/CSV/TXT/PTS) and breaks it one to three ways: truncation, flipped or
inserted bytes, a huge or negative declared count, a wrong property type,
NaN/inf/overflowing numbers, very long lines, non-UTF-8 bytes, garbage.
The mutations live in :mod:`benchmarks.reliability.corpus`, shared with the
fuzzer (``python -m benchmarks.reliability.fuzz``).
"""

from __future__ import annotations

import random
import time
import tracemalloc
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from benchmarks.reliability.corpus import MUTATIONS, seeds
from selfsample.io import MIN_POINTS, ScanError, read_scan

SEEDS = seeds()
MAX_POINTS = 100_000
EXAMPLES = settings(
    max_examples=300,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


@st.composite
def hostile_files(draw) -> tuple[str, bytes]:
    name = draw(st.sampled_from(sorted(SEEDS)))
    data = SEEDS[name]
    rnd = random.Random(draw(st.integers(0, 2**32)))
    for mutation in draw(st.lists(st.sampled_from(MUTATIONS), min_size=1, max_size=3)):
        data = mutation(data, rnd)
    return name, data


def read_measured(path: Path, **kwargs):
    """(cloud or ScanError, seconds, peak bytes Python and numpy allocated meanwhile)."""
    tracemalloc.start()
    started = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # numpy's notes about empty lines are not failures
            outcome = read_scan(path, **kwargs)
    except ScanError as exc:
        outcome = exc
    finally:
        seconds = time.perf_counter() - started
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    return outcome, seconds, peak


@EXAMPLES
@given(hostile_files())
def test_a_hostile_file_gives_a_cloud_or_a_clean_scan_error(tmp_path, drawn):
    name, data = drawn
    path = tmp_path / name
    path.write_bytes(data)
    outcome, seconds, peak = read_measured(path, max_points=MAX_POINTS)
    if isinstance(outcome, ScanError):
        message = str(outcome)
        assert message.startswith(name) and "Traceback" not in message
    else:
        pts = outcome.points
        assert pts.dtype == np.float64 and pts.ndim == 2 and pts.shape[1] == 3
        assert MIN_POINTS <= len(pts) <= MAX_POINTS and np.isfinite(pts).all()
        if outcome.normals is not None:
            assert outcome.normals.shape == pts.shape and np.isfinite(outcome.normals).all()
    assert seconds < 5, f"{seconds:.1f} s for {len(data)} bytes"
    assert peak < 64 * len(data) + 16 * 2**20, f"{peak / 2**20:.0f} MiB for {len(data)} bytes"


HEAD = "ply\nformat {fmt} 1.0\nelement vertex {n}\nproperty float x\nproperty float y\nproperty float z\n"


@pytest.mark.parametrize("count", [10**12, 10**9, 2**63, 10**30])
@pytest.mark.parametrize("fmt", ["binary_little_endian", "ascii"])
@pytest.mark.parametrize("element", ["vertex", "face"])
def test_a_huge_declared_count_is_refused_without_allocating(tmp_path, count, fmt, element):
    n_vertex = count if element == "vertex" else 200
    header = HEAD.format(fmt=fmt, n=n_vertex)
    if element == "face":
        header += f"element face {count}\nproperty list uchar int vertex_indices\n"
    body = np.random.default_rng(0).random((200, 3)).astype("<f4")
    data = (header + "end_header\n").encode() + (
        body.tobytes() if fmt != "ascii" else "".join("{:f} {:f} {:f}\n".format(*r) for r in body).encode()
    )
    path = tmp_path / "huge.ply"
    path.write_bytes(data)
    outcome, seconds, peak = read_measured(path)
    if element == "vertex":
        assert isinstance(outcome, ScanError) and "declares" in str(outcome)
    else:  # a scan needs its vertices only: the face element after them is never read
        assert not isinstance(outcome, ScanError) and len(outcome) == 200
    assert peak < 2 * 2**20 and seconds < 1


def test_the_point_limit_is_checked_before_the_vertices_are_read(tmp_path):
    path = tmp_path / "big.ply"
    path.write_bytes(HEAD.format(fmt="binary_little_endian", n=50_000).encode() + b"end_header\n" + b"\0" * 600_000)
    outcome, _, peak = read_measured(path, max_points=10_000)
    assert isinstance(outcome, ScanError) and "more than the maximum of 10000" in str(outcome)
    assert peak < 2**20


def test_a_header_that_never_ends_is_refused_quickly(tmp_path):
    path = tmp_path / "endless.ply"
    path.write_bytes(b"ply\nformat ascii 1.0\ncomment " + b"A" * 5_000_000)
    outcome, seconds, _ = read_measured(path)
    assert isinstance(outcome, ScanError) and "end_header" in str(outcome)
    assert seconds < 1


def test_a_very_wide_xyz_row_does_not_preallocate_the_point_limit(tmp_path):
    """numpy's loadtxt sizes its buffer as max_rows x first-row width: 10M x 30k values = TBs."""
    path = tmp_path / "wide.xyz"
    path.write_bytes(b"1 " * 30_000 + b"\n" + b"1 2 3\n" * 200)
    outcome, seconds, peak = read_measured(path, max_points=10_000_000)
    assert isinstance(outcome, ScanError) and "values" in str(outcome)
    path.write_bytes(b"1 2 3 " * 40 + b"\n" + b"1 2 3 " * 40 + b"\n")
    outcome, seconds, peak = read_measured(path, max_points=10_000_000)
    assert isinstance(outcome, ScanError) and peak < 4 * 2**20


@pytest.mark.parametrize("content", [b"nan 1 2\n", b"1 inf 2\n", b"1 2 -inf\n", b"1e400 0 0\n"])
def test_nan_and_infinite_coordinates_name_the_line(tmp_path, content):
    lines = [f"{i} {i % 7} {i % 3}\n".encode() for i in range(150)]
    lines[42] = content
    path = tmp_path / "bad.xyz"
    path.write_bytes(b"".join(lines))
    with pytest.raises(ScanError, match="line 43"):
        read_scan(path)


def test_coordinates_beyond_any_unit_are_refused_before_they_overflow_the_engine(tmp_path):
    path = tmp_path / "far.xyz"
    rows = np.random.default_rng(0).random((150, 3)) * 1e300
    path.write_text("".join("{:.17g} {:.17g} {:.17g}\n".format(*r) for r in rows))
    with pytest.raises(ScanError, match="beyond any scan's range"):
        read_scan(path)
