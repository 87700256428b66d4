"""Tests for flight.trajectory.polynomials: boundary conditions, continuity, sampling, optimality."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flight.trajectory.piecewise import KINDS, Setpoint, Trajectory
from flight.trajectory.polynomials import build, cubic, minsnap, quintic, segment_times_from_speed

ZIGZAG = np.array([[0, 0, 1], [1, 1, 1], [2, 0, 1.5], [3, 1, 1], [4, 0, 2], [5, 1, 1]], float)


def knot_limits(traj: Trajectory, derivative: int) -> tuple[np.ndarray, np.ndarray]:
    """``(N - 2, 3)`` left and right limits of a derivative at the interior knots.

    Left: segment k-1's polynomial at its end; right: segment k's at its start.
    Computed from the stored coefficients with numpy's polynomial module, not
    through :meth:`Trajectory.evaluate`.
    """
    P = np.polynomial.polynomial
    c = traj.coefficients[:, :3, :]
    durations = np.diff(traj.knots_s)
    left = np.array([[P.polyval(durations[k], P.polyder(c[k, a], derivative)) for a in range(3)]
                     for k in range(len(durations) - 1)])
    right = np.array([[P.polyval(0.0, P.polyder(c[k, a], derivative)) for a in range(3)]
                      for k in range(1, len(durations))])
    return left, right


def jump(traj: Trajectory, derivative: int) -> float:
    """Largest jump of a derivative across the interior knots, relative to its scale."""
    left, right = knot_limits(traj, derivative)
    grid = traj.evaluate(np.linspace(0, traj.duration_s, 2001), derivative)
    scale = max(1.0, float(np.abs(grid).max()))
    return float(np.abs(left - right).max()) / scale


def snap_integral(traj: Trajectory, per_segment: int = 400) -> float:
    """Integral of |snap|^2 inside the segments (Gauss-Legendre, exact for these degrees)."""
    nodes, weights = np.polynomial.legendre.leggauss(8)
    total = 0.0
    for a, b in zip(traj.knots_s[:-1], traj.knots_s[1:], strict=True):
        t = 0.5 * (a + b) + 0.5 * (b - a) * nodes
        snap = traj.evaluate(t, 4)
        total += 0.5 * (b - a) * float(weights @ np.sum(snap**2, axis=1))
    return total


def test_that_quintic_matches_the_seeds_matrix_equation() -> None:
    # Fixture: eq. (9) solved with a dense solver for one segment
    x_i, x_f, T = 0.3, 2.1, 1.7
    a = np.array([[1, 0, 0, 0, 0, 0], [1, T, T**2, T**3, T**4, T**5], [0, 1, 0, 0, 0, 0],
                  [0, 1, 2 * T, 3 * T**2, 4 * T**3, 5 * T**4], [0, 0, 2, 0, 0, 0],
                  [0, 0, 2, 6 * T, 12 * T**2, 20 * T**3]], float)
    expected = np.linalg.solve(a, [x_i, x_f, 0, 0, 0, 0])

    # Test
    traj = quintic([[x_i, 0, 0], [x_f, 0, 0]], [T])

    # Assert
    np.testing.assert_allclose(traj.coefficients[0, 0, :6], expected, rtol=1e-12, atol=1e-12)


def test_that_quintic_stops_at_every_waypoint() -> None:
    # Fixture
    traj = quintic(ZIGZAG, segment_times_from_speed(ZIGZAG, 1.0))

    # Test
    position = traj.evaluate(traj.knots_s, 0)
    velocity = traj.evaluate(traj.knots_s, 1)
    acceleration_after = traj.evaluate(traj.knots_s[:-1] + 1e-9, 2)

    # Assert
    np.testing.assert_allclose(position, ZIGZAG, atol=1e-12)
    np.testing.assert_allclose(velocity, 0.0, atol=1e-12)
    np.testing.assert_allclose(acceleration_after, 0.0, atol=1e-6)
    assert jump(traj, 1) < 1e-5 and jump(traj, 2) < 1e-5


def test_that_sample_agrees_with_evaluate() -> None:
    # Fixture
    rng = np.random.default_rng(4)
    times = segment_times_from_speed(ZIGZAG, 0.8)
    for kind in KINDS:
        traj = build(kind, ZIGZAG, times, yaw_rad=0.7)
        ts = rng.uniform(0, traj.duration_s, 50)

        # Test
        samples = [traj.sample(float(t)) for t in ts]

        # Assert
        np.testing.assert_allclose([s.position_m for s in samples], traj.evaluate(ts, 0), atol=1e-12)
        np.testing.assert_allclose([s.velocity_m_s for s in samples], traj.evaluate(ts, 1), atol=1e-10)
        np.testing.assert_allclose([s.acceleration_m_s2 for s in samples], traj.evaluate(ts, 2),
                                   atol=1e-9)
        assert all(s.yaw_rad == 0.7 and s.yaw_rate_rad_s == 0.0 for s in samples)


def test_that_sample_clamps_outside_the_trajectory() -> None:
    # Fixture
    traj = cubic(ZIGZAG, 1.0)

    # Test
    before, after = traj.sample(-1.0), traj.sample(traj.duration_s + 5.0)

    # Assert
    assert before == Setpoint(tuple(ZIGZAG[0]), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0)
    assert after.position_m == pytest.approx(tuple(ZIGZAG[-1]), abs=1e-12)
    assert after.velocity_m_s == (0.0, 0.0, 0.0) and after.acceleration_m_s2 == (0.0, 0.0, 0.0)
    assert isinstance(after.position_m[0], float)


def test_that_the_trajectory_is_immutable() -> None:
    # Fixture
    traj = quintic(ZIGZAG, 1.0)

    # Test / Assert
    with pytest.raises(ValueError):
        traj.knots_s[0] = 1.0
    with pytest.raises(ValueError):
        traj.coefficients[0, 0, 0] = 1.0
    with pytest.raises(AttributeError):
        traj.kind = "cubic"  # type: ignore[misc]


@pytest.mark.parametrize("kind", KINDS)
def test_that_a_zero_length_segment_is_dropped_without_nan(kind: str) -> None:
    # Fixture: the second waypoint repeats the first
    points = np.array([[0, 0, 1], [0, 0, 1], [1, 0, 1], [1, 1, 1], [1, 1, 1]], float)
    times = segment_times_from_speed(points, 1.0)

    # Test
    traj = build(kind, points, times)

    # Assert
    np.testing.assert_array_equal(traj.waypoints_m, [[0, 0, 1], [1, 0, 1], [1, 1, 1]])
    np.testing.assert_allclose(traj.knots_s, [0.0, 1.0, 2.0])
    assert np.all(np.isfinite(traj.coefficients))


@pytest.mark.parametrize(("points", "times", "match"), [
    ([[0, 0, 0]], [], "at least 2 waypoints"),
    ([[0, 0, 0], [1, np.inf, 0]], [1.0], "not finite"),
    ([[0, 0, 0], [1, 0, 0]], [0.0], "finite and > 0"),
    ([[0, 0, 0], [1, 0, 0]], [-1.0], "finite and > 0"),
    ([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [1.0], "need 2 segment times"),
])
@pytest.mark.parametrize("kind", KINDS)
def test_that_bad_inputs_are_refused(kind: str, points: list[list[float]], times: list[float],
                                     match: str) -> None:
    # Fixture / Test / Assert
    with pytest.raises(ValueError, match=match):
        build(kind, np.array(points, float).reshape(-1, 3), times)


def test_that_segment_times_from_speed_divide_distance_by_speed_with_a_floor() -> None:
    # Fixture
    points = np.array([[0, 0, 0], [3, 4, 0], [3, 4, 0.1], [3, 4, 0.1]], float)

    # Test
    times = segment_times_from_speed(points, 2.0, min_segment_s=0.5)

    # Assert
    np.testing.assert_allclose(times, [2.5, 0.5, 0.5])


def test_that_cubic_is_c2_with_zero_velocity_at_the_ends() -> None:
    # Fixture
    traj = cubic(ZIGZAG, segment_times_from_speed(ZIGZAG, 1.0))

    # Test
    end_velocity = traj.evaluate([0.0, traj.duration_s], 1)
    jumps = [jump(traj, d) for d in range(4)]

    # Assert: C2, and the jerk does jump (it is a cubic, not a smoother spline)
    np.testing.assert_allclose(traj.evaluate(traj.knots_s, 0), ZIGZAG, atol=1e-12)
    np.testing.assert_allclose(end_velocity, 0.0, atol=1e-12)
    assert max(jumps[:3]) < 1e-12
    assert jumps[3] > 1e-3
    assert np.all(traj.coefficients[:, :3, 4:] == 0.0)


def test_that_minsnap_is_rest_to_rest_and_c6_inside() -> None:
    # Fixture
    traj = minsnap(ZIGZAG, segment_times_from_speed(ZIGZAG, 1.0))

    # Test
    ends = np.array([traj.evaluate([0.0, traj.duration_s], d) for d in (1, 2, 3)])
    jumps = [jump(traj, d) for d in range(8)]

    # Assert
    np.testing.assert_allclose(traj.evaluate(traj.knots_s, 0), ZIGZAG, atol=1e-12)
    np.testing.assert_allclose(ends, 0.0, atol=1e-9)
    assert max(jumps[:7]) < 1e-9
    assert jumps[7] > 1e-3  # 7th derivative jumps: it is a degree-7 spline


@settings(max_examples=40, deadline=None)
@given(st.integers(2, 12), st.sampled_from(KINDS), st.integers(0, 2**32 - 1))
def test_that_random_trajectories_pass_through_their_waypoints_continuously(
        points: int, kind: str, seed: int) -> None:
    # Fixture: random waypoints and segment times from an injected generator
    rng = np.random.default_rng(seed)
    waypoints = rng.uniform(-10, 10, (points, 3))
    times = rng.uniform(0.2, 5.0, points - 1)
    smooth = {"quintic": 2, "cubic": 2, "minsnap": 6}[kind]

    # Test
    traj = build(kind, waypoints, times)

    # Assert
    np.testing.assert_allclose(traj.evaluate(traj.knots_s, 0), waypoints, atol=1e-9)
    if points > 2:
        assert max(jump(traj, d) for d in range(smooth + 1)) < 1e-8


def hermite7(points: np.ndarray, times: np.ndarray, derivatives: np.ndarray) -> np.ndarray:
    """``(S, 3, 8)`` degree-7 segments from position, velocity, acceleration and jerk at knots.

    ``derivatives`` is ``(N, 3, 3)``: knot, derivative order 1..3, axis.  Each
    segment solves its own 8x8 system in local seconds, independently of the module.
    """
    coef = np.zeros((len(times), 3, 8))
    for k, T in enumerate(times):
        rows = []
        for tau in (0.0, T):
            for d in range(4):
                rows.append([np.prod(range(j - d + 1, j + 1)) * tau ** (j - d) if j >= d else 0.0
                             for j in range(8)])
        for axis in range(3):
            data = [points[k, axis], *derivatives[k, :, axis], points[k + 1, axis],
                    *derivatives[k + 1, :, axis]]
            coef[k, axis] = np.linalg.solve(np.array(rows), data)
    return coef


def coefficient_snap_integral(coef: np.ndarray, times: np.ndarray) -> float:
    """Integral of |snap|^2 for ``(S, 3, 8)`` local-time coefficients (Gauss-Legendre, exact)."""
    nodes, weights = np.polynomial.legendre.leggauss(8)
    total = 0.0
    for k, T in enumerate(times):
        tau = 0.5 * T * (nodes + 1.0)
        snap = [np.polynomial.polynomial.polyval(tau, np.polynomial.polynomial.polyder(c, 4))
                for c in coef[k]]
        total += 0.5 * T * float(weights @ np.sum(np.square(snap), axis=0))
    return total


def test_that_minsnap_has_less_snap_than_the_rest_to_rest_versions_of_cubic_and_quintic() -> None:
    # Fixture: the zig-zag, and two competitors in min-snap's admissible class (degree 7, C3,
    # rest-to-rest): the quintic's idea (stop at every waypoint: zero velocity, acceleration
    # and jerk) and the cubic's (its velocity and acceleration at the knots, mean jerk).
    times = segment_times_from_speed(ZIGZAG, 1.0)
    spline = cubic(ZIGZAG, times)
    knots = spline.knots_s
    stop_everywhere = np.zeros((len(ZIGZAG), 3, 3))
    from_cubic = np.zeros((len(ZIGZAG), 3, 3))
    for d in (1, 2):
        from_cubic[1:-1, d - 1] = spline.evaluate(knots[1:-1], d)
    left, right = knot_limits(spline, 3)
    from_cubic[1:-1, 2] = 0.5 * (left + right)

    # Test
    optimum = snap_integral(minsnap(ZIGZAG, times))
    competitors = [coefficient_snap_integral(hermite7(ZIGZAG, times, d), times)
                   for d in (stop_everywhere, from_cubic)]

    # Assert
    assert optimum < min(competitors)
    assert optimum < snap_integral(quintic(ZIGZAG, times))  # holds here, not in general: see below


def test_that_the_plain_cubic_and_quintic_are_outside_minsnaps_class() -> None:
    # Fixture: a single segment.  Inside the segments the cubic has no snap at all, and the
    # quintic's 43200 d^2/T^7 is below min-snap's 100800 d^2/T^7, because both leave jerk
    # free: it jumps at the knots and ends, so their snap, counted across the whole flight,
    # holds Dirac impulses.  Min-snap is optimal only among C3 rest-to-rest trajectories.
    points, times = np.array([[0, 0, 0], [1, 0, 0]], float), np.array([1.0])

    # Test
    costs = {kind: snap_integral(build(kind, points, times)) for kind in KINDS}
    end_jerk = {kind: build(kind, points, times).evaluate([1e-12], 3)[0, 0] for kind in KINDS}

    # Assert
    assert costs["cubic"] == 0.0
    assert costs["quintic"] == pytest.approx(43200.0) and costs["minsnap"] == pytest.approx(100800.0)
    assert end_jerk["quintic"] == pytest.approx(60.0) and end_jerk["cubic"] != 0.0
    assert end_jerk["minsnap"] == pytest.approx(0.0, abs=1e-6)


@settings(max_examples=30, deadline=None)
@given(st.integers(3, 8), st.integers(0, 2**32 - 1), st.floats(1e-3, 1.0))
def test_that_perturbing_minsnaps_knot_derivatives_never_lowers_its_snap(
        points: int, seed: int, size: float) -> None:
    # Fixture: min-snap's own velocity/acceleration/jerk at the interior knots, perturbed
    rng = np.random.default_rng(seed)
    waypoints = rng.uniform(-5, 5, (points, 3))
    times = rng.uniform(0.5, 3.0, points - 1)
    traj = minsnap(waypoints, times)
    derivatives = np.zeros((points, 3, 3))
    for d in (1, 2, 3):
        derivatives[1:-1, d - 1] = traj.evaluate(traj.knots_s[1:-1], d)
    scale = np.abs(derivatives).max(axis=(0, 2), keepdims=True) + 1e-3
    perturbed = derivatives.copy()
    perturbed[1:-1] += size * scale[0] * rng.standard_normal((points - 2, 3, 3))

    # Test
    optimum = coefficient_snap_integral(hermite7(waypoints, times, derivatives), times)
    other = coefficient_snap_integral(hermite7(waypoints, times, perturbed), times)

    # Assert: the optimum is reproduced from its knot data, and it is the minimum
    assert optimum == pytest.approx(snap_integral(traj), rel=1e-7)
    assert other >= optimum * (1 - 1e-9)


def test_that_sample_refuses_nan_time() -> None:
    # Fixture
    traj = minsnap(ZIGZAG, 1.0)

    # Test / Assert
    with pytest.raises(ValueError, match="NaN"):
        traj.sample(float("nan"))


@pytest.mark.parametrize("kind", KINDS)
def test_that_time_scaling_equals_rebuilding_with_scaled_times(kind: str) -> None:
    # Fixture
    times = segment_times_from_speed(ZIGZAG, 1.0)
    scaled = build(kind, ZIGZAG, times * 1.7)

    # Test
    stretched = build(kind, ZIGZAG, times).time_scaled(1.7)

    # Assert: same knots, same polynomials (velocity / 1.7, acceleration / 1.7^2)
    np.testing.assert_allclose(stretched.knots_s, scaled.knots_s, rtol=1e-14)
    t = np.linspace(0, scaled.duration_s, 301)
    for d in range(5):
        np.testing.assert_allclose(stretched.evaluate(t, d), scaled.evaluate(t, d), rtol=1e-8,
                                   atol=1e-9)
