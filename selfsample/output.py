"""The output: synthesis from a trained G, then the post-processing steps.

    G --synthesise--> outliers, strays, off-surface points out --> (even density
      or edge emphasis) --> (bilateral / crease post-filter, held to the scan's
      sheets, points off the scan's surface back onto it) --> input frame --> normals

Each step after synthesis removes or moves what G got wrong in a way the
input can show (isolated points, points with no input support, points off
the input's local surface), so the output is never worse than its input
where the network erred.
"""

from __future__ import annotations

import numpy as np
import torch

from selfsample.creases import project_to_creases, scan_creases
from selfsample.emphasis import OVERSAMPLE as EDGE_OVERSAMPLE
from selfsample.emphasis import edge_weighted_subset
from selfsample.evenness import even_subset
from selfsample.events import Share, Step, StepReport, no_report, within
from selfsample.labels import estimate_normals, label_points
from selfsample.orient import orient_normals
from selfsample.outliers import drop_outliers
from selfsample.params import JobParams, Mode, ResolvedParams
from selfsample.postfilter import bilateral_filter
from selfsample.preparation import Prepared
from selfsample.quadrics import onto_scan
from selfsample.reference import Reference
from selfsample.sheets import held_to_sheets
from selfsample.strays import keep_supported
from selfsample.synthesis import synthesise

NORMAL_K = 16
STRAY_MARGIN = 0.03  # synthesise this much more, so outliers and strays can go
EVEN_OVERSAMPLE = 5.0  # even_density synthesises this many times the points asked for
# Shares of the post-filter step's progress: outliers, strays and the output draw, then the
# bilateral filter, the labels and crease test, the pull-back onto the scan's
# surface and the crease projection (roughly their times on a 400k-point output).
STRAYS_SHARE = 0.15
POST_PARTS = (0.5, 0.15, 0.07, 0.13)
#: Where, in the bilateral filter's part, the guard that holds its points to the scan's sheets starts.
SHEETS_START = 0.8
#: A point on a fillet the scan shows moves onto that fillet only when the filter
#: left it farther off than this many noise widths (0: every such point moves).
FILLET_SIGMAS = 1.0


def synthesise_output(
    prep: Prepared,
    model: torch.nn.Module,
    n_out: int,
    *,
    autocast: bool = False,
    input_points: np.ndarray | None = None,
    input_normals: np.ndarray | None = None,
    report: StepReport = no_report,
) -> tuple[np.ndarray, np.ndarray]:
    """``n_out`` consolidated points (input coordinates) and their normals,
    oriented outward (:mod:`selfsample.orient`: by the input's own
    ``input_normals`` at ``input_points`` when the scan had normals).

    synthesise -> drop outliers and strays -> even out the density (sparse
    mode) -> bilateral post-filter -> back to the input's frame (+ the
    input's inliers, given as ``input_points``, when include_input).
    ``report`` hears the synthesis, post-filter and orientation steps.
    """
    p = prep.params
    n_new = max(n_out - len(prep.unit), 0) if p.include_input else n_out
    rng = np.random.default_rng(p.seed + 2)
    n_even = int(np.ceil(n_new * _oversample(p)))
    margin = STRAY_MARGIN if (p.remove_strays or p.remove_outliers) else 0.0
    n_make = int(np.ceil(n_even * (1 + margin)))
    new = np.empty((0, 3))
    if n_new > 0:
        new = synthesise(
            model,
            prep.unit,
            n_make,
            prep.synthesis_sampler(rng),
            prep.device,
            autocast=autocast,
            on_chunk=lambda done, total: report(Step.synthesis, done / total),
        )
        report(Step.post_filter, 0.0)
        share = _post_share(report, 0.0, STRAYS_SHARE)
        if p.remove_outliers:
            # The same test as on the input: what G made of an outlier the
            # input test missed is as isolated in the output as it was there.
            new = drop_outliers(new, n_even, within(share, 0, 0.3))
        if p.remove_strays:
            new = keep_supported(new, prep.unit, n_even, rng, share=within(share, 0.3, 0.7))
        elif len(new) > n_even:
            new = new[rng.choice(len(new), size=n_even, replace=False)]
        if p.even_density:
            new = even_subset(new, n_new, rng, within(share, 0.7, 1))
        elif (weight := ResolvedParams.of(p).edge_weight) > 1:
            new = edge_weighted_subset(new, n_new, weight, ResolvedParams.of(p).k, rng, within(share, 0.7, 1))
        report(Step.post_filter, STRAYS_SHARE)
    new, normals = post_filter_output(new, p, prep.unit, report)
    # The input joins in its own coordinates, so included points are exact.
    parts = [prep.frame.from_unit(new)]
    if p.include_input and input_points is not None:
        parts.append(np.asarray(input_points, dtype=np.float64))
        normals = None
    points = np.concatenate(parts)
    if len(points) > n_out:
        points = points[rng.choice(len(points), size=n_out, replace=False)]
        normals = None
    report(Step.orientation, 0.0)
    if normals is None:
        normals = estimate_normals(
            points, min(NORMAL_K, len(points) - 1), lambda done: report(Step.orientation, 0.5 * done)
        )
    reference = input_points if input_normals is not None else None
    normals = orient_normals(points, normals, reference, input_normals, seed=p.seed)
    report(Step.orientation, 1.0)
    return points, normals.astype(np.float32)


