"""Tests for flight.planning.occupancy: the grid matches its definition, conversions, walls, and exact segment checks."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flight.planning.kernels import lattice_offsets
from flight.planning.occupancy import OccupancyGrid, segment_box_distance_m
from flight.planning.world import Block, World


def random_world(rng: np.random.Generator, n_blocks: int, size_m: tuple[float, float, float] = (2.0, 2.0, 1.0)) -> World:
    """Random boxes, some reaching past the bounds, from an injected generator."""
    hi = np.array(size_m)
    blocks = []
    for _ in range(n_blocks):
        centre = rng.uniform(-0.1, hi + 0.1)
        half = rng.uniform(0.02, 0.4, 3)
        lo, up = centre - half, centre + half
        blocks.append(Block((lo[0], up[0], lo[1], up[1], lo[2], up[2])))
    return World((0.0, hi[0], 0.0, hi[1], 0.0, hi[2]), tuple(blocks))


def brute_force_occupancy(world: World, resolution_m: float, margin_m: float, inflate_bounds: bool) -> np.ndarray:
    """The grid's definition, evaluated voxel by voxel with no shared code."""
    lo = np.array(world.bounds_m[0::2])
    hi = np.array(world.bounds_m[1::2])
    shape = [round((h - low) / resolution_m) for low, h in zip(lo, hi)]
    out = np.zeros(shape, dtype=bool)
    inset = margin_m if inflate_bounds else 0.0
    for i in range(shape[0]):
        for j in range(shape[1]):
            for k in range(shape[2]):
                c = lo + (np.array([i, j, k]) + 0.5) * resolution_m
                if np.any(c < lo + inset) or np.any(c > hi - inset):
                    out[i, j, k] = True
                    continue
                for b in world.blocks:
                    e = np.array(b.extents_m)
                    gap = np.maximum(np.maximum(e[0::2] - c, 0.0), c - e[1::2])
                    d = float(np.sqrt(np.sum(gap * gap)))
                    if d < margin_m or d == 0.0:
                        out[i, j, k] = True
                        break
    return out


@pytest.mark.parametrize(("margin_m", "inflate_bounds"), [(0.0, False), (0.15, True), (0.2, False), (0.25, True)])
def test_that_occupancy_matches_its_definition_voxel_by_voxel(margin_m: float, inflate_bounds: bool) -> None:
    # Fixture
    world = random_world(np.random.default_rng(7), 6, (1.0, 0.8, 0.6))

    # Test
    grid = OccupancyGrid.from_world(world, 0.05, margin_m, inflate_bounds=inflate_bounds)

    # Assert
    expected = brute_force_occupancy(world, 0.05, margin_m, inflate_bounds)
    assert grid.shape == expected.shape
    assert np.array_equal(grid.occupied, expected)
    assert 0.0 < grid.occupied.mean() < 1.0


def test_that_the_grid_has_one_voxel_per_resolution_step_and_is_read_only() -> None:
    # Fixture
    world = World.empty((-3.0, 3.0, -3.0, 3.0, 0.0, 3.0))

    # Test
    grid = OccupancyGrid.from_world(world, 0.1, 0.2)

    # Assert
    assert grid.shape == (60, 60, 30)
    assert grid.occupied.dtype == np.bool_ and grid.occupied.nbytes == grid.size
    with pytest.raises(ValueError):
        grid.occupied[30, 30, 15] = True


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-3.0, 3.0), min_size=2, max_size=2), st.floats(0.0, 3.0))
def test_that_a_point_lies_inside_the_voxel_it_maps_to(xy: list[float], z: float) -> None:
    # Fixture
    grid = OccupancyGrid.from_world(World.empty((-3.0, 3.0, -3.0, 3.0, 0.0, 3.0)), 0.1, 0.2)
    point = np.array([xy[0], xy[1], z])

    # Test
    index = grid.index_of(point)

    # Assert
    assert grid.contains_index(index)
    assert np.all(np.abs(grid.center_of(index) - point) <= 0.05 + 1e-9)


