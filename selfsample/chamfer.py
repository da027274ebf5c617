"""Bidirectional Chamfer distance that keeps no M x N matrix in the graph.

The paper's reconstruction loss (its eq. 1). Nearest neighbours are
found without grad by :func:`selfsample.knn.knn`; only the distances of
the matched pairs are recomputed with grad, so memory is O(M + N) and the
gradient equals that of the dense formula (the argmin is piecewise
constant, so its derivative is zero almost everywhere).

:func:`plane_chamfer` is this project's variant for noisy scans (the
default in sharp and denoise modes): its forward term measures each
prediction against the plane of its nearest targets, so the loss prefers
the surface under the noise to a copy of the noise (docs/method.md,
"Departures from the paper").
"""

from __future__ import annotations

import math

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
        normal = smallest_eigenvector(cov.float())
        nearest = nb[:, :, 0]
    d_plane = ((pred - centre) * normal).sum(-1).pow(2)
    d_point = (pred - nearest).pow(2).sum(-1)
    d_pt = ((1 - point_weight) * d_plane + point_weight * d_point + 1e-12).sqrt()
    d_tp = (nearest_sq(target, pred) + 1e-12).sqrt()
    return d_pt.mean(dim=1).mean() + backward_weight * d_tp.mean(dim=1).mean()


def smallest_eigenvector(cov: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) symmetric PSD -> (..., 3) unit eigenvector of the smallest eigenvalue.

    Closed form (the trigonometric solution of the characteristic cubic,
    then the largest cross product of two rows of ``cov - lambda I``):
    a dozen elementwise passes where batched ``torch.linalg.eigh`` calls
    LAPACK once per matrix, 5-10x slower on CPU for the loss's 4,096
    planes. Within 0.05 degrees of ``eigh`` on plane-like covariances
    (a few degrees where the two smallest eigenvalues nearly tie, where the
    plane is ill-defined anyway); the sign is arbitrary.
    """
    cov = cov / cov.diagonal(dim1=-2, dim2=-1).sum(-1).clamp_min(1e-30)[..., None, None]
    a00, a11, a22 = cov[..., 0, 0], cov[..., 1, 1], cov[..., 2, 2]
    a01, a02, a12 = cov[..., 0, 1], cov[..., 0, 2], cov[..., 1, 2]
    q = (a00 + a11 + a22) / 3
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    p = ((b00 * b00 + b11 * b11 + b22 * b22 + 2 * (a01 * a01 + a02 * a02 + a12 * a12)) / 6).clamp_min(1e-30).sqrt()
    det = b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02) + a02 * (a01 * a12 - b11 * a02)
    phi = torch.acos((det / (2 * p**3)).clamp(-1, 1)) / 3
    lam = q + 2 * p * torch.cos(phi + 2 * math.pi / 3)  # the smallest of the three roots
    r0 = torch.stack([a00 - lam, a01, a02], -1)
    r1 = torch.stack([a01, a11 - lam, a12], -1)
    r2 = torch.stack([a02, a12, a22 - lam], -1)
    crosses = torch.stack([torch.linalg.cross(r0, r1), torch.linalg.cross(r0, r2), torch.linalg.cross(r1, r2)], -2)
    best = crosses.norm(dim=-1).argmax(-1, keepdim=True)  # (..., 1)
    v = torch.gather(crosses, -2, best[..., None].expand(*best.shape, 3)).squeeze(-2)
    return v / v.norm(dim=-1, keepdim=True).clamp_min(1e-30)
