"""Tests for flight.planning.simplify: line-of-sight waypoints stay free; trajectory samples are checked against the boxes."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from flight.errors import PlanningError
from flight.planning.occupancy import OccupancyGrid
from flight.planning.search import plan
from flight.planning.simplify import first_collision, simplify_path
from flight.planning.world import Block, World
from tests.box_geometry import min_distance_to_boxes

WALL_WORLD = World((0.0, 4.0, 0.0, 4.0, 0.0, 2.0), (Block((1.9, 2.1, 0.0, 3.0, 0.0, 2.0)),))


def is_subsequence(short: np.ndarray, long: np.ndarray) -> bool:
    it = iter(map(tuple, long))
    return all(any(p == q for q in it) for p in map(tuple, short))


def test_that_a_clear_line_of_sight_simplifies_to_its_two_ends() -> None:
    # Fixture
    grid = OccupancyGrid.from_world(World.empty((0.0, 4.0, 0.0, 4.0, 0.0, 2.0)), 0.1, 0.2)
    path = plan(grid, [0.31, 0.42, 0.5], [3.6, 3.1, 1.5]).path_m

    # Test
    waypoints = simplify_path(grid, path)

    # Assert
    assert len(path) > 20
    assert np.array_equal(waypoints, path[[0, -1]])


def test_that_simplified_waypoints_go_round_the_wall_and_keep_the_margin() -> None:
    # Fixture
    grid = OccupancyGrid.from_world(WALL_WORLD, 0.1, 0.2)
    path = plan(grid, [1.0, 1.0, 1.0], [3.0, 1.0, 1.0]).path_m

    # Test
    waypoints = simplify_path(grid, path)

    # Assert
    assert 3 <= len(waypoints) <= 5
    assert is_subsequence(waypoints, path)
    assert np.array_equal(waypoints[0], path[0]) and np.array_equal(waypoints[-1], path[-1])
    assert np.max(waypoints[:, 1]) > 3.0
    clearance = min_distance_to_boxes(waypoints, WALL_WORLD.blocks_array())
    assert clearance >= 0.2 - grid.move_tolerance_m(26) - 1e-9


def test_that_a_path_with_a_blocked_segment_is_kept_as_it_is_not_made_worse() -> None:
    # Fixture: a hand-made path straight through the wall.
    grid = OccupancyGrid.from_world(WALL_WORLD, 0.1, 0.2)
    path = np.array([[1.0, 1.0, 1.0], [1.5, 1.0, 1.0], [2.5, 1.0, 1.0], [3.0, 1.0, 1.0]])

    # Test
    waypoints = simplify_path(grid, path)

    # Assert: the blocked middle segment cannot be removed, so both its ends stay.
    assert np.array_equal(waypoints, path)


def test_that_short_paths_come_back_unchanged_and_bad_shapes_are_refused() -> None:
    # Fixture
    grid = OccupancyGrid.from_world(WALL_WORLD, 0.1, 0.2)

    # Test
    two = simplify_path(grid, [[0.5, 0.5, 0.5], [1.0, 1.0, 1.0]])

    # Assert
    assert two.tolist() == [[0.5, 0.5, 0.5], [1.0, 1.0, 1.0]]
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        simplify_path(grid, [0.5, 0.5, 0.5])


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_that_on_random_worlds_simplification_is_shorter_and_stays_free(seed: int) -> None:
    # Fixture
    rng = np.random.default_rng(seed)
    blocks = []
    for _ in range(rng.integers(1, 9)):
        c = rng.uniform([0.0, 0.0, 0.0], [3.0, 3.0, 1.5])
        h = rng.uniform(0.05, 0.6, 3)
        blocks.append(Block((c[0] - h[0], c[0] + h[0], c[1] - h[1], c[1] + h[1], c[2] - h[2], c[2] + h[2])))
    world = World((0.0, 3.0, 0.0, 3.0, 0.0, 1.5), tuple(blocks))
    grid = OccupancyGrid.from_world(world, 0.1, 0.15)
    try:
        path = plan(grid, rng.uniform(0.2, [2.8, 2.8, 1.3]), rng.uniform(0.2, [2.8, 2.8, 1.3])).path_m
    except PlanningError:
        assume(False)
        return

    # Test
    waypoints = simplify_path(grid, path)

    # Assert
    length = float(np.linalg.norm(np.diff(waypoints, axis=0), axis=1).sum())
    assert length <= float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()) + 1e-9
    assert is_subsequence(waypoints, path)
    assert min_distance_to_boxes(waypoints, world.blocks_array(), 0.005) >= 0.15 - grid.move_tolerance_m() - 1e-9


def test_that_first_collision_reports_the_earliest_sample_inside_the_margin() -> None:
    # Fixture: a straight flight at 1 m/s through the wall's end at y = 3.
    grid = OccupancyGrid.from_world(WALL_WORLD, 0.1, 0.2)
    t = np.linspace(0.0, 2.0, 201)
    positions = np.column_stack([1.0 + t, np.full_like(t, 3.1), np.full_like(t, 1.0)])

    # Test
    hit = first_collision(grid, t, positions)

    # Assert: the margin is entered where the distance to the corner (1.9, 3.0) drops below 0.2 - tol.
    assert hit is not None
    need = 0.2 - grid.move_tolerance_m()
    x_enter = 1.9 - math.sqrt(need**2 - 0.1**2)
    assert 0.0 <= hit.position_m[0] - x_enter <= 0.01 + 1e-12  # the first 1 cm sample past the entry
    assert hit.time_s == pytest.approx(hit.position_m[0] - 1.0)
    assert hit.clearance_m < need
    assert np.all(grid.clearance_m(positions[: hit.sample_index]) >= need - 1e-9)
    assert "inside the 0.200 m safety margin" in hit.describe(0.2)


def test_that_a_trajectory_that_keeps_clear_has_no_collision() -> None:
    # Fixture
    grid = OccupancyGrid.from_world(WALL_WORLD, 0.1, 0.2)
    t = np.linspace(0.0, 2.0, 101)
    positions = np.column_stack([1.0 + t, np.full_like(t, 3.5), np.full_like(t, 1.0)])

    # Test
    hit = first_collision(grid, t, positions)

    # Assert
    assert hit is None
    assert first_collision(grid, np.zeros(0), np.zeros((0, 3))) is None


def test_that_a_trajectory_leaving_the_bounds_is_a_collision() -> None:
    # Fixture
    grid = OccupancyGrid.from_world(WALL_WORLD, 0.1, 0.2, inflate_bounds=False)
    t = np.array([0.0, 1.0, 2.0])
    positions = np.array([[1.0, 1.0, 1.0], [1.0, 1.0, 1.9], [1.0, 1.0, 2.1]])

    # Test
    hit = first_collision(grid, t, positions)

    # Assert
    assert hit is not None and hit.sample_index == 2 and hit.clearance_m < 0