def test_that_voxel_centres_map_back_to_their_own_index_and_flat_indices_round_trip() -> None:
    # Fixture
    grid = OccupancyGrid.from_world(World.empty((-1.0, 1.0, 0.0, 3.0, 0.5, 1.5)), 0.1, 0.0)
    index = np.argwhere(np.ones(grid.shape, dtype=bool))

    # Test
    back = grid.index_of(grid.center_of(index))
    flat = grid.flat_index(index)

    # Assert
    assert np.array_equal(back, index)
    assert np.array_equal(flat, np.arange(grid.size))
    assert np.array_equal(grid.unflatten(flat), index)


def test_that_points_on_the_upper_faces_map_into_the_last_voxel_and_outside_points_outside() -> None:
    # Fixture
    grid = OccupancyGrid.from_world(World.empty((0.0, 1.0, 0.0, 1.0, 0.0, 1.0)), 0.1, 0.0)

    # Test
    top = grid.index_of([1.0, 1.0, 1.0])
    outside = grid.index_of([1.05, 0.5, -0.01])

    # Assert
    assert top.tolist() == [9, 9, 9]
    assert not grid.contains_index(outside)
    assert grid.is_occupied_index(outside)
    assert not grid.is_occupied_index(top)


def test_that_inflated_bounds_are_walls_a_margin_thick() -> None:
    # Fixture
    world = World.empty((0.0, 2.0, 0.0, 2.0, 0.0, 2.0))

    # Test
    walled = OccupancyGrid.from_world(world, 0.1, 0.2)
    open_box = OccupancyGrid.from_world(world, 0.1, 0.2, inflate_bounds=False)

    # Assert: centres 0.05 and 0.15 m from a face are inside the margin, 0.25 m is not.
    assert walled.occupied[1, 10, 10] and not walled.occupied[2, 10, 10] and walled.occupied[18, 10, 10]
    assert walled.occupied[10, 10, 0] and not walled.occupied[10, 10, 17]
    assert not open_box.occupied.any()


def test_that_move_tolerance_is_the_chord_bound() -> None:
    # Fixture
    grid = OccupancyGrid.from_world(World.empty((0.0, 1.0, 0.0, 1.0, 0.0, 1.0)), 0.1, 0.2)

    # Test
    tol26 = grid.move_tolerance_m(26)
    tol6 = grid.move_tolerance_m(6)

    # Assert
    assert tol26 == pytest.approx(0.2 - math.sqrt(0.04 - 0.75 * 0.01))
    assert tol26 == pytest.approx(0.0197, abs=1e-4)
    assert tol6 == pytest.approx(0.2 - math.sqrt(0.04 - 0.0025))


def sampled_segment_box_distance(a: np.ndarray, b: np.ndarray, box: np.ndarray, samples: int = 4001) -> float:
    t = np.linspace(0.0, 1.0, samples)[:, None]
    p = a + t * (b - a)
    gap = np.maximum(np.maximum(box[0::2] - p, 0.0), p - box[1::2])
    return float(np.sqrt(np.sum(gap * gap, axis=1)).min())


coordinate = st.floats(-2.0, 2.0, allow_nan=False)
point = st.tuples(coordinate, coordinate, coordinate).map(np.array)


@settings(max_examples=300, deadline=None)
@given(point, point, point, st.tuples(st.floats(0.01, 1.5), st.floats(0.01, 1.5), st.floats(0.01, 1.5)))
def test_that_segment_box_distance_is_the_true_minimum(a: np.ndarray, b: np.ndarray, corner: np.ndarray,
                                                        size: tuple[float, float, float]) -> None:
    # Fixture
    box = np.array([corner[0], corner[0] + size[0], corner[1], corner[1] + size[1], corner[2], corner[2] + size[2]])
    sampled = sampled_segment_box_distance(a, b, box)
    step = float(np.linalg.norm(b - a)) / 4000

    # Test
    exact = float(segment_box_distance_m(a, b, box[None, :])[0])

    # Assert: never above a sampled distance, and within half a sample step of the sampled minimum.
    assert exact <= sampled + 1e-12
    assert exact >= sampled - step / 2 - 1e-9


