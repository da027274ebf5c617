"""Preparation: everything training and synthesis need, computed once from the input.

    cloud --frame--> unit cloud --outliers out--> inliers --labels--> sizes, sampler

The subset, target and patch sizes are resolved here from the job's
parameters and the input, so training and synthesis draw from the same
plan.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from selfsample.events import Step, StepReport, no_report
from selfsample.frame import Frame, fit_frame
from selfsample.io import PointCloud
from selfsample.labels import density, label_points
from selfsample.outliers import inlier_mask
from selfsample.params import (
    JobParams,
    Mode,
    ResolvedParams,
    default_patch_size,
    default_subset_size,
    default_target_size,
)
from selfsample.patches import make_sampler
from selfsample.sampling import Sampler
from selfsample.train import pick_device

# Below this many positives a balanced target cannot be filled with
# distinct feature points, so the sampler falls back to uniform random
# subsets (the paper's advice for low-resolution inputs).
MIN_POSITIVES = 64
SPARSE_MAX_P_TARGET = 0.9  # the candle demo's p_T: never ask for more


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
    patch_size: int = 0  # 0: subsets of the whole cloud (selfsample.patches)

    def full_labels(self) -> np.ndarray:
        """Labels over the whole input (outliers are never positives)."""
        return _on_input(self.inliers, self.labels)

    def sampler(self, rng: np.random.Generator) -> Sampler:
        """A sampler built like the training one."""
        r = ResolvedParams.of(self.params)
        return make_sampler(
            self.unit,
            self.labels if self.balanced else None,
            self.subset_size,
            r.p_target,
            r.p_source,
            rng,
            patch_size=self.patch_size,
            target_size=self.target_size,
        )

    def synthesis_sampler(self, rng: np.random.Generator) -> Sampler:
        """Synthesis draws its subsets like training's sources (the same share
        of positives), ``synthesis_factor`` times as large (at most half the
        input, or the whole of a patch). G's neighbourhoods are scaled to their mean spacing, so a
        denser subset shows it the same shapes at a finer resolution: in
        sharp mode twice the points measured better at the edges (docs/method.md,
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
        # A patch keeps its extent and gets denser; whole-cloud subsets stay
        # at most half the cloud, so they still differ from draw to draw.
        room = self.patch_size or len(self.unit) // 2
        m = min(max(1, round(self.subset_size * factor)), room)
        if m == self.subset_size:
            return train
        share = train.source_positives / train.subset_size
        labels = self.labels if self.balanced else None
        return make_sampler(self.unit, labels, m, 0.0, share, rng, patch_size=self.patch_size, target_size=0)


def inliers_and_labels(unit: np.ndarray, p: JobParams, report: StepReport = no_report) -> tuple[np.ndarray, np.ndarray]:
    """(n,) inlier mask of the unit-frame input, and the inliers' labels."""
    report(Step.outliers, 0.0)
    if p.remove_outliers:
        inliers = inlier_mask(unit, share=lambda done: report(Step.outliers, done))
    else:
        inliers = np.ones(len(unit), dtype=bool)
    report(Step.outliers, 1.0)
    report(Step.labels, 0.0)
    n = int(inliers.sum())
    if p.mode is Mode.denoise:
        labels = np.zeros(n, dtype=bool)
    else:
        k = ResolvedParams.of(p).k
        labels = label_points(unit[inliers], p.mode, k, p.seed, share=lambda done: report(Step.labels, done))
    report(Step.labels, 1.0)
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


def prepare(cloud: PointCloud, params: JobParams, report: StepReport = no_report) -> Prepared:
    """Frame, outliers, labels and subset sizes: the work before training."""
    p = params.resolved()
    device = pick_device(p.device)
    frame = fit_frame(cloud.points)
    unit_all = frame.to_unit(cloud.points)
    inliers, labels = inliers_and_labels(unit_all, p, report)
    unit = unit_all[inliers]
    n = len(unit)
    balanced = p.mode is not Mode.denoise and MIN_POSITIVES <= labels.sum() <= n - MIN_POSITIVES
    if balanced and p.mode is Mode.sparse and params.p_target is None:
        r = ResolvedParams.of(p)
        share = sparse_target_share(unit, labels, r.k)
        p = p.model_copy(update={"p_target": float(np.clip(share, r.p_source, SPARSE_MAX_P_TARGET))})
    subset_size = resolve_subset_size(p, n, device.type)
    target_size = resolve_target_size(p, n, subset_size, int(labels.sum()) if balanced else None)
    patch_size = resolve_patch_size(p, n, subset_size, target_size)
    return Prepared(p, frame, unit, inliers, labels, balanced, subset_size, target_size, device, patch_size)


def resolve_patch_size(params: JobParams, n_points: int, subset_size: int, target_size: int) -> int:
    """Points per training patch, or 0 for subsets of the whole cloud: a
    patch must hold a source and a target, and one of every point is the
    whole cloud."""
    if params.patch_size == 0:
        return 0
    size = params.patch_size or default_patch_size(subset_size, target_size)
    size = max(size, subset_size + target_size)
    return 0 if size >= n_points else size
