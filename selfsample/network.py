"""The consolidation network G: a PointNet++ segmentation-shaped generator.

G maps a source subset S (B, M, 3) to per-point offsets D (B, M, 3); the
predicted target is S + D (the paper's section 3.2). Plain PyTorch, no
compiled extension, so one code path serves CPU and CUDA.

Deviations from the reference code, and why:

* Centres of a level are the first ``ratio * N`` points of the level
  below. Subsets arrive in uniformly random order (see
  :mod:`selfsample.sampling`), so a prefix is a uniform random sample;
  farthest-point sampling costs N sequential steps per level, which
  dominates an iteration on CPU.
* Neighbourhoods are k nearest neighbours rather than radius balls, and
  the relative coordinates of each level are divided by that level's mean
  neighbour distance. This makes the network indifferent to the subset
  size and to the absolute scale of local spacing.
* Absolute (unit-frame) coordinates are the input features. G is trained
  on one shape, so knowing *where* a point is lets it learn where the
  shape's edges and sparse regions are.
* The first level keeps every point (see ``NetworkSpec``); the reference's
  widths are kept for levels 2-4, whose point counts shrink by 4 each, so
  an iteration stays cheap on two CPU cores (see docs/figures.md).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, replace

import torch
from torch import nn

from selfsample.knn import gather, knn


@dataclass(frozen=True)
class LevelSpec:
    """One set-abstraction level: keep ``ratio`` of the points, group ``k``."""

    ratio: float
    k: int
    mlp: tuple[int, ...]
    # MLP layers evaluated per (centre, neighbour) pair; the rest run per
    # centre after the max-pool. 2 of 3: 1.4x fewer flops than PointNet++'s
    # all-pairs MLP, same quality on the learning curves (docs/figures.md).
    pair_layers: int = 2


@dataclass(frozen=True)
class NetworkSpec:
    """Level 1 keeps every point (ratio 1.0): each point gets a feature of
    its *own* neighbourhood, which is what lets G tell a point's noise from
    the surface under it. With the reference's 0.7 ratio or PointNet++'s
    usual 0.25, most points only see features interpolated from nearby
    centres; measured on a noisy cube (denoise, 200 iterations) the mean
    distance to the true surface was 0.0141 that way and 0.0090 this way
    (input 0.0159). On the sharp learning curve (300 s, this project's
    2-core CPU) a half-resolution first level ran 1.4x the iterations
    but reached edge F 0.815 against 0.89 (benchmarks/quality/CURVES.md,
    variant ``half``). Levels 2-4 then shrink by 4 each for a wide context.
    """

    levels: tuple[LevelSpec, ...] = (
        LevelSpec(1.0, 16, (32, 32, 64)),
        LevelSpec(0.25, 16, (64, 64, 128)),
        LevelSpec(0.25, 16, (128, 128, 256)),
        LevelSpec(0.25, 16, (256, 256, 512)),
    )
    # Feature propagation, coarsest first; one MLP per SA level.
    fp_mlps: tuple[tuple[int, ...], ...] = ((256, 256), (256, 128), (128, 128), (128, 96))
    head: tuple[int, ...] = (64, 32)
    out_scale: float = 1e-3  # std of the last layer's weights: near-zero offsets at start

    def with_pair_layers(self, n: int) -> NetworkSpec:
        """The same network with ``n`` MLP layers per (centre, neighbour) pair at every level."""
        return replace(self, levels=tuple(replace(level, pair_layers=n) for level in self.levels))


class SharedMLP(nn.Module):
    """Linear -> BatchNorm -> ReLU over the last axis of any-shaped input."""

    def __init__(self, widths: tuple[int, ...]):
        super().__init__()
        layers: list[nn.Module] = []  # widths of length 1: the identity
        for c_in, c_out in itertools.pairwise(widths):
            layers += [nn.Linear(c_in, c_out, bias=False), nn.BatchNorm1d(c_out), nn.ReLU(inplace=True)]
        self.layers = nn.Sequential(*layers)
        self.out_channels = widths[-1]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        shape = x.shape[:-1]
        return self.layers(x.reshape(-1, x.shape[-1])).reshape(*shape, self.out_channels)


def _neighbour_scale(rel: torch.Tensor) -> torch.Tensor:
    """Mean neighbour distance of a level (rel: (B, M, k, 3)), a constant for autograd."""
    return rel.detach().norm(dim=-1).mean().clamp_min(1e-8)


class SetAbstraction(nn.Module):
    """Group k neighbours of each centre, run a shared MLP on each pair, max-pool.

    The first pair layer ``W [rel; f_j]``, with ``rel = (x_j - x_i) / s``,
    is split into ``(W_f f_j + W_r x_j / s) - W_r x_i / s``: the first term
    is computed once per point and gathered, the second once per centre,
    rather than both once per (centre, neighbour) pair -- the same function
    for k times less work (and no matrix product with three-wide operands
    per pair, which runs at a few GFLOP/s on CPU). Only the first
    ``spec.pair_layers`` widths run per pair; the rest run per centre after
    pooling (``pair_layers = len(mlp)`` is the original PointNet++ layer).
    """

    def __init__(self, spec: LevelSpec, in_channels: int):
        super().__init__()
        self.spec = spec
        widths = spec.mlp
        n_pair = max(1, min(spec.pair_layers, len(widths)))
        self.point_proj = nn.Linear(in_channels, widths[0], bias=False)
        self.rel_proj = nn.Linear(3, widths[0], bias=False)
        self.first_norm = nn.Sequential(nn.BatchNorm1d(widths[0]), nn.ReLU(inplace=True))
        self.pair_mlp = SharedMLP(widths[:n_pair])
        self.centre_mlp = SharedMLP(widths[n_pair - 1 :])

    def forward(
        self, xyz: torch.Tensor, feat: torch.Tensor, known: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(B, N, 3), (B, N, C) -> centres (B, M, 3), features (B, M, C'), and
        the neighbour indices (B, M, k) into ``xyz``.

        ``known``, when given, holds the nearest neighbours in ``xyz`` of
        every point of ``xyz`` (nearest first, at least k of them): the
        centres are a prefix of ``xyz``, so their neighbours are its first
        rows and no search is needed.
        """
        m = max(1, int(xyz.shape[1] * self.spec.ratio))
        k = min(self.spec.k, xyz.shape[1])
        centres = xyz[:, :m]
        if known is not None and known.shape[1] == xyz.shape[1] and known.shape[2] >= k:
            idx = known[:, :m, :k]
        else:
            idx = knn(centres, xyz, k)  # (B, M, k)
        scale = _neighbour_scale(gather(xyz, idx) - centres.unsqueeze(2))
        # In fp32 even under autocast: the two terms are ~1/s times larger
        # than their difference, which bf16's 8 bits would not resolve.
        with torch.autocast(xyz.device.type, enabled=False):
            per_point = self.rel_proj(xyz / scale)  # (B, N, C)
        # The centres are the first m points, so their term is per_point's
        # first rows; negated here, per centre, so that backward only sums
        # the broadcast (subtracting it would negate a per-pair gradient).
        minus_centre = per_point[:, :m].neg()  # (B, M, C)
        h = gather(self.point_proj(feat) + per_point, idx) + minus_centre.unsqueeze(2)
        c = h.shape[-1]
        h = self.first_norm(h.reshape(-1, c)).reshape(h.shape)
        h = self.pair_mlp(h).max(dim=2).values
        return centres, self.centre_mlp(h), idx


