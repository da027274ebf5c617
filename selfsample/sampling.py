"""Disjoint source/target subsets with re-balanced shares of positive points (paper, section 3.3).

Each iteration draws a source S of ``m`` points and a target T of ``t``
points (``t = m`` unless a larger ``target_size`` is given), never sharing
a point (a shared point would let the network learn the identity). T holds
``round(p_target * t)`` positives and S ``round(p_source * m)`` positives;
the rest of each subset is negatives.

Why T may be larger than S: only S goes through the network, so a larger
T costs a kd-tree query, not a forward pass, and a denser target makes the
Chamfer gradient far less noisy (the nearest target of a predicted point
is then decided by where the surface is, not by which sparse sample
happened to be drawn).

Both fractions count *positives*. The paper's prose says the source is
"p_S percent negative points", but its Bernoulli formulation
(0 <= p_S <= p_T <= 1, both "the probability for drawing positive points")
and the reference code (``../shared/reference/NOTES.md``: "a source S with
fraction p_S of positives") agree on positives, and with the demo values
(p_T/p_S = 0.85/0.2) that is what makes the source "mostly negative".

A sampler built with ``target_size=0`` draws sources only (synthesis,
which never uses a target): the source then has the whole cloud to draw
from, so it keeps its share of positives even when it is half the cloud,
where a target drawn first would have taken the positives it needs.

When a class runs short -- fewer positives than T asks for, or too few
left for S after T took its share -- the subset is topped up from the other
class, so subsets always have exactly ``m`` points. T is served first, so
a T too large for the positives leaves S none; the default target size
(:func:`selfsample.params.default_target_size`) is capped so that both
shares are met. Without labels (or with no positives at all, as the
denoise mode gives) the two subsets are plain uniform random disjoint
subsets.

Every draw comes from the caller's ``numpy.random.Generator``, so a seeded
generator (and its saved state in a checkpoint) reproduces the sequence.
Each subset is returned in random order: the network's farthest point
sampling starts at index 0, which must not always be a positive.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np


class Sampler(Protocol):
    """What training and synthesis need of a sampler: :class:`SubsetSampler`
    (subsets of the whole cloud) or :class:`selfsample.patches.PatchSampler`
    (subsets of local patches)."""

    rng: np.random.Generator
    subset_size: int
    target_size: int
    target_positives: int
    source_positives: int

    @property
    def balanced(self) -> bool: ...

    def sample_batch(self, batch: int) -> tuple[np.ndarray, np.ndarray]: ...

    def synthesis_batch(self, batch: int) -> tuple[np.ndarray, np.ndarray]: ...


class SubsetSampler:
    """Draws (source, target) index pairs for one input cloud."""

    def __init__(
        self,
        labels: np.ndarray | None,
        subset_size: int,
        p_target: float,
        p_source: float,
        rng: np.random.Generator,
        *,
        n_points: int | None = None,
        target_size: int | None = None,
    ) -> None:
        """``n_points`` is needed only when ``labels`` is None (plain random
        subsets); ``target_size=0`` draws sources only (empty targets)."""
        if labels is None:
            if n_points is None:
                raise ValueError("without labels, n_points must be given")
            labels = np.zeros(int(n_points), dtype=bool)
        labels = np.asarray(labels, dtype=bool).reshape(-1)
        if n_points is not None and n_points != labels.shape[0]:
            raise ValueError(f"n_points={n_points} but {labels.shape[0]} labels")
        n = labels.shape[0]
        target_size = subset_size if target_size is None else int(target_size)
        if target_size == 0:
            if subset_size < 1 or subset_size > n:
                raise ValueError(f"subset_size={subset_size} must be between 1 and the {n} points")
        elif subset_size < 1 or 2 * subset_size > n:
            raise ValueError(
                f"subset_size={subset_size} must be between 1 and half the points ({n // 2}) "
                "so source and target can be disjoint"
            )
        elif target_size < subset_size or target_size + subset_size > n:
            raise ValueError(
                f"target_size={target_size} must lie between subset_size={subset_size} and "
                f"{n - subset_size} (the points the source leaves)"
            )
        self.target_size = target_size
        for name, p in (("p_target", p_target), ("p_source", p_source)):
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"{name}={p} must lie in [0, 1]")
        self.subset_size = int(subset_size)
        self.rng = rng
        self._positives = np.flatnonzero(labels)
        self._negatives = np.flatnonzero(~labels)
        self.target_positives, self.source_positives = self._plan(p_target, p_source)

    @property
    def n_points(self) -> int:
        return int(self._positives.size + self._negatives.size)

    @property
    def balanced(self) -> bool:
        """False when the draws are plain random subsets (no positives to favour)."""
        return self._positives.size > 0 and self._negatives.size > 0

    def _plan(self, p_target: float, p_source: float) -> tuple[int, int]:
        """Positives in T and in S, after topping up whichever class runs short."""
        m, t = self.subset_size, self.target_size
        n_pos, n_neg = self._positives.size, self._negatives.size
        t_pos = _share(p_target, t, n_pos, n_neg)
        s_pos = _share(p_source, m, n_pos - t_pos, n_neg - (t - t_pos))
        return t_pos, s_pos

    def sample(self) -> tuple[np.ndarray, np.ndarray]:
        """(source, target): disjoint (m,) and (t,) int64 index arrays into the input."""
        m, t = self.subset_size, self.target_size
        t_pos, s_pos = self.target_positives, self.source_positives
        pos = _draw(self.rng, self._positives, t_pos + s_pos)
        neg = _draw(self.rng, self._negatives, (t - t_pos) + (m - s_pos))
        target = np.concatenate([pos[:t_pos], neg[: t - t_pos]])
        source = np.concatenate([pos[t_pos:], neg[t - t_pos :]])
        return self._shuffled(source), self._shuffled(target)

    def sample_batch(self, batch: int) -> tuple[np.ndarray, np.ndarray]:
        """(source, target) of shapes (batch, m) and (batch, t): independent pairs."""
        pairs = [self.sample() for _ in range(batch)]
        return np.stack([s for s, _ in pairs]), np.stack([t for _, t in pairs])

    def synthesis_batch(self, batch: int) -> tuple[np.ndarray, np.ndarray]:
        """(batch, m) source indices and a (batch, m) mask of the predictions
        to keep: all of them (:class:`selfsample.patches.PatchSampler` keeps
        only its patches' cores)."""
        sources = self.sample_batch(batch)[0]
        return sources, np.ones(sources.shape, dtype=bool)

    def _shuffled(self, indices: np.ndarray) -> np.ndarray:
        return indices[self.rng.permutation(indices.size)].astype(np.int64, copy=False)


def _share(p: float, m: int, available_pos: int, available_neg: int) -> int:
    """Positives for a subset of m: round(p*m), topped up so the subset is full."""
    wanted = int(round(p * m))
    positives = min(wanted, available_pos)
    if m - positives > available_neg:  # too few negatives: fill with positives
        positives = m - available_neg
    return positives


def _draw(rng: np.random.Generator, pool: np.ndarray, count: int) -> np.ndarray:
    """``count`` distinct members of ``pool`` in random order."""
    if count == 0:
        return pool[:0]
    return pool[rng.choice(pool.size, size=count, replace=False)]
