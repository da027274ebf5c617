"""consolidate(): the whole method on one cloud, from input points to output points.

    cloud --frame--> unit cloud --outliers out--> inliers --labels--> sampler
          --train--> G --synthesise--> outliers, strays out --> (even density) --> (bilateral) --> output

``prepare``, ``make_trainer`` and ``synthesise_output`` are the three
stages, public so that the learning-curve benchmark can score snapshots of
one training run exactly as ``consolidate`` would finish them.

This is the engine's one entry point for the CLI, the worker and the
benchmarks; everything it needs arrives as arguments and everything it
reports leaves through the progress callback.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from selfsample.creases import project_to_creases
from selfsample.emphasis import OVERSAMPLE as EDGE_OVERSAMPLE
from selfsample.emphasis import edge_weighted_subset
from selfsample.evenness import even_subset
from selfsample.events import JobCanceled, ProgressCallback, ProgressEvent, Stage, StopReason, StopRequest
from selfsample.frame import Frame, fit_frame
from selfsample.io import PointCloud
from selfsample.labels import density, estimate_normals, label_points
from selfsample.network import NetworkSpec
from selfsample.orient import orient_normals
from selfsample.outliers import drop_outliers, inlier_mask
from selfsample.params import JobParams, Mode, default_output_points, default_subset_size, default_target_size
from selfsample.postfilter import bilateral_filter
from selfsample.sampling import SubsetSampler
from selfsample.strays import keep_supported
from selfsample.synthesis import synthesise
from selfsample.train import TrainConfig, Trainer, TrainOutcome, pick_device

# Below this many positives a balanced target cannot be filled with
# distinct feature points, so the sampler falls back to uniform random
# subsets (the paper's advice for low-resolution inputs).
MIN_POSITIVES = 64
NORMAL_K = 16
STRAY_MARGIN = 0.03  # synthesise this much more, so outliers and strays can go
SPARSE_MAX_P_TARGET = 0.9  # the candle demo's p_T: never ask for more
EVEN_OVERSAMPLE = 5.0  # even_density synthesises this many times the points asked for
PAIR_LAYERS: int | None = None  # MLP layers per neighbour pair (None: NetworkSpec's own)
FIRST_LEVEL: dict[str, Any] = {}  # LevelSpec fields to change in level 1 (the curves' variants)


def _cpu_has_bf16() -> bool:
    """bf16 matrix units (AVX512-BF16 or AMX); elsewhere bf16 is emulated and slower."""
    try:
        return bool(torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported())
    except AttributeError:  # a torch without these probes
        return False


CPU_BF16 = _cpu_has_bf16()  # bf16 autocast on CPU (README, "Figures": 1.45x, quality unchanged)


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
    balanced: bool = True  # False when the uniform fallback was used
    outliers: int = 0  # input points removed as outliers
    params: dict[str, Any] = field(default_factory=dict)


@dataclass
class Prepared:
    """Everything training and synthesis need, computed once from the input.

    ``unit`` holds the input's inliers in the unit frame; ``labels`` are theirs.
    """

    params: JobParams  # resolved, with sparse mode's p_T filled in
    frame: Frame
    unit: np.ndarray
    inliers: np.ndarray  # (n_input,) bool
    labels: np.ndarray
    balanced: bool
    subset_size: int
    target_size: int
    device: torch.device

    def full_labels(self) -> np.ndarray:
        """Labels over the whole input (outliers are never positives)."""
        return _on_input(self.inliers, self.labels)

    def sampler(self, rng: np.random.Generator) -> SubsetSampler:
        """A sampler built like the training one."""
        p = self.params
        return SubsetSampler(
            self.labels if self.balanced else None,
            self.subset_size,
            p.p_target,
            p.p_source,
            rng,
            n_points=len(self.unit),
            target_size=self.target_size,
        )

    def synthesis_sampler(self, rng: np.random.Generator) -> SubsetSampler:
        """Synthesis draws its subsets like training's sources (the same share
        of positives), ``synthesis_factor`` times as large (at most half the
        input). G's neighbourhoods are scaled to their mean spacing, so a
        denser subset shows it the same shapes at a finer resolution: in
        sharp mode twice the points measured better at the edges (README,
        "Departures from the paper"); where denoising is the point,
        training's size averages more noise away.

        The larger subsets are drawn without a target: one drawn first would
        take positives the source needs once subsets near half the input,
        and a source with another share of positives than training's is
        input G never saw (a 4,000-point noisy cube with 1,024-point
        subsets, measured while the default target still took the
        sources' positives: training sources held 0.1% positives,
        2,000-point synthesis sources with a target 88%, and the output
        lay 0.10 off the surface instead of 0.009)."""
        train = self.sampler(rng)
        factor = self.params.synthesis_factor or 1.0  # resolved params always carry it
        m = min(max(1, round(self.subset_size * factor)), len(self.unit) // 2)
        if m == self.subset_size:
            return train
        share = train.source_positives / train.subset_size
        labels = self.labels if self.balanced else None
        return SubsetSampler(labels, m, 0.0, share, rng, n_points=len(self.unit), target_size=0)


def inliers_and_labels(unit: np.ndarray, p: JobParams) -> tuple[np.ndarray, np.ndarray]:
    """(n,) inlier mask of the unit-frame input, and the inliers' labels."""
    inliers = inlier_mask(unit) if p.remove_outliers else np.ones(len(unit), dtype=bool)
    n = int(inliers.sum())
    labels = np.zeros(n, dtype=bool) if p.mode is Mode.denoise else label_points(unit[inliers], p.mode, p.k, p.seed)
    return inliers, labels


