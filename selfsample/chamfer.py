"""Bidirectional Chamfer distance that keeps no M x N matrix in the graph.

The paper's reconstruction loss (its eq. 1). Nearest neighbours are
found without grad by :func:`selfsample.knn.knn`; only the distances of
the matched pairs are recomputed with grad, so memory is O(M + N) and the
gradient equals that of the dense formula (the argmin is piecewise
constant, so its derivative is zero almost everywhere).

:func:`plane_chamfer` is this project's variant for noisy scans (the
default in sharp and denoise modes): its forward term measures each
prediction against the plane of its nearest targets, so the loss prefers
the surface under the noise to a copy of the noise (README, "Departures
from the paper").
"""

from __future__ import annotations

import torch

from selfsample.knn import gather, knn

PLANE_K = 8  # targets per plane of plane_chamfer's forward term
PLANE_POINT_WEIGHT = 0.1  # share of the point distance in that term
PLANE_BACKWARD_WEIGHT = 1.0  # weight of its target-to-prediction term


def nearest_sq(query: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
    """(B, M, 3), (B, N, 3) -> (B, M) squared distance of each query point to
    its nearest ref point, with grad through both (the match itself has none)."""
    nn = knn(query, ref, 1)[..., 0]
    return (query - gather(ref, nn)).pow(2).sum(-1)


def chamfer(pred: torch.Tensor, target: torch.Tensor, squared: bool = True) -> torch.Tensor:
    """Mean bidirectional Chamfer distance, averaged over the batch.

    Shapes: pred (B, M, 3), target (B, N, 3) -> scalar. ``squared`` uses squared
    Euclidean distances as the paper's equation does; the plain distance is
    more forgiving of outliers. Means rather than the paper's sums keep the
    loss scale independent of the subset size.
    """
    d_pt = nearest_sq(pred, target)
    d_tp = nearest_sq(target, pred)
    if not squared:
        # eps keeps the gradient finite where a pair coincides exactly.
        d_pt = (d_pt + 1e-12).sqrt()
        d_tp = (d_tp + 1e-12).sqrt()
    return d_pt.mean(dim=1).mean() + d_tp.mean(dim=1).mean()


def plane_chamfer(
    pred: torch.Tensor,
    target: torch.Tensor,
    k: int | None = None,
    point_weight: float | None = None,
    backward_weight: float | None = None,
) -> torch.Tensor:
    """Chamfer distance whose forward term measures each prediction against
    the plane of its ``k`` nearest targets rather than its nearest target.

    Shapes as :func:`chamfer`; plain (not squared) distances. With noisy
    targets the plain forward term is satisfied anywhere inside the noise
    (a noisy target is always near), so G only denoises as far as the
    backward term averages its targets; a plane through k targets averages
    their noise along the normal. ``point_weight`` keeps a share of the
    point term so predictions do not slide along a plane past a crease;
    ``backward_weight`` scales the unchanged target-to-prediction term.
    The planes carry no gradient. Defaults (8 targets, a tenth of the
    point term) measured best on the sharp learning curve: 6 or 16 targets
    and a 0.3 point share scored lower edge F-scores (wider planes round
    the edges), and so did halving the backward term.
    """
    k = min(PLANE_K if k is None else k, target.shape[1])
    point_weight = PLANE_POINT_WEIGHT if point_weight is None else point_weight
    backward_weight = PLANE_BACKWARD_WEIGHT if backward_weight is None else backward_weight
    with torch.no_grad():
        nb = gather(target, knn(pred, target, k))  # (B, M, k, 3)
        centre = nb.mean(dim=2)
        dev = nb - centre.unsqueeze(2)
        cov = dev.transpose(-1, -2) @ dev  # (B, M, 3, 3)
        normal = torch.linalg.eigh(cov.float())[1][..., 0]  # smallest eigenvalue's vector
        nearest = nb[:, :, 0]
    d_plane = ((pred - centre) * normal).sum(-1).pow(2)
    d_point = (pred - nearest).pow(2).sum(-1)
    d_pt = ((1 - point_weight) * d_plane + point_weight * d_point + 1e-12).sqrt()
    d_tp = (nearest_sq(target, pred) + 1e-12).sqrt()
    return d_pt.mean(dim=1).mean() + backward_weight * d_tp.mean(dim=1).mean()
