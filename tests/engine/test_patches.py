"""Local patches (selfsample/patches.py): draws from one neighbourhood, at the scan's resolution."""

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from harness.shapes import cube_surface
from selfsample.patches import PatchSampler, make_sampler
from selfsample.sampling import SubsetSampler
from selfsample.train import TrainConfig, Trainer


def _cube(n: int = 6000) -> tuple[np.ndarray, np.ndarray]:
    pts = cube_surface(n, noise=0.005, seed=4)
    labels = (np.abs(pts) > 0.9).sum(axis=1) >= 2  # near the cube's edges
    return pts, labels


def _sampler(patch_size: int = 1500, **kw) -> PatchSampler:
    pts, labels = _cube()
    return PatchSampler(pts, labels, 256, 0.6, 0.2, np.random.default_rng(0), patch_size=patch_size, **kw)


def test_source_and_target_are_disjoint_and_come_from_one_patch():
    sampler = _sampler()
    pts = sampler.points
    for _ in range(5):
        source, target = sampler.sample()
        assert len(source) == 256 and len(target) == 256
        assert not np.intersect1d(source, target).size
        both = np.concatenate([source, target])
        centre = pts[both].mean(axis=0)
        # every drawn point lies among the patch's 1,500 points: far fewer than the cloud's 6,000
        radius = np.linalg.norm(pts[both] - centre, axis=1).max()
        inside = cKDTree(pts).query_ball_point(centre, radius)
        assert len(inside) < len(pts) / 2


def test_patch_draws_keep_their_share_of_positives_where_the_patch_has_them():
    sampler = _sampler(patch_size=3000)
    shares = [sampler.labels[sampler.sample()[1]].mean() for _ in range(20)]
    assert max(shares) == pytest.approx(0.6, abs=0.01)  # a patch on an edge fills the target's share


def test_synthesis_keeps_only_the_sources_in_each_patchs_core():
    sampler = _sampler(target_size=0, patch_size=1000)
    idx, keep = sampler.synthesis_batch(3)
    assert idx.shape == keep.shape == (3, 256)
    assert 0.3 < keep.mean() < 0.7  # the core is the nearest half of each patch
    for row, mask in zip(idx, keep, strict=True):
        centre = sampler.points[row[mask]].mean(axis=0)
        kept = np.linalg.norm(sampler.points[row[mask]] - centre, axis=1).mean()
        dropped = np.linalg.norm(sampler.points[row[~mask]] - centre, axis=1).mean()
        assert kept < dropped


def test_a_patch_of_every_point_is_the_global_draw():
    pts, labels = _cube(2000)
    sampler = make_sampler(pts, labels, 256, 0.6, 0.2, np.random.default_rng(0), patch_size=len(pts))
    assert isinstance(sampler, SubsetSampler)
    assert isinstance(make_sampler(pts, labels, 256, 0.6, 0.2, np.random.default_rng(0)), SubsetSampler)


def test_a_patch_too_small_for_source_and_target_is_refused():
    with pytest.raises(ValueError, match="must hold the source and target"):
        _sampler(patch_size=400)


def test_training_on_patches_resumes_exactly_from_a_checkpoint(tmp_path):
    pts, labels = _cube(3000)
    pts = pts / np.sqrt(3)
    cfg = TrainConfig(
        subset_size=256,
        batch_size=2,
        lr=2e-3,
        max_iterations=12,
        min_iterations=0,
        time_budget=1e9,
        eval_interval=4,
        patience=50,
        p_target=0.6,
        p_source=0.2,
        seed=5,
        patch_size=800,
    )
    straight = Trainer(pts, labels, cfg, torch.device("cpu"))
    straight.run()
    ckpt = tmp_path / "run.ckpt"
    first = Trainer(pts, labels, cfg, torch.device("cpu"))
    first.run(checkpoint_path=ckpt, checkpoint_every=4, should_stop=lambda: first.iteration >= 8)
    second = Trainer(pts, labels, cfg, torch.device("cpu"))
    out = second.run(checkpoint_path=ckpt, checkpoint_every=4)
    assert isinstance(second.sampler, PatchSampler)
    assert out.resumed_from == 8
    for a, b in zip(straight.ema.module.parameters(), second.ema.module.parameters(), strict=True):
        assert torch.equal(a, b)


def test_by_default_a_part_of_20k_points_trains_on_the_whole_scan_and_a_larger_scan_on_patches():
    from selfsample.params import JobParams
    from selfsample.preparation import resolve_patch_size

    p = JobParams().resolved()
    assert resolve_patch_size(p, 20_000, 2048, 8192) == 0
    assert resolve_patch_size(p, 500_000, 2048, 8192) == 2 * (2048 + 8192)
    assert resolve_patch_size(JobParams(patch_size=0), 500_000, 2048, 8192) == 0
    assert resolve_patch_size(JobParams(patch_size=5000), 500_000, 2048, 8192) == 2048 + 8192  # must hold both
