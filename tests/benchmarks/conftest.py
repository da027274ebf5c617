"""Fixtures of the quality-benchmark tests: the shared data folder, or a skip."""

from __future__ import annotations

from pathlib import Path

import pytest

from benchmarks.quality.cases import data_dir


@pytest.fixture(scope="session")
def shared_data() -> Path:
    root = data_dir()
    if not (root / "fandisk.obj").is_file() or not (root / "spot.obj").is_file():
        pytest.skip(f"shared data folder {root} is absent (fandisk.obj/spot.obj needed)")
    return root