def test_that_a_denormal_segment_direction_does_not_overflow() -> None:
    # Fixture: found by Hypothesis; 1/5e-324 overflows.
    a, b = np.zeros(3), np.array([0.0, 0.0, 5e-324])

    # Test
    d = segment_box_distance_m(a, b, np.array([[0.5, 1.0, 0.0, 1.0, 0.0, 1.0]]))

    # Assert
    assert d[0] == pytest.approx(0.5)


def test_that_a_segment_through_a_block_is_not_free_but_one_beside_it_is() -> None:
    # Fixture
    world = World((0.0, 4.0, 0.0, 4.0, 0.0, 2.0), (Block((1.9, 2.1, 0.0, 4.0, 0.0, 2.0)),))
    grid = OccupancyGrid.from_world(world, 0.1, 0.2)

    # Test
    crossing = grid.segment_is_free([1.0, 2.0, 1.0], [3.0, 2.0, 1.0])
    beside = grid.segment_is_free([1.0, 1.0, 1.0], [1.0, 3.0, 1.0])
    grazing = grid.segment_clearance_m([1.65, 1.0, 1.0], [1.65, 3.0, 1.0])

    # Assert
    assert not crossing
    assert beside
    assert grazing == pytest.approx(0.25)


def test_that_every_lattice_move_between_free_voxels_keeps_the_chord_bound() -> None:
    # Fixture: every 26-move between free voxel centres of a random world.
    grid = OccupancyGrid.from_world(random_world(np.random.default_rng(3), 8), 0.1, 0.2)
    steps, _ = lattice_offsets(26)
    free = np.argwhere(~grid.occupied)
    tol = grid.move_tolerance_m(26)

    # Test
    worst = math.inf
    checked = 0
    for step in steps[13:]:  # each undirected move once
        ends = free + step
        ok = grid.contains_index(ends)
        ok[ok] = ~grid.occupied[tuple(ends[ok].T)]
        for a, b in zip(grid.center_of(free[ok]), grid.center_of(ends[ok])):
            if grid.clearance_m(np.stack([a, b])).min() < grid.margin_m + 0.3:
                worst = min(worst, grid.segment_clearance_m(a, b))
                checked += 1
                assert grid.segment_is_free(a, b)

    # Assert: the bound holds, and is nearly tight (some diagonal grazes a corner).
    assert checked > 1000
    assert worst >= grid.margin_m - tol - 1e-9
    assert worst < grid.margin_m - 0.3 * tol


def test_that_clearance_counts_walls_only_when_bounds_are_inflated() -> None:
    # Fixture
    world = World((0.0, 2.0, 0.0, 2.0, 0.0, 2.0), (Block((1.0, 1.2, 0.0, 2.0, 0.0, 2.0)),))
    points = np.array([[0.1, 0.5, 1.0], [0.5, 0.5, 1.0], [2.5, 0.5, 1.0]])

    # Test
    walled = OccupancyGrid.from_world(world, 0.1, 0.2).clearance_m(points)
    open_box = OccupancyGrid.from_world(world, 0.1, 0.2, inflate_bounds=False).clearance_m(points)

    # Assert
    np.testing.assert_allclose(walled, [0.1, 0.5, -0.5])
    np.testing.assert_allclose(open_box, [0.9, 0.5, -0.5])


@pytest.mark.parametrize(("resolution_m", "margin_m"), [(0.0, 0.2), (-0.1, 0.2), (math.nan, 0.2), (0.1, -0.01)])
def test_that_a_bad_resolution_or_margin_is_refused(resolution_m: float, margin_m: float) -> None:
    # Fixture
    world = World.empty((0.0, 1.0, 0.0, 1.0, 0.0, 1.0))

    # Test / Assert
    with pytest.raises(ValueError, match="must be a"):
        OccupancyGrid.from_world(world, resolution_m, margin_m)
