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

import os
import signal
import threading
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager

import numpy as np
import torch
from scipy.spatial import cKDTree

# Rows of the distance matrix computed at once on CUDA: 4096 x 16384 floats
# is 256 MiB, small next to any card this runs on.
_CUDA_CHUNK = 4096
# The batch's clouds are searched side by side, on as many threads as torch
# may use (a worker limited to one core gets one): scipy releases the GIL
# while it builds and queries, and torch's own threads sleep meanwhile
# (OMP_WAIT_POLICY=PASSIVE, see selfsample/__init__.py). Measured on two
# cores: 171 -> 140 ms per training step. The pool is made once per process
# (starting threads per call costs more than it saves) and anew in a forked
# child such as an RQ work horse, which has none of its parent's threads.
_POOL: tuple[tuple[int, int], ThreadPoolExecutor] | None = None
# Gathers of this many channels or more go through index_select, whose
# backward (index_add) is 2-2.5x faster than gather's scatter_add on CPU;
# for a few channels (coordinates) gather is the faster of the two.
_INDEX_SELECT_MIN_CHANNELS = 8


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


def _pool(threads: int) -> ThreadPoolExecutor:
    global _POOL
    key = (os.getpid(), threads)
    if _POOL is None or _POOL[0] != key:
        _POOL = (key, ThreadPoolExecutor(max_workers=threads, thread_name_prefix="knn"))
    return _POOL[1]


def _knn_kdtree(query: torch.Tensor, ref: torch.Tensor, k: int) -> torch.Tensor:
    q = query.detach().float().numpy()
    r = ref.detach().float().numpy()
    out = np.empty((q.shape[0], q.shape[1], k), dtype=np.int64)

    def search(b: int) -> None:
        # balanced_tree=False builds ~2x faster and queries as fast on
        # the uniform-ish subsets this sees; one worker per tree (the
        # pool already runs the batch's trees in parallel).
        tree = cKDTree(r[b], balanced_tree=False, compact_nodes=False)
        _, idx = tree.query(q[b], k=k, workers=1)
        out[b] = idx.reshape(q.shape[1], k)

    threads = min(q.shape[0], torch.get_num_threads())
    if threads < 2:
        for b in range(q.shape[0]):
            search(b)
    else:
        with _alarm_deferred():
            list(_pool(threads).map(search, range(q.shape[0])))
    return torch.from_numpy(out)


@contextmanager
def _alarm_deferred() -> Iterator[None]:
    """SIGALRM's handler runs after the block, not inside it.

    RQ's job timeout raises its exception from that handler; deferred, it
    is raised here, once the searches are done, as it was before the pool,
    rather than while the pool's threads still write the result. (Added
    for a CI run whose work horse trained past its timeout; the cause
    proved to be elsewhere: a checkpoint upload's error handler swallowed
    the timeout, see worker/progress.py.) Handlers can only be swapped
    from the main thread; elsewhere (and for a handler not set from
    Python) the block runs as it is.
    """
    previous = signal.getsignal(signal.SIGALRM)
    if threading.current_thread() is not threading.main_thread() or previous is None:
        yield
        return
    fired: list[int] = []
    signal.signal(signal.SIGALRM, lambda signum, frame: fired.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGALRM, previous)
        if fired:
            signal.raise_signal(signal.SIGALRM)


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
    idx = idx.to(points.device)
    if c >= _INDEX_SELECT_MIN_CHANNELS:
        offsets = torch.arange(b, device=points.device).mul_(n).view(b, *([1] * (idx.dim() - 1)))
        rows = (idx + offsets).reshape(-1)
        return points.reshape(b * n, c).index_select(0, rows).reshape(*idx.shape, c)
    flat = idx.reshape(b, -1)
    out = torch.gather(points, 1, flat.unsqueeze(-1).expand(-1, -1, c))
    return out.reshape(*idx.shape, c)
