"""The take-off's corners (flight.offboard.takeoff.takeoff_waypoints)."""

from __future__ import annotations

import numpy as np
import pytest

from flight.offboard.takeoff import CLIMB_M, OFFSET_M, describe_takeoff, takeoff_waypoints


def test_that_a_vehicle_under_the_first_waypoint_climbs_straight_to_it() -> None:
    # Fixture / Test
    corners = takeoff_waypoints((0.0, 0.0, 0.01), (OFFSET_M * 0.9, 0.0, 1.0), 0.01)
    # Assert
    assert np.array_equal(corners, [[0.0, 0.0, 0.01], [OFFSET_M * 0.9, 0.0, 1.0]])
    assert describe_takeoff(corners) == ""


def test_that_a_vehicle_aside_climbs_to_the_waypoints_height_then_flies_level() -> None:
    # Fixture / Test
    corners = takeoff_waypoints((1.0, 2.0, -0.46), (-1.0, 0.0, 1.0), -0.46)
    # Assert
    assert np.array_equal(corners, [[1.0, 2.0, -0.46], [1.0, 2.0, 1.0], [-1.0, 0.0, 1.0]])
    assert describe_takeoff(corners) == ("take-off: the vehicle rests 2.83 m from under the first waypoint; "
                                         "climbing to z = 1.000 m before it moves sideways")


@pytest.mark.parametrize("first_z", [0.0, 0.1])
def test_that_a_low_first_waypoint_aside_is_reached_over_the_floor_and_from_above(first_z: float) -> None:
    # Fixture / Test
    corners = takeoff_waypoints((0.0, 0.0, 0.0), (1.0, 0.0, first_z), 0.0)
    # Assert: never sideways on the floor
    assert np.allclose(corners, [[0, 0, 0], [0, 0, CLIMB_M], [1, 0, CLIMB_M], [1, 0, first_z]])
