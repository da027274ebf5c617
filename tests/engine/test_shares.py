"""The long loops over a cloud report how far they are (selfsample.events.Share), so no step goes quiet.

Each is run on a cloud of several chunks; what it reports must rise, end at
1, and come at least once per chunk. The results themselves are pinned by
each module's own tests: reporting must not change them.
"""

from __future__ import annotations

import numpy as np
import pytest

from selfsample.creases import scan_creases
from selfsample.emphasis import edge_weighted_subset
from selfsample.evenness import STEPS, even_subset
from selfsample.events import chunk_starts, within
from selfsample.labels import estimate_normals, label_points
from selfsample.outliers import drop_outliers, inlier_mask
from selfsample.params import Mode
from selfsample.strays import keep_supported

N = 70_000  # more than one chunk of every loop (32k or 64k points)


@pytest.fixture(scope="module")
def box() -> np.ndarray:
    """Points on the faces of a unit box, with a little noise: creases on every edge."""
    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.5, 0.5, (N, 3))
    axis = rng.integers(0, 3, N)
    pts[np.arange(N), axis] = np.sign(rng.uniform(-1, 1, N)) * 0.5
    return pts + rng.normal(0, 0.002, pts.shape)


def reported(run) -> list[float]:
    shares: list[float] = []
    run(shares.append)
    return shares


def rises_to_one(shares: list[float], at_least: int) -> None:
    assert len(shares) >= at_least, shares
    assert all(b >= a for a, b in zip(shares, shares[1:], strict=False)), shares
    assert 0.0 <= shares[0] and shares[-1] == pytest.approx(1.0)


def test_chunk_starts_reports_after_each_chunk_and_within_maps_a_part():
    shares: list[float] = []
    assert list(chunk_starts(10, 4, within(shares.append, 0.5, 1.0))) == [0, 4, 8]
    assert shares == pytest.approx([0.5 + 0.5 * 0.4, 0.5 + 0.5 * 0.8, 1.0])
    assert within(None, 0, 1) is None


@pytest.mark.parametrize("mode", [Mode.sharp, Mode.sparse])
def test_labels_report_their_share_without_changing_the_labels(box, mode):
    plain = label_points(box, mode, 16)
    shares: list[float] = []
    assert np.array_equal(label_points(box, mode, 16, share=shares.append), plain)
    rises_to_one(shares, N // 32_768)


def test_outlier_and_stray_tests_report_their_share_without_changing_what_they_keep(box):
    assert np.array_equal(inlier_mask(box, share=lambda s: None), inlier_mask(box))
    rises_to_one(reported(lambda share: drop_outliers(box, N - 100, share)), N // 65_536)
    made = box[::2] + 0.001
    kept = keep_supported(made, box, len(made) - 50, np.random.default_rng(1))
    again = keep_supported(made, box, len(made) - 50, np.random.default_rng(1), share=lambda s: None)
    assert np.array_equal(kept, again)
    rises_to_one(
        reported(lambda share: keep_supported(made, box, len(made) - 50, np.random.default_rng(1), share=share)), 4
    )


def test_normals_and_the_scan_crease_test_report_their_share(box):
    rises_to_one(reported(lambda share: estimate_normals(box, 16, share)), N // 32_768)
    scan = box[:40_000]  # its crease test works in chunks of 2048 points: 40k are plenty
    asked = scan[::10]
    plain = scan_creases(scan, asked)
    shares: list[float] = []
    ok, fillet = scan_creases(scan, asked, share=shares.append)
    assert np.array_equal(ok, plain[0]) and np.array_equal(fillet, plain[1])
    rises_to_one(shares, 5)


def test_the_output_draws_report_their_share_without_changing_what_they_keep(box):
    """Sharp mode's edge-weighted draw labels the whole synthesised cloud (twice the
    output), sparse mode's voxel draw bisects over five times the output."""
    draw = lambda share: edge_weighted_subset(box, N // 2, 2.0, 16, np.random.default_rng(2), share)  # noqa: E731
    assert np.array_equal(draw(None), draw(lambda s: None))
    rises_to_one(reported(draw), N // 32_768)
    even = lambda share: even_subset(box, N // 5, np.random.default_rng(2), share)  # noqa: E731
    assert np.array_equal(even(None), even(lambda s: None))
    shares = reported(even)
    assert len(shares) == STEPS and shares == sorted(shares) and shares[-1] < 1.0
