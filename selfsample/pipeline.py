"""consolidate(): the whole method on one cloud, from input points to output points.

    cloud --frame--> unit cloud --labels--> sampler --train--> G --synthesise--> output

This is the engine's one entry point for the CLI, the worker and the
benchmarks; everything it needs arrives as arguments and everything it
reports leaves through the progress callback.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from selfsample.events import JobCanceled, ProgressCallback, ProgressEvent, Stage, StopReason, StopRequest
from selfsample.frame import fit_frame
from selfsample.io import PointCloud
from selfsample.labels import density, estimate_normals, label_points
from selfsample.params import JobParams, Mode, default_output_points, default_subset_size, default_target_size
from selfsample.sampling import SubsetSampler
from selfsample.strays import keep_supported
from selfsample.synthesis import synthesise
from selfsample.train import TrainConfig, Trainer, pick_device

# Below this many positives a balanced target cannot be filled with
# distinct feature points, so the sampler falls back to uniform random
# subsets (the paper's advice for low-resolution inputs).
MIN_POSITIVES = 64
NORMAL_K = 16
STRAY_MARGIN = 0.03         # synthesise this much more, so strays can go
SPARSE_MAX_P_TARGET = 0.9   # the candle demo's p_T: never ask for more


@dataclass
class ConsolidationResult:
    points: np.ndarray                  # (N, 3) float64, the input's coordinates and units
    normals: np.ndarray                 # (N, 3) float32 PCA normals of the output
    labels: np.ndarray                  # (n_input,) bool, positives of the input
    history: list[dict[str, Any]]       # one Evaluation dict per novelty evaluation
    stop_reason: StopReason
    iterations: int
    train_seconds: float
    resumed_from: int | None
    input_points: int
    device: str
    subset_size: int = 0
    target_size: int = 0
    balanced: bool = True               # False when the uniform fallback was used
    params: dict[str, Any] = field(default_factory=dict)


def label_cloud(cloud: PointCloud, params: JobParams) -> np.ndarray:
    """The input's positive/negative labels, as the sampler will balance them."""
    p = params.resolved()
    unit = fit_frame(cloud.points).to_unit(cloud.points)
    if p.mode is Mode.denoise:
        return np.zeros(len(unit), dtype=bool)
    return label_points(unit, p.mode, p.k, p.seed)


