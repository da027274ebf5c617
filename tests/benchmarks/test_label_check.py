"""The label benchmark's arithmetic: precision/recall of labels against true near-edge points."""

from __future__ import annotations

import numpy as np

from benchmarks.quality.label_check import candidate_scores, precision_at_recall, precision_recall


def test_precision_and_recall_count_labelled_points_near_an_edge():
    labels = np.array([True, True, False, False, True])
    near = np.array([True, False, True, False, True])
    precision, recall = precision_recall(labels, near)
    assert precision == 2 / 3 and recall == 2 / 3


def test_precision_at_recall_takes_the_fewest_top_scored_points_reaching_it():
    score = np.array([0.9, 0.8, 0.7, 0.6, 0.5])
    near = np.array([True, False, True, False, False])
    precision, share = precision_at_recall(score, near, 1.0)
    assert (precision, share) == (2 / 3, 3 / 5)


def test_every_candidate_score_is_higher_on_a_cube_edge_than_on_a_face_centre():
    rng = np.random.default_rng(0)
    g = np.linspace(-0.5, 0.5, 40)
    u, v = np.meshgrid(g, g)
    faces = [np.c_[u.ravel(), v.ravel(), np.full(u.size, s)] for s in (-0.5, 0.5)]
    cube = np.concatenate([np.roll(f, r, axis=1) for f in faces for r in range(3)])
    cube += rng.normal(0, 1e-4, cube.shape)
    edge = np.argmin(np.linalg.norm(cube - [0.5, 0.5, 0.0], axis=1))
    face = np.argmin(np.linalg.norm(cube - [0.0, 0.0, 0.5], axis=1))
    for name, score in candidate_scores(cube, 16).items():
        assert score[edge] > score[face], name
