"""Nearest-neighbour search, per device, always without grad.

Neighbour search is the hot path of every iteration (grouping in the
network and both directions of the Chamfer loss). Indices carry no
gradient, so they are found outside autograd and only the gathered
coordinates enter the graph. On CPU a kd-tree does far less work than a
dense distance matrix at a few thousand points (``python -m
benchmarks.speed.training`` times the whole step); on CUDA a chunked
``cdist`` + ``topk`` keeps memory bounded and saturates the device.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import cKDTree

# Rows of the distance matrix computed at once on CUDA: 4096 x 16384 floats
# is 256 MiB, small next to any card this runs on.
_CUDA_CHUNK = 4096


@torch.no_grad()
def knn(query: torch.Tensor, ref: torch.Tensor, k: int) -> torch.Tensor:
    """Indices of the ``k`` nearest points of ``ref`` for every ``query`` point.

    Shapes: query (B, M, 3), ref (B, N, 3) -> (B, M, k) int64 into ref's N axis,
    nearest first. ``k`` must not exceed N.
    """
    if query.dim() != 3 or ref.dim() != 3 or query.shape[0] != ref.shape[0]:
        raise ValueError(f"expected (B,M,3) and (B,N,3), got {tuple(query.shape)} and {tuple(ref.shape)}")
    if k > ref.shape[1]:
        raise ValueError(f"k={k} exceeds the {ref.shape[1]} reference points")
    if query.device.type == "cpu":
        return _knn_kdtree(query, ref, k)
    return _knn_dense(query, ref, k)


def _knn_kdtree(query: torch.Tensor, ref: torch.Tensor, k: int) -> torch.Tensor:
    q = query.detach().float().numpy()
    r = ref.detach().float().numpy()
    out = np.empty((q.shape[0], q.shape[1], k), dtype=np.int64)
    for b in range(q.shape[0]):
        # balanced_tree=False builds ~2x faster and queries as fast on
        # the uniform-ish subsets this sees.
        tree = cKDTree(r[b], balanced_tree=False, compact_nodes=False)
        # One worker: the queries are small and thread start-up costs more
        # than it saves (measured: 0.20 -> 0.16 s per training iteration).
        _, idx = tree.query(q[b], k=k, workers=1)
        out[b] = idx.reshape(q.shape[1], k)
    return torch.from_numpy(out)


def _knn_dense(query: torch.Tensor, ref: torch.Tensor, k: int) -> torch.Tensor:
    q = query.detach().float()
    r = ref.detach().float()
    chunks = []
    for start in range(0, q.shape[1], _CUDA_CHUNK):
        d = torch.cdist(q[:, start : start + _CUDA_CHUNK], r)
        chunks.append(d.topk(k, dim=-1, largest=False, sorted=True).indices)
    return torch.cat(chunks, dim=1)


def gather(points: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Rows of ``points`` picked by ``idx``, keeping grad through ``points``.

    Shapes: points (B, N, C), idx (B, M) or (B, M, k) -> (B, M, C) or (B, M, k, C).
    """
    b, n, c = points.shape
    flat = idx.reshape(b, -1).to(points.device)
    out = torch.gather(points, 1, flat.unsqueeze(-1).expand(-1, -1, c))
    return out.reshape(*idx.shape, c)