def label_cloud(cloud: PointCloud, params: JobParams) -> np.ndarray:
    """The input's positive/negative labels, as the sampler will balance them
    (outliers, which never reach the sampler, are negatives)."""
    inliers, labels = inliers_and_labels(fit_frame(cloud.points).to_unit(cloud.points), params.resolved())
    return _on_input(inliers, labels)


def _on_input(inliers: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """The inliers' labels spread over the whole input, outliers negative."""
    out = np.zeros(len(inliers), dtype=bool)
    out[inliers] = labels
    return out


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
    return default_target_size(n_points, subset_size, n_positives or 0, p_target, params.p_source or 0.0)


def train_config(
    p: JobParams, subset_size: int, target_size: int | None = None, device: torch.device | None = None
) -> TrainConfig:
    """TrainConfig from resolved JobParams."""
    return TrainConfig(
        subset_size=subset_size,
        target_size=target_size,
        batch_size=p.batch_size,
        lr=p.lr,
        lr_schedule=p.lr_schedule,
        loss=p.chamfer,
        max_iterations=p.max_iterations,
        min_iterations=p.min_iterations,
        time_budget=p.time_budget,
        eval_interval=p.eval_interval,
        patience=p.patience,
        p_target=p.p_target,
        p_source=p.p_source,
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
    """bf16 autocast where it measured as fast and as good as fp32 (README, "Figures")."""
    return device.type == "cuda" or CPU_BF16


def prepare(cloud: PointCloud, params: JobParams) -> Prepared:
    """Frame, outliers, labels and subset sizes: the work before training."""
    p = params.resolved()
    device = pick_device(p.device)
    frame = fit_frame(cloud.points)
    unit_all = frame.to_unit(cloud.points)
    inliers, labels = inliers_and_labels(unit_all, p)
    unit = unit_all[inliers]
    n = len(unit)
    balanced = p.mode is not Mode.denoise and MIN_POSITIVES <= labels.sum() <= n - MIN_POSITIVES
    if balanced and p.mode is Mode.sparse and params.p_target is None:
        share = sparse_target_share(unit, labels, p.k)
        p = p.model_copy(update={"p_target": float(np.clip(share, p.p_source, SPARSE_MAX_P_TARGET))})
    subset_size = resolve_subset_size(p, n, device.type)
    target_size = resolve_target_size(p, n, subset_size, int(labels.sum()) if balanced else None)
    return Prepared(p, frame, unit, inliers, labels, balanced, subset_size, target_size, device)


def make_trainer(prep: Prepared) -> Trainer:
    return Trainer(
        prep.unit,
        prep.labels if prep.balanced else None,
        train_config(prep.params, prep.subset_size, prep.target_size, prep.device),
        prep.device,
    )


def synthesise_output(
    prep: Prepared,
    model: torch.nn.Module,
    n_out: int,
    *,
    autocast: bool = False,
    input_points: np.ndarray | None = None,
    input_normals: np.ndarray | None = None,
    on_chunk: Callable[[int, int], None] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """``n_out`` consolidated points (input coordinates) and their normals,
    oriented outward (:mod:`selfsample.orient`: by the input's own
    ``input_normals`` at ``input_points`` when the scan had normals).

    synthesise -> drop outliers and strays -> even out the density (sparse
    mode) -> bilateral post-filter -> back to the input's frame (+ the
    input's inliers, given as ``input_points``, when include_input).
    """
    p = prep.params
    n_new = max(n_out - len(prep.unit), 0) if p.include_input else n_out
    rng = np.random.default_rng(p.seed + 2)
    n_even = int(np.ceil(n_new * _oversample(p)))
    margin = STRAY_MARGIN if (p.remove_strays or p.remove_outliers) else 0.0
    n_make = int(np.ceil(n_even * (1 + margin)))
    new = np.empty((0, 3))
    if n_new > 0:
        new = synthesise(
            model, prep.unit, n_make, prep.synthesis_sampler(rng), prep.device, autocast=autocast, on_chunk=on_chunk
        )
        if p.remove_outliers:
            # The same test as on the input: what G made of an outlier the
            # input test missed is as isolated in the output as it was there.
            new = drop_outliers(new, n_even)
        if p.remove_strays:
            new = keep_supported(new, prep.unit, n_even, rng)
        elif len(new) > n_even:
            new = new[rng.choice(len(new), size=n_even, replace=False)]
        if p.even_density:
            new = even_subset(new, n_new, rng)
        elif (weight := p.edge_weight or 1.0) > 1:  # resolved params always carry it
            new = edge_weighted_subset(new, n_new, weight, p.k, rng)
    new, normals = post_filter_output(new, p)
    # The input joins in its own coordinates, so included points are exact.
    parts = [prep.frame.from_unit(new)]
    if p.include_input and input_points is not None:
        parts.append(np.asarray(input_points, dtype=np.float64))
        normals = None
    points = np.concatenate(parts)
    if len(points) > n_out:
        points = points[rng.choice(len(points), size=n_out, replace=False)]
        normals = None
    if normals is None:
        normals = estimate_normals(points, min(NORMAL_K, len(points) - 1))
    reference = input_points if input_normals is not None else None
    normals = orient_normals(points, normals, reference, input_normals, seed=p.seed)
    return points, normals.astype(np.float32)


def _oversample(p: JobParams) -> float:
    """Points synthesised per output point, for the draws that choose which to keep."""
    if p.even_density:
        return EVEN_OVERSAMPLE
    return EDGE_OVERSAMPLE if (p.edge_weight or 1.0) > 1 else 1.0


def post_filter_output(points: np.ndarray, p: JobParams) -> tuple[np.ndarray, np.ndarray | None]:
    """The bilateral post-filter (the paper's last step), or with
    ``bilateral_flat`` only for the points whose sharp labels say flat: the
    filter's precision on the faces without its rounding of the edges
    (sharp case, one model: edge F 0.887 -> 0.895, precision 0.926 -> 0.945,
    recall 0.852 -> 0.850; the whole cloud filtered: 0.876, recall 0.794).
    ``crease`` then projects the sharp-labelled points onto the two faces
    fitted around them (:mod:`selfsample.creases`), which puts back the
    edges G rounded. Normals come back where the filter computed them and
    no point moved after it, else None."""
    if p.post_filter == "none" or len(points) == 0:
        return points, None
    smooth, normals = bilateral_filter(points, p.post_filter_passes)
    if p.post_filter == "bilateral":
        return smooth, normals
    edges = label_points(points, Mode.sharp, p.k)
    mixed = np.where(edges[:, None], points, smooth)
    if p.post_filter == "bilateral_flat":
        return mixed, normals
    # crease: the moved points' normals would be the blurred ones; re-estimated downstream.
    return project_to_creases(mixed, edges)[0], None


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
    emit(
        ProgressEvent(
            stage=Stage.preparing,
            max_iterations=p.max_iterations,
            message="labelling points",
            time_budget=p.time_budget,
            fraction=0.0,
        )
    )
    prep = prepare(cloud, params)
    p = prep.params
    trainer = make_trainer(prep)
    outcome = trainer.run(emit, should_stop, checkpoint_path, checkpoint_every)
    if outcome.stop_reason is StopReason.canceled:
        raise JobCanceled("training was canceled")

    n_out = p.points or default_output_points(len(cloud.points))
    emit(_synth_event(outcome, 0, n_out))
    points, normals = synthesise_output(
        prep,
        outcome.model,
        n_out,
        autocast=trainer.use_autocast,
        input_points=np.asarray(cloud.points)[prep.inliers],
        input_normals=None if cloud.normals is None else np.asarray(cloud.normals)[prep.inliers],
        on_chunk=lambda done, total: emit(_synth_event(outcome, done, total)),
    )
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
        balanced=prep.balanced,
        outliers=int((~prep.inliers).sum()),
        params=p.model_dump(mode="json"),
    )


def _synth_event(outcome: TrainOutcome, done: int, total: int) -> ProgressEvent:
    return ProgressEvent(
        stage=Stage.synthesising,
        iteration=outcome.iterations,
        max_iterations=outcome.iterations,
        elapsed=outcome.seconds,
        stop_reason=outcome.stop_reason,
        message=f"{done}/{total} points",
        fraction=1.0,  # of training: synthesis follows a finished training
    )
