"""Bidirectional Chamfer distance that keeps no M x N matrix in the graph.

The paper's reconstruction loss (its eq. 1). Nearest neighbours are
found without grad by :func:`selfsample.knn.knn`; only the distances of
the matched pairs are recomputed with grad, so memory is O(M + N) and the
gradient equals that of the dense formula (the argmin is piecewise
constant, so its derivative is zero almost everywhere).
"""

from __future__ import annotations

import torch

from selfsample.knn import gather, knn


def chamfer(pred: torch.Tensor, target: torch.Tensor, squared: bool = True) -> torch.Tensor:
    """Mean bidirectional Chamfer distance, averaged over the batch.

    Shapes: pred (B, M, 3), target (B, N, 3) -> scalar. ``squared`` uses squared
    Euclidean distances as the paper's equation does; the plain distance is
    more forgiving of outliers. Means rather than the paper's sums keep the
    loss scale independent of the subset size.
    """
    nn_pt = knn(pred, target, 1)[..., 0]  # (B, M) into target
    nn_tp = knn(target, pred, 1)[..., 0]  # (B, N) into pred
    d_pt = (pred - gather(target, nn_pt)).pow(2).sum(-1)
    d_tp = (target - gather(pred, nn_tp)).pow(2).sum(-1)
    if not squared:
        # eps keeps the gradient finite where a pair coincides exactly.
        d_pt = (d_pt + 1e-12).sqrt()
        d_tp = (d_tp + 1e-12).sqrt()
    return d_pt.mean(dim=1).mean() + d_tp.mean(dim=1).mean()