def resolve_subset_size(params: JobParams, n_points: int, device: str = "cpu") -> int:
    """The requested size, or the default for the device, never more than
    half the input (source and target must be disjoint)."""
    size = params.subset_size or default_subset_size(n_points, cap=8192 if device == "cuda" else 2048)
    return max(1, min(size, n_points // 2))


def sparse_target_share(unit: np.ndarray, labels: np.ndarray, k: int) -> float:
    """The share of the *surface* the positives (sparse points) cover.

    A point stands for a patch of area ~ r_k^2 (r_k its k-th neighbour
    distance, from the density k / r_k^3). A target with this share of
    positives is uniform over the surface, which is what sparse mode is
    for. A fixed p_T = 0.9 instead asks for 90% of the points in the sparse
    region whatever its size: on a sphere whose sparse half held 9% of the
    points, the output put 56% of its points there (an overshoot, not a
    uniform cloud), and the long moves it took left the surface.
    """
    area = (k / density(unit, k)) ** (2.0 / 3.0)
    return float(area[labels].sum() / area.sum())


def resolve_target_size(params: JobParams, n_points: int, subset_size: int, n_positives: int | None) -> int:
    """The requested target size, or the default, within what the input allows."""
    if params.target_size is not None:
        return max(subset_size, min(params.target_size, n_points - subset_size))
    p_target = params.p_target if n_positives is not None else None
    return default_target_size(n_points, subset_size, n_positives or 0, p_target)


def train_config(p: JobParams, subset_size: int, target_size: int | None = None) -> TrainConfig:
    """TrainConfig from resolved JobParams."""
    return TrainConfig(
        subset_size=subset_size,
        target_size=target_size,
        batch_size=p.batch_size,
        lr=p.lr,
        max_iterations=p.max_iterations,
        min_iterations=p.min_iterations,
        time_budget=p.time_budget,
        eval_interval=p.eval_interval,
        patience=p.patience,
        p_target=p.p_target,
        p_source=p.p_source,
        seed=p.seed,
    )


def consolidate(
    cloud: PointCloud,
    params: JobParams,
    *,
    on_event: ProgressCallback | None = None,
    should_stop: StopRequest | None = None,
    checkpoint_path: Path | None = None,
    checkpoint_every: int = 200,
) -> ConsolidationResult:
    """Train G on ``cloud`` and synthesise the consolidated cloud.

    Resumes from ``checkpoint_path`` when it exists. Raises JobCanceled when
    ``should_stop`` asked to stop; ScanError-free: the cloud is already valid.
    """
    emit = on_event or (lambda ev: None)
    p = params.resolved()
    device = pick_device(p.device)
    n = len(cloud.points)
    emit(ProgressEvent(stage=Stage.preparing, max_iterations=p.max_iterations, message="labelling points"))
    frame = fit_frame(cloud.points)
    unit = frame.to_unit(cloud.points)
    labels = label_cloud(cloud, p)
    balanced = p.mode is not Mode.denoise and MIN_POSITIVES <= labels.sum() <= n - MIN_POSITIVES
    if balanced and p.mode is Mode.sparse and params.p_target is None:
        share = sparse_target_share(unit, labels, p.k)
        p = p.model_copy(update={"p_target": float(np.clip(share, p.p_source, SPARSE_MAX_P_TARGET))})
    subset_size = resolve_subset_size(p, n, device.type)
    target_size = resolve_target_size(p, n, subset_size, int(labels.sum()) if balanced else None)
    trainer = Trainer(unit, labels if balanced else None, train_config(p, subset_size, target_size), device)
    outcome = trainer.run(emit, should_stop, checkpoint_path, checkpoint_every)
    if outcome.stop_reason is StopReason.canceled:
        raise JobCanceled("training was canceled")

    n_out = p.points or default_output_points(n)
    emit(_synth_event(outcome, 0, n_out))
    n_new = max(n_out - n, 0) if p.include_input else n_out
    rng = np.random.default_rng(p.seed + 2)
    sources = SubsetSampler(labels if balanced else None, subset_size, p.p_target, p.p_source, rng,
                            n_points=n, target_size=target_size)
    n_make = int(np.ceil(n_new * (1 + STRAY_MARGIN))) if p.remove_strays else n_new
    parts = [] if n_new == 0 else [
        synthesise(
            outcome.model, unit, n_make, sources, device,
            autocast=trainer.use_autocast,
            on_chunk=lambda done, total: emit(_synth_event(outcome, done, total)),
        )
    ]
    if parts and p.remove_strays:
        parts = [keep_supported(parts[0], unit, n_new, rng)]
    # The input joins in its own coordinates, so included points are exact.
    parts = [frame.from_unit(part) for part in parts]
    if p.include_input:
        parts.append(np.asarray(cloud.points, dtype=np.float64))
    points = np.concatenate(parts)
    if len(points) > n_out:
        points = points[rng.choice(len(points), size=n_out, replace=False)]
    normals = estimate_normals(points, min(NORMAL_K, len(points) - 1)).astype(np.float32)
    emit(ProgressEvent(stage=Stage.done, iteration=outcome.iterations, max_iterations=p.max_iterations,
                       elapsed=outcome.seconds, remaining=0.0, stop_reason=outcome.stop_reason))
    return ConsolidationResult(
        points=points,
        normals=normals,
        labels=labels,
        history=outcome.history,
        stop_reason=outcome.stop_reason,
        iterations=outcome.iterations,
        train_seconds=outcome.seconds,
        resumed_from=outcome.resumed_from,
        input_points=n,
        device=str(device),
        subset_size=subset_size,
        target_size=target_size,
        balanced=balanced,
        params=p.model_dump(mode="json"),
    )


def _synth_event(outcome, done: int, total: int) -> ProgressEvent:
    return ProgressEvent(
        stage=Stage.synthesising,
        iteration=outcome.iterations,
        max_iterations=outcome.iterations,
        elapsed=outcome.seconds,
        stop_reason=outcome.stop_reason,
        message=f"{done}/{total} points",
    )
