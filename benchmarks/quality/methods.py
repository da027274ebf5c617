"""Every method the harness can run, behind one small interface.

A method maps a case's input to an output cloud in the same frame. Each one
says up front why it cannot run (``skip_reason``: CGAL absent, the engine not
importable, the method meaningless for the case), so a partial environment
still produces a partial report instead of a traceback.
"""

from __future__ import annotations

import importlib
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import baselines
from .cases import Case


@dataclass(frozen=True)
class RunSettings:
    """What the command line passes to every method."""

    budget: float = 120.0  # seconds of engine training per case
    seed: int = 0
    device: str = "auto"
    overrides: dict[str, Any] = field(default_factory=dict)  # extra JobParams fields for tuning


@dataclass(frozen=True)
class MethodOutput:
    points: np.ndarray
    seconds: float
    info: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Method:
    name: str
    description: str
    run_fn: Callable[[Case, RunSettings], tuple[np.ndarray, dict[str, Any]]]
    kinds: tuple[str, ...] = ("sharp", "sparse", "denoise", "real")
    needs: Callable[[], str | None] = lambda: None

    def skip_reason(self, case: Case) -> str | None:
        if case.kind not in self.kinds:
            return f"not run on {case.kind} cases"
        return self.needs()

    def run(self, case: Case, settings: RunSettings) -> MethodOutput:
        start = time.perf_counter()
        points, info = self.run_fn(case, settings)
        return MethodOutput(np.asarray(points, dtype=np.float64), time.perf_counter() - start, info)


def engine_missing() -> str | None:
    """Why the project's engine cannot run here, or None."""
    try:
        for name in ("selfsample.io", "selfsample.pipeline"):
            importlib.import_module(name)
    except ImportError as exc:
        return f"selfsample.pipeline not importable yet ({exc})"
    return None


def run_engine(case: Case, settings: RunSettings, mode: str) -> tuple[np.ndarray, dict[str, Any]]:
    """The project's method with its default settings, at the case's target size."""
    result = consolidate_case(case, settings, mode)
    info = {
        "mode": mode,
        "stop_reason": getattr(result.stop_reason, "value", str(result.stop_reason)),
        "iterations": int(result.iterations),
        "train_seconds": float(result.train_seconds),
        "device": str(result.device),
        "overrides": dict(settings.overrides),
        "subset_size": int(getattr(result, "subset_size", 0)),
        "balanced": bool(getattr(result, "balanced", True)),
    }
    return result.points, info


def consolidate_case(case: Case, settings: RunSettings, mode: str) -> Any:
    """The engine's whole result (points, oriented normals, run figures) for the case."""
    from selfsample.io import PointCloud
    from selfsample.params import JobParams
    from selfsample.pipeline import consolidate

    options = {
        "mode": mode,
        "time_budget": settings.budget,
        "points": case.target_points,
        "seed": settings.seed,
        "device": settings.device,
        **settings.overrides,
    }
    return consolidate(PointCloud(points=case.points.copy(), normals=None), JobParams(**options))


def _cgal(fn: Callable[[Case], np.ndarray]) -> Callable[[Case, RunSettings], tuple[np.ndarray, dict[str, Any]]]:
    return lambda case, _settings: (fn(case), {})


METHODS: dict[str, Method] = {
    m.name: m
    for m in (
        Method("input", "the input itself", lambda case, _s: (case.points, {})),
        Method(
            "wlop",
            "CGAL WLOP, 100% of the input, density weights on",
            _cgal(lambda c: baselines.wlop(c.points, outliers=c.has_outliers)),
            needs=baselines.cgal_missing,
        ),
        Method(
            "ear",
            "CGAL EAR: bilateral resampling + edge-aware upsampling to the target size",
            _cgal(lambda c: baselines.ear(c.points, c.target_points, outliers=c.has_outliers)),
            kinds=("sharp", "sparse", "real"),
            needs=baselines.cgal_missing,
        ),
        Method(
            "ear-edge",
            "CGAL EAR favouring edges: edge sensitivity 0.5, sharpness 30 (its best edge F in the sweep)",
            _cgal(
                lambda c: baselines.ear(
                    c.points, c.target_points, outliers=c.has_outliers, edge_sensitivity=0.5, sharpness_angle=30.0
                )
            ),
            kinds=("sharp", "real"),
            needs=baselines.cgal_missing,
        ),
        Method(
            "bilateral",
            "CGAL bilateral smoothing, 3 passes",
            _cgal(lambda c: baselines.bilateral(c.points, outliers=c.has_outliers)),
            needs=baselines.cgal_missing,
        ),
        Method(
            "jet",
            "CGAL jet smoothing",
            _cgal(lambda c: baselines.jet(c.points, outliers=c.has_outliers)),
            needs=baselines.cgal_missing,
        ),
        Method(
            "ours",
            "selfsample, the case's mode, default settings",
            lambda c, s: run_engine(c, s, c.mode),
            needs=engine_missing,
        ),
        Method(
            "ours-random",
            "selfsample with random (unbalanced) subsets: mode=denoise",
            lambda c, s: run_engine(c, s, "denoise"),
            kinds=("sharp", "sparse"),
            needs=engine_missing,
        ),
    )
}
