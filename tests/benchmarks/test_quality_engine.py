"""The harness drives the project's engine through its public contract."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from benchmarks.quality.cases import Case
from benchmarks.quality.methods import METHODS, RunSettings, engine_missing

pytestmark = pytest.mark.skipif(engine_missing() is not None, reason=str(engine_missing()))


def test_ours_returns_the_target_size_in_the_case_frame_and_reports_its_run():
    mesh = trimesh.creation.box(extents=(1.0, 0.6, 0.4))
    pts, _ = trimesh.sample.sample_surface(mesh, 1500, seed=0)
    case = Case(
        name="tiny",
        kind="sharp",
        mode="sharp",
        points=np.asarray(pts),
        mesh=mesh,
        noise_sigma=0.0,
        has_outliers=False,
        target_points=1800,
        description="box",
        seed=0,
    )
    settings = RunSettings(budget=5.0, overrides={"max_iterations": 10, "min_iterations": 0, "eval_interval": 5})
    out = METHODS["ours"].run(case, settings)
    assert out.points.shape == (1800, 3)
    # output stays where the input is (not in the engine's internal unit frame)
    assert np.all(np.abs(out.points.mean(axis=0)) < 0.2)
    assert 0.5 < np.ptp(out.points[:, 0]) < 1.5
    assert out.info["mode"] == "sharp" and 1 <= out.info["iterations"] <= 10
    assert out.info["overrides"]["max_iterations"] == 10
