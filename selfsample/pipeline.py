"""consolidate(): the whole method on one cloud, from input points to output points.

    prepare (selfsample.preparation): frame, outliers, labels, sizes
      --> train (selfsample.train): G on local patches or whole-cloud subsets
      --> synthesise_output (selfsample.output): synthesis and post-processing

``prepare``, ``make_trainer`` and ``synthesise_output`` are the three
stages, public so that the learning-curve benchmark can score snapshots of
one training run exactly as ``consolidate`` would finish them.

This is the engine's one entry point for the CLI, the worker and the
benchmarks; everything it needs arrives as arguments and everything it
reports leaves through the progress callback.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, TypedDict

import numpy as np
import torch
import trimesh

from selfsample.attributes import transfer
from selfsample.events import (
    JobCanceled,
    ProgressCallback,
    ProgressEvent,
    Stage,
    Step,
    StopReason,
    StopRequest,
    step_event,
)
from selfsample.io import PointCloud
from selfsample.mesh import reconstruct
from selfsample.network import NetworkSpec
from selfsample.output import post_filter_output, synthesise_output
from selfsample.params import JobParams, ResolvedParams, default_output_points
from selfsample.preparation import Prepared, label_cloud, prepare
from selfsample.train import TrainConfig, Trainer, TrainOutcome

__all__ = [
    "ConsolidationResult",
    "Prepared",
    "consolidate",
    "label_cloud",
    "make_trainer",
    "post_filter_output",
    "prepare",
    "synthesise_output",
    "train_config",
]

PAIR_LAYERS: int | None = None  # MLP layers per neighbour pair (None: NetworkSpec's own)
FIRST_LEVEL: dict[str, Any] = {}  # LevelSpec fields to change in level 1 (the curves' variants)


def _cpu_has_bf16() -> bool:
    """bf16 matrix units (AVX512-BF16 or AMX); elsewhere bf16 is emulated and slower."""
    try:
        return bool(torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported())
    except AttributeError:  # a torch without these probes
        return False


CPU_BF16 = _cpu_has_bf16()  # bf16 autocast on CPU (docs/figures.md: faster, quality unchanged)


class TrainingLimits(TypedDict):
    """The caps every progress event before training carries."""

    max_iterations: int
    time_budget: float


@dataclass
class ConsolidationResult:
    points: np.ndarray  # (N, 3) float64, the input's coordinates and units
    normals: np.ndarray  # (N, 3) float32 unit normals of the output, oriented outward
    labels: np.ndarray  # (n_input,) bool, positives of the input (outliers: False)
    history: list[dict[str, Any]]  # one Evaluation dict per novelty evaluation
    stop_reason: StopReason
    iterations: int
    train_seconds: float
    resumed_from: int | None
    input_points: int
    device: str
    subset_size: int = 0
    target_size: int = 0
    patch_size: int = 0  # 0: subsets of the whole cloud
    balanced: bool = True  # False when the uniform fallback was used
    outliers: int = 0  # input points removed as outliers
    params: dict[str, Any] = field(default_factory=dict)
    attributes: dict[str, np.ndarray] = field(default_factory=dict)  # the input's, per output point
    mesh: trimesh.Trimesh | None = None  # over the output points, when params.mesh asks for one


def train_config(
    p: JobParams,
    subset_size: int,
    target_size: int | None = None,
    device: torch.device | None = None,
    patch_size: int = 0,
) -> TrainConfig:
    """TrainConfig from resolved JobParams."""
    r = ResolvedParams.of(p)
    return TrainConfig(
        subset_size=subset_size,
        target_size=target_size,
        patch_size=patch_size,
        batch_size=r.batch_size,
        lr=r.lr,
        lr_schedule=p.lr_schedule,
        loss=r.chamfer,
        max_iterations=p.max_iterations,
        min_iterations=r.min_iterations,
        time_budget=p.time_budget,
        eval_interval=p.eval_interval,
        patience=p.patience,
        p_target=r.p_target,
        p_source=r.p_source,
        seed=p.seed,
        autocast=None if device is None else default_autocast(device),
        spec=network_spec(),
    )


def network_spec() -> NetworkSpec:
    """NetworkSpec's defaults, changed only by the module constants above."""
    spec = NetworkSpec() if PAIR_LAYERS is None else NetworkSpec().with_pair_layers(PAIR_LAYERS)
    first, *rest = spec.levels
    return replace(spec, levels=(replace(first, **FIRST_LEVEL), *rest))