def _oversample(p: JobParams) -> float:
    """Points synthesised per output point, for the draws that choose which to keep."""
    if p.even_density:
        return EVEN_OVERSAMPLE
    return EDGE_OVERSAMPLE if (p.edge_weight or 1.0) > 1 else 1.0


def post_filter_output(
    points: np.ndarray, p: JobParams, scan: np.ndarray | None = None, report: StepReport = no_report
) -> tuple[np.ndarray, np.ndarray | None]:
    """The bilateral post-filter (the paper's last step), or with
    ``bilateral_flat`` only for the points whose sharp labels say flat: the
    filter's precision on the faces without its rounding of the edges
    (sharp case, one model: edge F 0.887 -> 0.895, precision 0.926 -> 0.945,
    recall 0.852 -> 0.850; the whole cloud filtered: 0.876, recall 0.794).
    Given the ``scan``, a filtered point that left the scan's sheet (the filter
    averages two walls closer than its neighbourhood into one) goes back onto it
    (:mod:`selfsample.sheets`). ``crease`` then projects the sharp-labelled points onto the two faces
    fitted around them (:mod:`selfsample.creases`), which puts back the
    edges G rounded; given the ``scan``, only where the scan shows a crease,
    and the sharp-labelled points elsewhere (bores, freeform faces)
    are filtered like the flat ones. Where the scan shows a fillet, its points are
    filtered too and only those left more than :data:`FILLET_SIGMAS` noise widths
    off the fillet fitted there go onto it: each point's fillet is fitted to its own
    neighbourhood, so projecting every point onto its own would jitter the round at
    the scale normals are estimated on (figures in docs/method.md). Given the scan,
    every point the crease step does not place is then held to the scan's own surface: one that the filter
    left a few noise widths off it goes onto it (:func:`selfsample.quadrics.onto_scan`).
    Normals come back where the filter computed them and no point moved after it,
    else None."""
    r = ResolvedParams.of(p)
    if r.post_filter == "none" or len(points) == 0:
        report(Step.post_filter, 1.0)
        return points, None
    smooth, normals = bilateral_filter(
        points,
        r.post_filter_passes,
        on_tile=lambda done, total: report(Step.post_filter, _share(SHEETS_START * done / total, 0)),
    )
    # One tree and one set of normals over the scan, for every step below that checks against it.
    ref = None if scan is None else Reference(scan)
    noise = 0.0 if ref is None else ref.noise
    if ref is not None:
        # Where the filter averaged two walls into one, the point goes back onto its own.
        guarded = _post_share(report, _share(SHEETS_START, 0), _share(1.0, 0))
        smooth = held_to_sheets(points, smooth, ref, noise, share=guarded)
    if r.post_filter == "bilateral":
        report(Step.post_filter, 1.0)
        return smooth, normals
    edges = label_points(
        points, Mode.sharp, r.k, share=within(_post_share(report, _share(0.0, 1), _share(1.0, 1)), 0, 0.4)
    )
    if r.post_filter == "bilateral_flat":
        report(Step.post_filter, 1.0)
        return np.where(edges[:, None], points, smooth), normals
    fillet = np.zeros(len(points))
    if ref is not None and edges.any():
        # Sharp-labelled points where the scan shows a bore or a freeform face rather
        # than two faces are smoothed like the flat ones; where it shows two faces
        # joined by a fillet, they go onto that fillet.
        asked = edges.copy()
        tested = _post_share(report, _share(0.0, 1), _share(1.0, 1))
        edges[asked], fillet[asked] = scan_creases(ref, points[asked], share=within(tested, 0.4, 1))
    report(Step.post_filter, _share(0.0, 2))
    # Fillet points start where the filter put them: the projection onto each point's
    # own fitted fillet only takes those still off it (it jitters the rest).
    mixed = np.where((edges & (fillet == 0))[:, None], points, smooth)
    if ref is not None:
        pulled = _post_share(report, _share(0.0, 2), _share(1.0, 2))
        mixed[~edges] = onto_scan(mixed[~edges], ref, noise, share=pulled)
    # crease: the moved points' normals would be the blurred ones; re-estimated downstream.
    moved, placed = project_to_creases(
        mixed,
        edges,
        on_progress=lambda share: report(Step.post_filter, _share(share, 3)),
        fillet=fillet,
        tolerance=FILLET_SIGMAS * noise,
    )
    if ref is not None and (stuck := edges & ~placed).any():
        # Crease points that no face fit could place are filtered like the rest.
        moved[stuck] = onto_scan(smooth[stuck], ref, noise)
    report(Step.post_filter, 1.0)
    return moved, None


def _share(done: float, part: int) -> float:
    """Share of the post-filter step done, ``done`` of its ``part``-th part (after the
    strays: bilateral filter, labels and crease test, pull-back, projection)."""
    start = STRAYS_SHARE + sum(POST_PARTS[:part])
    return start + done * POST_PARTS[part]


def _post_share(report: StepReport, start: float, end: float) -> Share:
    """The post-filter step's report for a part of it that runs from ``start`` to ``end``."""
    return lambda done: report(Step.post_filter, start + (end - start) * done)