class FeaturePropagation(nn.Module):
    """Interpolate coarse features to the fine points, join the skip features, run an MLP.

    The first layer ``W [interp(f_c); f_s]`` is split as in
    :class:`SetAbstraction`: interpolation is a weighted sum, so it
    commutes with ``W_c``, and ``interp(W_c f_c)`` projects at the coarse
    level's (fewer) points and gathers ``widths[0]`` channels rather than
    the coarse width -- the same function for less work.
    """

    def __init__(self, coarse_channels: int, skip_channels: int, widths: tuple[int, ...]):
        super().__init__()
        self.coarse_proj = nn.Linear(coarse_channels, widths[0], bias=False)
        self.skip_proj = nn.Linear(skip_channels, widths[0], bias=False)
        self.first_norm = nn.Sequential(nn.BatchNorm1d(widths[0]), nn.ReLU(inplace=True))
        self.mlp = SharedMLP(widths)

    def forward(
        self, xyz_fine: torch.Tensor, feat_fine: torch.Tensor, xyz_coarse: torch.Tensor, feat_coarse: torch.Tensor
    ) -> torch.Tensor:
        """Inverse-distance interpolation from the 3 nearest coarse points."""
        h = self._interpolate(xyz_fine, xyz_coarse, self.coarse_proj(feat_coarse)) + self.skip_proj(feat_fine)
        c = h.shape[-1]
        h = self.first_norm(h.reshape(-1, c)).reshape(h.shape)
        return self.mlp(h)

    @staticmethod
    def _interpolate(xyz_fine: torch.Tensor, xyz_coarse: torch.Tensor, feat: torch.Tensor) -> torch.Tensor:
        """(B, N, 3), (B, M, 3), (B, M, C) -> (B, N, C)."""
        if xyz_coarse.shape[1] == xyz_fine.shape[1]:
            # A level that kept every point: its centres are the fine points
            # themselves, in order (a prefix of all of them), so each point's
            # nearest coarse point is itself at distance 0.
            return feat
        k = min(3, xyz_coarse.shape[1])
        idx = knn(xyz_fine, xyz_coarse, k)  # (B, N, 3)
        with torch.no_grad():
            d = (gather(xyz_coarse, idx) - xyz_fine.unsqueeze(2)).norm(dim=-1)
            w = 1.0 / (d + 1e-8)
            w = w / w.sum(dim=-1, keepdim=True)
        return (gather(feat, idx) * w.unsqueeze(-1)).sum(dim=2)


