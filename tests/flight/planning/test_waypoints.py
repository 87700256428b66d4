"""Tests for flight.planning.waypoints: the seed's filter, exactly, and the chord filter."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flight.planning.waypoints import (
    chord_filter_indices,
    filter_waypoints,
    remove_duplicates,
    seed_filter,
    seed_filter_indices,
)


def helix(points: int, radius_m: float = 1.0, turns: float = 2.0, climb_m: float = 1.0) -> np.ndarray:
    """``(points, 3)`` helix around the z axis, starting at (radius, 0, 1)."""
    theta = np.linspace(0.0, 2.0 * np.pi * turns, points)
    return np.column_stack((radius_m * np.cos(theta), radius_m * np.sin(theta),
                            1.0 + climb_m * theta / theta[-1]))


def seed_reference(path: np.ndarray, epsilon: float) -> list[int]:
    """The seed's pseudo-code transcribed loop for loop (1-based indices made 0-based)."""
    way = [0]
    for i in range(1, len(path) - 1):
        x, y, z = path[i]
        if any(abs(v) > epsilon for v in (2 * x - path[i - 1][0] - path[i + 1][0],
                                          2 * y - path[i - 1][1] - path[i + 1][1],
                                          2 * z - path[i - 1][2] - path[i + 1][2])):
            way.append(i)
    way.append(len(path) - 1)
    return way


def test_that_the_seed_filter_collapses_a_dense_helix_to_two_points() -> None:
    # Fixture: seed experiment 5, a radius-1 m helix sampled densely
    path = helix(1000)

    # Test
    kept = seed_filter(path, epsilon=0.01)

    # Assert
    assert kept.shape == (2, 3)
    np.testing.assert_array_equal(kept, path[[0, -1]])


def test_that_the_seed_filter_keeps_the_helix_at_the_seeds_smaller_epsilon_when_sparse() -> None:
    # Fixture: 200 points, second differences about 4e-3 m
    path = helix(200)

    # Test
    kept = seed_filter_indices(path, epsilon=0.001)

    # Assert
    assert kept.size == 200


@pytest.mark.parametrize("points", [1000, 5000, 50000])
def test_that_the_default_filter_keeps_a_helix_at_any_density(points: int) -> None:
    # Fixture
    path = helix(points)
    dense = helix(200000)

    # Test
    kept = filter_waypoints(path)

    # Assert: a few dozen waypoints, and the polyline through them stays on the helix
    assert 30 <= kept.shape[0] <= 80
    radius = np.hypot(kept[:, 0], kept[:, 1])
    np.testing.assert_allclose(radius, 1.0, atol=1e-9)
    chords = np.linspace(kept[:-1], kept[1:], 20, axis=1).reshape(-1, 3)
    nearest = np.min(np.linalg.norm(chords[:, None, :2] - dense[None, ::50, :2], axis=2), axis=1)
    assert nearest.max() < 0.03


def test_that_the_default_filter_reduces_straight_runs_to_their_corners() -> None:
    # Fixture: an L-shaped path with 100 collinear points per leg
    leg1 = np.column_stack((np.linspace(0, 2, 100), np.zeros(100), np.ones(100)))
    leg2 = np.column_stack((np.full(100, 2.0), np.linspace(0, 3, 100), np.ones(100)))
    path = np.vstack((leg1, leg2[1:]))

    # Test
    kept = filter_waypoints(path)

    # Assert
    np.testing.assert_allclose(kept, [[0, 0, 1], [2, 0, 1], [2, 3, 1]])


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_that_the_seed_filter_keeps_a_corner_in_any_single_axis(axis: int) -> None:
    # Fixture: a straight run with one kink of 2 cm along one axis only
    path = np.zeros((9, 3))
    path[:, (axis + 1) % 3] = np.linspace(0, 1, 9)
    path[4, axis] = 0.02

    # Test
    kept = seed_filter_indices(path, epsilon=0.01)

    # Assert: the kink and its two neighbours (second differences 0.04, 0.02, 0.02)
    assert kept.tolist() == [0, 3, 4, 5, 8]


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(*[st.floats(-5, 5, allow_nan=False)] * 3), min_size=3, max_size=40),
       st.sampled_from([0.0, 0.001, 0.01, 0.5]))
def test_that_the_seed_filter_matches_the_pseudo_code(points: list[tuple[float, float, float]],
                                                      epsilon: float) -> None:
    # Fixture
    path = np.array(points)

    # Test
    kept = seed_filter_indices(path, epsilon)

    # Assert
    assert kept.tolist() == seed_reference(path, epsilon)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(*[st.floats(-5, 5, allow_nan=False)] * 3), min_size=2, max_size=60))
def test_that_every_point_the_chord_filter_drops_is_within_tolerance(
        points: list[tuple[float, float, float]]) -> None:
    # Fixture
    path = np.array(points)
    tolerance = 0.05

    # Test
    kept = chord_filter_indices(path, tolerance)

    # Assert
    assert kept[0] == 0 and kept[-1] == len(path) - 1
    for a, b in itertools.pairwise(kept):
        p, q = path[a], path[b]
        for r in path[a + 1:b]:
            d = q - p
            s = 0.0 if not d @ d else np.clip((r - p) @ d / (d @ d), 0, 1)
            assert np.linalg.norm(r - p - s * d) <= tolerance + 1e-12


def test_that_consecutive_duplicates_are_removed() -> None:
    # Fixture
    path = np.array([[0, 0, 0], [0, 0, 0], [1, 0, 0], [1, 0, 0], [1, 0, 0], [2, 0, 0]], float)

    # Test
    out = remove_duplicates(path)

    # Assert
    np.testing.assert_array_equal(out, [[0, 0, 0], [1, 0, 0], [2, 0, 0]])


@pytest.mark.parametrize(("path", "match"), [
    (np.zeros((1, 3)), "at least 2"),
    (np.zeros((4, 2)), "shape"),
    (np.array([[0, 0, 0], [np.nan, 0, 0]]), "not finite"),
])
def test_that_bad_paths_are_refused(path: np.ndarray, match: str) -> None:
    # Fixture / Test / Assert
    with pytest.raises(ValueError, match=match):
        filter_waypoints(path)
    with pytest.raises(ValueError, match=match):
        seed_filter(path)


def test_that_an_unknown_filter_method_is_refused() -> None:
    # Fixture / Test / Assert
    with pytest.raises(ValueError, match="unknown waypoint filter"):
        filter_waypoints(helix(10), method="magic")
