"""Synthesis: any number of consolidated points from a trained G.

The paper's inference (section 3.4): random subsets of the input go
through G and the displaced points are concatenated. Every subset gives
different offsets for the same input point (G sees different neighbours),
so more subsets mean more coverage, not duplicates. Subsets are processed
``batch`` at a time and written into one preallocated array, so memory is
the output plus one batch, whatever size is asked for.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
import torch


@torch.no_grad()
def synthesise(
    model: torch.nn.Module,
    points: np.ndarray,
    n_out: int,
    subset_size: int,
    rng: np.random.Generator,
    device: torch.device,
    batch: int = 4,
    autocast: bool = False,
    on_chunk: Callable[[int, int], None] | None = None,
) -> np.ndarray:
    """(N, 3) unit-frame input -> (n_out, 3) float32 synthesised points.

    Exactly ``n_out`` points come back: the last batch is trimmed at random
    so no region is favoured. ``on_chunk(done, total)`` reports progress.
    """
    if n_out < 1:
        raise ValueError("n_out must be positive")
    n = points.shape[0]
    m = min(subset_size, n)
    model.eval()
    src_all = torch.from_numpy(np.ascontiguousarray(points, dtype=np.float32)).to(device)
    out = np.empty((n_out, 3), dtype=np.float32)
    done = 0
    while done < n_out:
        b = min(batch, -(-(n_out - done) // m))
        idx = np.stack([rng.choice(n, size=m, replace=False) for _ in range(b)])
        src = src_all[torch.from_numpy(idx).to(device)]
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=autocast):
            offsets = model(src)
        pred = (src + offsets.float()).reshape(-1, 3).cpu().numpy()
        take = min(pred.shape[0], n_out - done)
        if take < pred.shape[0]:
            pred = pred[rng.choice(pred.shape[0], size=take, replace=False)]
        out[done : done + take] = pred
        done += take
        if on_chunk is not None:
            on_chunk(done, n_out)
    return out