class Generator(nn.Module):
    """G: source subset -> offsets. ``forward`` returns offsets, not points."""

    def __init__(self, spec: NetworkSpec | None = None):
        super().__init__()
        self.spec = spec or NetworkSpec()
        channels = [3]  # level 0: absolute xyz
        self.sa = nn.ModuleList()
        for level in self.spec.levels:
            self.sa.append(SetAbstraction(level, channels[-1]))
            channels.append(level.mlp[-1])
        if len(self.spec.fp_mlps) != len(self.spec.levels):
            raise ValueError("one feature-propagation MLP per set-abstraction level")
        self.fp = nn.ModuleList()
        coarse = channels[-1]
        for i, widths in enumerate(self.spec.fp_mlps):
            skip = channels[len(channels) - 2 - i]
            self.fp.append(FeaturePropagation(coarse, skip, widths))
            coarse = widths[-1]
        self.head = SharedMLP((coarse, *self.spec.head))
        self.out = nn.Linear(self.spec.head[-1], 3)
        nn.init.normal_(self.out.weight, std=self.spec.out_scale)
        nn.init.zeros_(self.out.bias)

    def forward(self, xyz: torch.Tensor) -> torch.Tensor:
        """(B, M, 3) source points in random order -> (B, M, 3) offsets."""
        xyzs, feats = [xyz], [xyz]
        known = None
        for sa in self.sa:
            c, f, idx = sa(xyzs[-1], feats[-1], known)
            # A level that kept every point searched all of them: the next
            # level's centres (a prefix) have their neighbours in idx.
            known = idx if c.shape[1] == xyzs[-1].shape[1] else None
            xyzs.append(c)
            feats.append(f)
        h = feats[-1]
        for i, fp in enumerate(self.fp):
            fine = len(xyzs) - 2 - i
            h = fp(xyzs[fine], feats[fine], xyzs[fine + 1], h)
        return self.out(self.head(h))
