"""The speed benchmark (benchmarks/speed/training.py) times the pre-issue engine from its own commit, beside today's."""

from __future__ import annotations

import pytest

from benchmarks.speed.training import BEFORE_COMMIT, run_child, unpack_before


def test_the_before_engine_runs_the_pre_issue_commits_own_code_beside_todays(tmp_path):
    before = unpack_before(tmp_path)
    if before is None:
        pytest.skip(f"no git history with commit {BEFORE_COMMIT} in this checkout")
    network = (before / "selfsample" / "network.py").read_text()
    assert "pair_layers: int = 3" in network  # the pre-issue network: three MLP layers per pair
    figures = {
        engine: run_child("cpu", 256, 2, 2, 1, engine, before if engine == "before" else None)
        for engine in ("before", "after")
    }
    for engine, r in figures.items():
        assert r["engine"] == engine and r["subset"] == 256
        assert r["it_per_s"] > 0 and r["point_it_per_s"] == pytest.approx(2 * 256 * r["it_per_s"])
