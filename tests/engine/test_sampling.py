"""Source/target subsets: disjoint, full, with the asked-for share of positives, reproducible."""

from __future__ import annotations

import numpy as np
import pytest

from selfsample.sampling import SubsetSampler


def labels_with(n: int, positives: int, seed: int = 0) -> np.ndarray:
    labels = np.zeros(n, dtype=bool)
    labels[np.random.default_rng(seed).choice(n, positives, replace=False)] = True
    return labels


def sampler(labels, m=1000, p_t=0.85, p_s=0.2, seed=0, **kw) -> SubsetSampler:
    return SubsetSampler(labels, m, p_t, p_s, np.random.default_rng(seed), **kw)


def test_source_and_target_are_disjoint_full_and_valid_indices():
    s = sampler(labels_with(10_000, 3000))
    for _ in range(50):
        source, target = s.sample()
        assert source.shape == target.shape == (1000,)
        assert source.dtype == target.dtype == np.int64
        assert len(np.unique(source)) == len(np.unique(target)) == 1000
        assert len(np.intersect1d(source, target)) == 0
        assert source.min() >= 0 and target.max() < 10_000


def test_positive_fractions_are_p_target_and_p_source():
    labels = labels_with(10_000, 3000)
    s = sampler(labels, p_t=0.85, p_s=0.2)
    for _ in range(20):
        source, target = s.sample()
        assert labels[target].sum() == 850
        assert labels[source].sum() == 200


def test_target_tops_up_with_negatives_when_positives_run_short():
    labels = labels_with(10_000, 300)  # target wants 850 positives; only 300 exist
    s = sampler(labels)
    source, target = s.sample()
    assert labels[target].sum() == 300 and len(target) == 1000
    assert labels[source].sum() == 0  # none left for the source
    assert len(np.intersect1d(source, target)) == 0


def test_source_tops_up_with_what_the_target_left():
    labels = labels_with(10_000, 1000)  # 850 to the target, 150 left for 200 wanted
    source, target = sampler(labels).sample()
    assert labels[target].sum() == 850
    assert labels[source].sum() == 150 and len(source) == 1000


def test_positives_top_up_when_negatives_run_short():
    labels = labels_with(2000, 1700)  # 300 negatives: the source wants 800
    s = sampler(labels, m=1000, p_t=0.85, p_s=0.2)
    source, target = s.sample()
    assert (~labels[target]).sum() == 150
    assert (~labels[source]).sum() == 150 and labels[source].sum() == 850
    assert len(np.intersect1d(source, target)) == 0 and len(source) == len(target) == 1000


def test_without_labels_subsets_are_plain_random_and_disjoint():
    s = SubsetSampler(None, 500, 0.85, 0.2, np.random.default_rng(1), n_points=1000)
    assert not s.balanced
    seen = np.zeros(1000, dtype=int)
    for _ in range(200):
        source, target = s.sample()
        assert len(np.intersect1d(source, target)) == 0
        seen[target] += 1
    assert seen.min() > 50 and seen.max() < 150  # every point is a target about 100 times


def test_all_negative_labels_draw_like_random_mode():
    source, target = sampler(np.zeros(5000, dtype=bool), m=2000).sample()
    assert len(np.union1d(source, target)) == 4000


def test_subsets_are_in_random_order_not_positives_first():
    labels = labels_with(10_000, 3000)
    _, target = sampler(labels).sample()
    assert not labels[target[:850]].all()


def test_same_seed_gives_the_same_subsets_and_different_seeds_do_not():
    labels = labels_with(5000, 1500)
    a = [sampler(labels, seed=3).sample() for _ in range(2)]
    np.testing.assert_array_equal(a[0][0], a[1][0])
    np.testing.assert_array_equal(a[0][1], a[1][1])
    other = sampler(labels, seed=4).sample()
    assert not np.array_equal(a[0][1], other[1])


def test_sample_batch_stacks_independent_pairs():
    labels = labels_with(10_000, 3000)
    source, target = sampler(labels, m=800).sample_batch(4)
    assert source.shape == target.shape == (4, 800)
    for s, t in zip(source, target, strict=True):
        assert len(np.intersect1d(s, t)) == 0
        assert labels[t].sum() == 680 and labels[s].sum() == 160
    assert not np.array_equal(target[0], target[1])


@pytest.mark.parametrize(
    "args,phrase",
    [
        ((np.zeros(100, bool), 51, 0.8, 0.2), "half the points"),
        ((np.zeros(100, bool), 10, 1.5, 0.2), "p_target"),
        ((np.zeros(100, bool), 10, 0.8, -0.1), "p_source"),
        ((None, 10, 0.8, 0.2), "n_points"),
    ],
    ids=["too_big", "p_target", "p_source", "no_labels_no_size"],
)
def test_impossible_requests_are_refused(args, phrase):
    with pytest.raises(ValueError, match=phrase):
        SubsetSampler(*args, np.random.default_rng(0))


def test_a_larger_target_keeps_its_positive_share_and_stays_disjoint():
    labels = np.zeros(5000, dtype=bool)
    labels[:2000] = True
    sampler = SubsetSampler(labels, 500, 0.85, 0.2, np.random.default_rng(0), target_size=2000)
    src, tgt = sampler.sample()
    assert src.shape == (500,) and tgt.shape == (2000,)
    assert np.intersect1d(src, tgt).size == 0
    assert labels[tgt].mean() == pytest.approx(0.85, abs=0.01)
    assert labels[src].mean() == pytest.approx(0.2, abs=0.01)


def test_a_target_that_leaves_the_source_too_few_points_is_refused():
    with pytest.raises(ValueError, match="target_size"):
        SubsetSampler(None, 400, 0.5, 0.5, np.random.default_rng(0), n_points=1000, target_size=700)
