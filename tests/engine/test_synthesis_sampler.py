"""Prepared.synthesis_sampler (selfsample/pipeline.py): synthesis subsets are
``synthesis_factor`` times training's, with training's share of positives,
and never more than half the input."""

from __future__ import annotations

import numpy as np
import pytest

from harness.shapes import cube_surface
from selfsample.io import PointCloud
from selfsample.params import JobParams
from selfsample.pipeline import prepare


def _prepared(n: int, **params):
    cloud = PointCloud(cube_surface(n, noise=0.01, seed=3), None)
    return prepare(cloud, JobParams(mode="sharp", device="cpu", **params))


def _heavily_labelled_cube():
    """4,000 noisy cube points, 1,767 labelled sharp, 1,024-point subsets of the whole cloud, p_T 0.85."""
    cloud = PointCloud(cube_surface(4000, noise=0.02, seed=7), None)
    params = JobParams(mode="sharp", device="cpu", subset_size=1024, p_target=0.85, p_source=0.2, patch_size=0)
    return prepare(cloud, params)


def test_factor_one_draws_exactly_like_training():
    prep = _prepared(4000, synthesis_factor=1)
    a = prep.synthesis_sampler(np.random.default_rng(0)).sample()[0]
    b = prep.sampler(np.random.default_rng(0)).sample()[0]
    assert np.array_equal(a, b)


def test_factor_two_doubles_the_subset_and_keeps_the_share_of_positives():
    prep = _prepared(12000)
    train = prep.sampler(np.random.default_rng(0))
    synth = prep.synthesis_sampler(np.random.default_rng(0))
    assert synth.subset_size == 2 * train.subset_size
    source = synth.sample()[0]
    assert len(np.unique(source)) == synth.subset_size
    share = prep.labels[source].mean()
    assert abs(share - train.source_positives / train.subset_size) < 1e-3


def test_synthesis_subsets_never_exceed_half_the_input():
    prep = _prepared(3000, synthesis_factor=8, patch_size=0)
    assert prep.synthesis_sampler(np.random.default_rng(0)).subset_size == len(prep.unit) // 2


def test_synthesis_subsets_of_a_patch_never_exceed_the_patch():
    prep = _prepared(12000, synthesis_factor=8, patch_size=9000)
    assert prep.patch_size == 9000
    assert prep.synthesis_sampler(np.random.default_rng(0)).subset_size == prep.patch_size


def test_synthesis_subsets_of_half_the_input_keep_trainings_share_of_positives():
    # Subsets a quarter of a noisy cube whose labels mark many points;
    # synthesis sources (twice as large, half the cube) must hold training
    # sources' share of positives, which a target drawn with them would take.
    prep = _heavily_labelled_cube()
    train = prep.sampler(np.random.default_rng(0))
    synth = prep.synthesis_sampler(np.random.default_rng(0))
    assert synth.subset_size == len(prep.unit) // 2
    source, target = synth.sample()
    assert len(np.unique(source)) == synth.subset_size and target.size == 0
    share = train.source_positives / train.subset_size
    assert abs(prep.labels[source].mean() - share) < 2 / synth.subset_size


def test_training_sources_get_their_share_of_positives_on_a_heavily_labelled_small_cloud():
    # With the target sized by p_T alone it took every positive and sources drew 1 in 1,024.
    prep = _heavily_labelled_cube()
    train = prep.sampler(np.random.default_rng(0))
    source, target = train.sample()
    assert prep.labels[source].sum() == round(0.2 * 1024)
    assert prep.labels[target].mean() == pytest.approx(0.85, abs=1 / train.target_size)
