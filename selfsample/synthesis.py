"""Synthesis: any number of consolidated points from a trained G.

The paper's inference (section 3.4): subsets of the input go through G
and the displaced points are concatenated.

The subsets are drawn like the *training sources* (p_S positives), not
uniformly. G only ever saw source-distributed subsets; fed uniform ones
in sharp mode it displaced points past the edges (measured on a noisy
cube after 300 iterations: mean distance to the true surface 0.065 with
uniform subsets, 0.015 with source-distributed ones, input 0.016). Every subset gives
different offsets for the same input point (G sees different neighbours),
so more subsets mean more coverage, not duplicates. Subsets are processed
``batch`` at a time and written into one preallocated array, so memory is
the output plus one batch, whatever size is asked for.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from selfsample.sampling import Sampler


@torch.no_grad()
def synthesise(
    model: torch.nn.Module,
    points: np.ndarray,
    n_out: int,
    sources: Sampler,
    device: torch.device,
    batch: int = 4,
    autocast: bool = False,
    on_chunk: Callable[[int, int], None] | None = None,
) -> np.ndarray:
    """(N, 3) unit-frame input -> (n_out, 3) float32 synthesised points.

    ``sources`` is a sampler built like the training one (its RNG drives
    the draw; a :class:`selfsample.patches.PatchSampler` keeps only the
    predictions in its patches' cores). Exactly ``n_out`` points come back:
    the last batch is trimmed at random so no region is favoured. ``on_chunk(done, total)``
    reports progress.
    """
    if n_out < 1:
        raise ValueError("n_out must be positive")
    model.eval()
    m = sources.subset_size
    src_all = torch.from_numpy(np.ascontiguousarray(points, dtype=np.float32)).to(device)
    out = np.empty((n_out, 3), dtype=np.float32)
    done = 0
    while done < n_out:
        b = min(batch, -(-(n_out - done) // m))
        idx, keep = sources.synthesis_batch(b)
        src = src_all[torch.from_numpy(idx).to(device)]
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=autocast):
            offsets = model(src)
        pred = (src + offsets.float()).reshape(-1, 3).cpu().numpy()[keep.reshape(-1)]
        take = min(pred.shape[0], n_out - done)
        if take < pred.shape[0]:
            pred = pred[sources.rng.choice(pred.shape[0], size=take, replace=False)]
        out[done : done + take] = pred
        done += take
        if on_chunk is not None:
            on_chunk(done, n_out)
    return out