def default_autocast(device: torch.device) -> bool:
    """bf16 autocast where it measured as fast and as good as fp32 (docs/figures.md)."""
    return device.type == "cuda" or CPU_BF16


def make_trainer(prep: Prepared) -> Trainer:
    return Trainer(
        prep.unit,
        prep.labels if prep.balanced else None,
        train_config(prep.params, prep.subset_size, prep.target_size, prep.device, prep.patch_size),
        prep.device,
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
    limits = TrainingLimits(max_iterations=p.max_iterations, time_budget=p.time_budget)
    emit(step_event(Step.outliers, 0.0, "labelling points", fraction=0.0, **limits))
    prep = prepare(cloud, params, lambda step, share: emit(step_event(step, share, fraction=0.0, **limits)))
    p = prep.params
    trainer = make_trainer(prep)
    outcome = trainer.run(emit, should_stop, checkpoint_path, checkpoint_every)
    if outcome.stop_reason is StopReason.canceled:
        raise JobCanceled("training was canceled")

    n_out = p.points or default_output_points(len(cloud.points))
    input_points = np.asarray(cloud.points)[prep.inliers]
    input_normals = None if cloud.normals is None else np.asarray(cloud.normals)[prep.inliers]
    points, normals = synthesise_output(
        prep,
        outcome.model,
        n_out,
        autocast=trainer.use_autocast,
        input_points=input_points,
        input_normals=input_normals,
        report=lambda step, share: emit(_after_training(outcome, step, share, n_out)),
    )
    kept = {name: np.asarray(values)[prep.inliers] for name, values in cloud.attributes.items()}
    attributes = transfer(input_points, kept, points, normals, input_normals)
    mesh = None
    if p.mesh != "none":
        emit(_after_training(outcome, Step.mesh, 0.0, n_out))
        mesh = reconstruct(points, p.mesh)
        emit(_after_training(outcome, Step.mesh, 1.0, n_out))
    emit(
        ProgressEvent(
            stage=Stage.done,
            iteration=outcome.iterations,
            max_iterations=p.max_iterations,
            elapsed=outcome.seconds,
            remaining=0.0,
            stop_reason=outcome.stop_reason,
            time_budget=p.time_budget,
            fraction=1.0,
            step=Step.orientation,
            step_fraction=1.0,
        )
    )
    return ConsolidationResult(
        points=points,
        normals=normals,
        labels=prep.full_labels(),
        history=outcome.history,
        stop_reason=outcome.stop_reason,
        iterations=outcome.iterations,
        train_seconds=outcome.seconds,
        resumed_from=outcome.resumed_from,
        input_points=len(cloud.points),
        device=str(prep.device),
        subset_size=prep.subset_size,
        target_size=prep.target_size,
        patch_size=prep.patch_size,
        balanced=prep.balanced,
        outliers=int((~prep.inliers).sum()),
        params=p.model_dump(mode="json"),
        attributes=attributes,
        mesh=mesh,
    )


def _after_training(outcome: TrainOutcome, step: Step, share: float, n_out: int) -> ProgressEvent:
    """A step after training, carrying how training ended."""
    message = f"{round(share * n_out):,} / {n_out:,} points" if step is Step.synthesis else None
    return step_event(
        step,
        share,
        message,
        iteration=outcome.iterations,
        max_iterations=outcome.iterations,
        elapsed=outcome.seconds,
        stop_reason=outcome.stop_reason,
        fraction=1.0,  # of training: these steps follow a finished training
    )
