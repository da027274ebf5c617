"""JobParams (selfsample/params.py), the one model of the engine's job options: what it accepts and what it refuses."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from selfsample.params import JobParams, default_target_size


def test_unknown_post_filter_is_a_validation_error():
    with pytest.raises(ValidationError, match="post_filter"):
        JobParams(post_filter="median")
    with pytest.raises(ValidationError, match="post_filter_passes"):
        JobParams(post_filter_passes=0)


def test_the_engine_takes_no_service_fields():
    with pytest.raises(ValidationError, match="callback_url"):
        JobParams(callback_url="https://station.example/done")
    with pytest.raises(ValidationError, match="label"):
        JobParams(label="scan 1")


def test_noisy_modes_default_to_the_plane_loss_and_sparse_to_plain_distances():
    assert JobParams(mode="sharp").resolved().chamfer == "plane"
    assert JobParams(mode="denoise").resolved().chamfer == "plane"
    assert JobParams(mode="sparse").resolved().chamfer == "plain"
    assert JobParams(mode="sparse", chamfer="squared").resolved().chamfer == "squared"
    with pytest.raises(ValidationError, match="chamfer"):
        JobParams(chamfer="hausdorff")


def test_synthesis_factor_defaults_to_two_in_sharp_mode_and_is_bounded():
    assert JobParams(mode="sharp").resolved().synthesis_factor == 2.0
    assert JobParams(mode="denoise").resolved().synthesis_factor == 1.0
    assert JobParams(mode="sharp", synthesis_factor=1).resolved().synthesis_factor == 1.0
    for bad in (0.1, 9, -1):
        with pytest.raises(ValidationError, match="synthesis_factor"):
            JobParams(synthesis_factor=bad)


def test_sharp_mode_defaults_to_the_crease_filter_and_an_edge_weight_of_two():
    sharp = JobParams(mode="sharp").resolved()
    assert (sharp.post_filter, sharp.edge_weight) == ("crease", 2.0)
    for mode in ("sparse", "denoise"):
        assert JobParams(mode=mode).resolved().edge_weight == 1.0
    assert JobParams(mode="sharp", edge_weight=1).resolved().edge_weight == 1.0
    for bad in (0.5, 17):
        with pytest.raises(ValidationError, match="edge_weight"):
            JobParams(edge_weight=bad)


def test_edge_weight_and_even_density_asked_for_together_are_refused_with_a_reason():
    """Both choose which synthesised points to keep."""
    with pytest.raises(ValidationError, match="ask for one"):
        JobParams(mode="sharp", even_density=True, edge_weight=2)
    assert JobParams(mode="sharp", even_density=True, edge_weight=1).resolved().even_density is True


def test_the_one_a_client_asks_for_turns_the_modes_default_for_the_other_off():
    sparse = JobParams(mode="sparse", edge_weight=2).resolved()
    assert (sparse.even_density, sparse.edge_weight) == (False, 2.0)
    sharp = JobParams(mode="sharp", even_density=True).resolved()
    assert (sharp.even_density, sharp.edge_weight) == (True, 1.0)
    assert JobParams(mode="sparse").resolved().even_density is True


def test_the_default_target_leaves_the_source_its_share_of_positives():
    # 10,000 points, 4,665 labelled sharp (the benchmark's fandisk at that
    # size), p_T 0.6, p_S 0.2, 2,048-point sources: the source's 410
    # positives stay out of the target, which shrinks to keep its 60%.
    size = default_target_size(10_000, 2048, 4665, 0.6, 0.2)
    assert size == int((4665 - 410) / 0.6)
    assert 0.6 * size + 410 <= 4665


def test_with_positives_to_spare_the_default_target_is_four_sources_or_what_the_source_leaves():
    assert default_target_size(40_000, 2048, 20_000, 0.6, 0.2) == 4 * 2048
    assert default_target_size(9000, 2048, 8000, 0.6, 0.2) == 9000 - 2048


def test_the_default_target_is_never_smaller_than_the_source():
    assert default_target_size(10_000, 2048, 300, 0.6, 0.2) == 2048


def test_the_default_output_is_4x_the_input_up_to_a_million_points_and_never_fewer_than_the_input():
    from selfsample.params import default_output_points

    assert default_output_points(20_000) == 80_000
    assert default_output_points(250_000) == 1_000_000
    assert default_output_points(505_000) == 1_000_000
    assert default_output_points(5_000_000) == 5_000_000
