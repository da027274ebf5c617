"""Local patches: source/target pairs drawn from one neighbourhood of the scan.

Why: a subset of ``m`` points drawn from the whole shape is ``sqrt(N / m)``
times coarser than the scan: 3x on a 20k-point part, 16x on a 505k-point
scan, so G never sees the scan's own detail, and features a few spacings
wide (a bore's rim, a fillet, a thin rib) are blurred before training
starts. A patch -- a seed point and its ``patch_size`` nearest points --
keeps the scan's resolution whatever its size: the source then holds
``m / patch_size`` of the points *in the patch*, the same spacing ratio on
a 20k part as on a 5M-point scan. The paper names this its future work
(section 5); the weights are shared by every patch (one G per shape).

Within a patch the draw is :class:`selfsample.sampling.SubsetSampler`'s:
disjoint source and target, re-balanced by the labels as far as the
patch's own positives allow (a patch on a flat face has none; one on a
crease has many). Seeds are uniform over the points, so every region is
trained on as often as its share of the scan.

Synthesis covers the scan with patches in the same way and keeps, from
each, only the predictions of source points in its *core*: the nearest
``core_share`` of its points. A point near a patch's rim sees a one-sided
neighbourhood that an interior point never has, so it is left to another
patch, in whose core it lies; the cores of random seeds overlap, which is
the blend. A patch of every point is the global draw, so small inputs
(``patch_size >= n``) behave exactly as without patches.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from selfsample.sampling import Sampler, SubsetSampler

#: Share of a patch's points (the nearest to its seed) whose predictions synthesis keeps.
CORE_SHARE = 0.5


class PatchSampler:
    """Draws (source, target) index pairs from local patches of one input cloud.

    The interface is :class:`SubsetSampler`'s (``sample``, ``sample_batch``,
    ``synthesis_batch``, ``subset_size``, ``target_size``, ``rng``), so the
    trainer and synthesis take either.
    """

    def __init__(
        self,
        points: np.ndarray,
        labels: np.ndarray | None,
        subset_size: int,
        p_target: float,
        p_source: float,
        rng: np.random.Generator,
        *,
        patch_size: int,
        target_size: int | None = None,
        tree: cKDTree | None = None,
    ) -> None:
        """``target_size=0`` draws sources only (synthesis); ``patch_size``
        must hold the source and the target; ``tree`` over ``points`` may be
        shared between samplers of one cloud."""
        self.points = np.asarray(points)
        n = len(self.points)
        self.labels = np.zeros(n, dtype=bool) if labels is None else np.asarray(labels, dtype=bool).reshape(-1)
        if len(self.labels) != n:
            raise ValueError(f"{n} points but {len(self.labels)} labels")
        self.subset_size = int(subset_size)
        self.target_size = self.subset_size if target_size is None else int(target_size)
        need = self.subset_size + self.target_size
        if not need <= patch_size <= n:
            raise ValueError(
                f"patch_size={patch_size} must hold the source and target ({need}) and be at most the {n} points"
            )
        self.patch_size = int(patch_size)
        self.p_target, self.p_source = float(p_target), float(p_source)
        self.rng = rng
        self.tree = tree if tree is not None else cKDTree(self.points)
        # The plan of a patch whose positives are the cloud's share: what a
        # caller reads as "the source's positives" (the synthesis share).
        share = float(self.labels.mean()) if n else 0.0
        typical = np.zeros(self.patch_size, dtype=bool)
        typical[: round(share * self.patch_size)] = True
        plan = self._within(typical)
        self.target_positives, self.source_positives = plan.target_positives, plan.source_positives

    @property
    def n_points(self) -> int:
        return len(self.points)

    @property
    def balanced(self) -> bool:
        return bool(self.labels.any() and not self.labels.all())

    def patch(self) -> np.ndarray:
        """(patch_size,) indices of a random seed's nearest points, nearest first."""
        seed = int(self.rng.integers(self.n_points))
        if self.patch_size == self.n_points:  # the whole cloud: no search needed
            d = np.linalg.norm(self.points - self.points[seed], axis=1)
            return np.argsort(d, kind="stable")
        return self.tree.query(self.points[seed], k=self.patch_size)[1]

    def _within(self, labels: np.ndarray) -> SubsetSampler:
        return SubsetSampler(
            labels,
            self.subset_size,
            self.p_target,
            self.p_source,
            self.rng,
            n_points=len(labels),
            target_size=self.target_size,
        )

    def sample(self) -> tuple[np.ndarray, np.ndarray]:
        """(source, target): disjoint (m,) and (t,) int64 indices into the cloud, from one patch."""
        idx = self.patch()
        if self.target_size == 0:
            return idx[self._sources_in(idx)], idx[:0]
        source, target = self._within(self.labels[idx]).sample()
        return idx[source], idx[target]

    def sample_batch(self, batch: int) -> tuple[np.ndarray, np.ndarray]:
        """(source, target) of shapes (batch, m) and (batch, t), one patch each."""
        pairs = [self.sample() for _ in range(batch)]
        return np.stack([s for s, _ in pairs]), np.stack([t for _, t in pairs])

    def _sources_in(self, idx: np.ndarray) -> np.ndarray:
        """Positions (into ``idx``) of a source drawn from the patch ``idx`` alone."""
        draw = SubsetSampler(self.labels[idx], self.subset_size, 0.0, self.p_source, self.rng, target_size=0)
        return draw.sample()[0]

    def synthesis_batch(self, batch: int) -> tuple[np.ndarray, np.ndarray]:
        """(batch, m) source indices and a (batch, m) bool mask of the
        predictions to keep: the sources in their patch's core."""
        whole = self.patch_size == self.n_points  # the global draw: no rim to leave out
        core = self.patch_size if whole else max(1, round(CORE_SHARE * self.patch_size))
        sources, keep = [], []
        for _ in range(batch):
            idx = self.patch()
            pos = self._sources_in(idx)
            sources.append(idx[pos])
            keep.append(pos < core)
        return np.stack(sources), np.stack(keep)


def make_sampler(
    points: np.ndarray,
    labels: np.ndarray | None,
    subset_size: int,
    p_target: float,
    p_source: float,
    rng: np.random.Generator,
    *,
    patch_size: int = 0,
    target_size: int | None = None,
    tree: cKDTree | None = None,
) -> Sampler:
    """A :class:`PatchSampler` when ``0 < patch_size < len(points)``, else the
    global :class:`SubsetSampler` (a patch of every point is the whole cloud)."""
    n = len(points)
    if 0 < patch_size < n:
        return PatchSampler(
            points,
            labels,
            subset_size,
            p_target,
            p_source,
            rng,
            patch_size=patch_size,
            target_size=target_size,
            tree=tree,
        )
    return SubsetSampler(labels, subset_size, p_target, p_source, rng, n_points=n, target_size=target_size)
