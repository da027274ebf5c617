"""The unit frame: any scan goes into the unit sphere and every output comes back in its units."""

from __future__ import annotations

import numpy as np
import pytest

from selfsample.frame import Frame, fit_frame


def survey_scan() -> np.ndarray:
    """Metres far from the origin, as a georeferenced scan is: 4 m x 2 m x 1 m at (5e5, 4e6, 120)."""
    rng = np.random.default_rng(0)
    return np.array([500_000.0, 4_000_000.0, 120.0]) + rng.uniform(0, 1, (500, 3)) * [4.0, 2.0, 1.0]


def test_fit_frame_puts_every_point_inside_the_unit_sphere_with_box_corners_on_it():
    points = survey_scan()
    unit = fit_frame(points).to_unit(points)
    low, high = unit.min(axis=0), unit.max(axis=0)
    np.testing.assert_allclose((low + high) / 2, 0.0, atol=1e-9)  # centred on the box
    assert np.linalg.norm(high - low) == pytest.approx(2.0)  # box diagonal 2: corners at radius 1
    assert np.linalg.norm(unit, axis=1).max() <= 1.0 + 1e-9


def test_from_unit_maps_back_to_the_input_coordinates_and_units():
    points = survey_scan()
    frame = fit_frame(points)
    back = frame.from_unit(frame.to_unit(points))
    np.testing.assert_allclose(back, points, rtol=0, atol=1e-9)  # nanometres on 4e6 m


def test_frame_is_a_similarity_so_shapes_keep_their_proportions():
    points = survey_scan()
    unit = fit_frame(points).to_unit(points)
    d_in = np.linalg.norm(points[1:] - points[:-1], axis=1)
    d_unit = np.linalg.norm(unit[1:] - unit[:-1], axis=1)
    np.testing.assert_allclose(d_unit / d_in, d_unit[0] / d_in[0], rtol=1e-9)


def test_frame_round_trips_through_a_plain_dict():
    frame = fit_frame(survey_scan())
    again = Frame.from_dict(frame.to_dict())
    np.testing.assert_array_equal(again.centre, frame.centre)
    assert again.scale == frame.scale


def test_fit_frame_refuses_identical_points():
    with pytest.raises(ValueError, match="identical"):
        fit_frame(np.ones((10, 3)))


@pytest.mark.parametrize("scale", [0.0, -1.0, float("nan")])
def test_frame_refuses_a_scale_that_cannot_be_inverted(scale):
    with pytest.raises(ValueError, match="scale"):
        Frame(centre=np.zeros(3), scale=scale)
