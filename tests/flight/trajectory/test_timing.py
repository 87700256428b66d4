"""Tests for flight.trajectory.timing: time allocation, feasibility, auto time scaling, summary."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from flight.errors import InfeasibleTrajectory
from flight.files import load_vehicle
from flight.trajectory.piecewise import KINDS
from flight.trajectory.polynomials import build, quintic, segment_times_from_speed
from flight.trajectory.timing import (
    check_feasibility,
    fit_to_vehicle,
    max_acceleration_m_s2,
    segment_times_for_vehicle,
    segment_times_from_limits,
    trajectory_summary,
)
from flight.vehicle import GRAVITY_M_S2, VehicleLimits, VehicleProfile

ZIGZAG = np.array([[0, 0, 1], [1, 1, 1], [2, 0, 1.5], [3, 1, 1], [4, 0, 2], [5, 1, 1]], float)


def vehicle(max_tilt_deg: float = 35.0, max_speed_m_s: float = 3.0, thrust_margin: float = 0.8,
            max_thrust_n: float | None = None) -> VehicleProfile:
    """The bundled nano profile with chosen limits."""
    nano = load_vehicle("nano")
    limits = VehicleLimits(max_tilt_deg=max_tilt_deg, max_speed_m_s=max_speed_m_s,
                           thrust_margin=thrust_margin)
    return dataclasses.replace(nano, limits=limits,
                               max_thrust_n=max_thrust_n if max_thrust_n else nano.max_thrust_n)


def test_that_the_report_gives_the_closed_form_peaks_of_a_quintic_climb() -> None:
    # Fixture: 2 m straight up in 4 s; peak speed 15/8 d/T, peak acceleration 10/sqrt(3) d/T^2
    nano = vehicle()
    traj = quintic([[0, 0, 1], [0, 0, 3]], [4.0])
    peak_acc = 10 / math.sqrt(3) * 2 / 16

    # Test
    report = check_feasibility(traj, nano, samples_per_segment=2000)

    # Assert
    assert report.feasible
    assert report.peak_speed_m_s == pytest.approx(15 / 8 * 2 / 4, rel=1e-6)
    assert report.peak_acceleration_m_s2 == pytest.approx(peak_acc, rel=1e-5)
    available = nano.max_thrust_n * nano.limits.thrust_margin
    assert report.peak_thrust_ratio == pytest.approx(nano.mass_kg * (GRAVITY_M_S2 + peak_acc)
                                                     / available, rel=1e-5)
    assert report.peak_tilt_deg == pytest.approx(0.0, abs=1e-9)


def test_that_an_infeasible_trajectory_is_refused_with_limit_time_position_and_excess() -> None:
    # Fixture: the zig-zag at 3 m/s average with 0.2 s segments is far too aggressive
    nano = vehicle()
    times = segment_times_from_speed(ZIGZAG, 3.0, min_segment_s=0.2)

    # Test
    with pytest.raises(InfeasibleTrajectory) as refusal:
        fit_to_vehicle("quintic", ZIGZAG, times, nano, time_scaling="off")
    report = check_feasibility(quintic(ZIGZAG, times), nano)

    # Assert
    v = report.violation
    assert v is not None and v.limit == "tilt" and v.value > v.allowed == 35.0
    message = str(refusal.value)
    assert "tilt limit exceeded" in message
    assert f"t = {v.time_s:.3f} s" in message
    assert f"({v.position_m[0]:.3f}, {v.position_m[1]:.3f}, {v.position_m[2]:.3f}) m" in message
    assert f"over by {v.excess:.3f} deg" in message


def test_that_the_first_violation_is_the_earliest_in_time() -> None:
    # Fixture: a gentle start, then a fast leg that breaks only the speed limit
    nano = vehicle(max_tilt_deg=89.0, max_speed_m_s=1.0, thrust_margin=1.0, max_thrust_n=100.0)
    traj = quintic(np.array([[0, 0, 1], [0.1, 0, 1], [6.1, 0, 1]], float), [2.0, 3.0])

    # Test
    report = check_feasibility(traj, nano)

    # Assert: 3.75 m/s peak at the middle of the second segment, found at its first crossing
    assert report.violation is not None and report.violation.limit == "speed"
    assert 2.0 < report.violation.time_s < 3.5
    assert report.violation.value == pytest.approx(1.0, abs=0.02)
    assert report.peak_speed_m_s == pytest.approx(15 / 8 * 6 / 3, rel=1e-4)


@pytest.mark.parametrize("kind", KINDS)
def test_that_auto_time_scaling_stretches_just_enough(kind: str) -> None:
    # Fixture
    nano = vehicle()
    times = segment_times_from_speed(ZIGZAG, 3.0, min_segment_s=0.2)
    assert not check_feasibility(build(kind, ZIGZAG, times), nano).feasible

    # Test
    fitted = fit_to_vehicle(kind, ZIGZAG, times, nano, time_scaling="auto")

    # Assert: feasible, same path and time proportions, and 1% faster would not be
    scale = fitted.duration_s / times.sum()
    assert scale > 1.0
    assert check_feasibility(fitted, nano).feasible
    np.testing.assert_allclose(fitted.segment_times_s, times * scale, rtol=1e-12)
    np.testing.assert_allclose(fitted.evaluate(fitted.knots_s), ZIGZAG, atol=1e-9)
    assert not check_feasibility(build(kind, ZIGZAG, times * scale * 0.99), nano).feasible


def test_that_speed_bound_scaling_has_the_closed_form_factor() -> None:
    # Fixture: only the speed limit binds; peak speed 15/8 d/T = 3.75 m/s at T = 1 s
    nano = vehicle(max_tilt_deg=89.0, max_speed_m_s=1.5, thrust_margin=1.0, max_thrust_n=1000.0)

    # Test
    fitted = fit_to_vehicle("quintic", [[0, 0, 1], [2, 0, 1]], [1.0], nano)

    # Assert
    assert fitted.duration_s == pytest.approx(3.75 / 1.5, rel=1e-6)


def test_that_a_feasible_trajectory_is_returned_unstretched() -> None:
    # Fixture
    nano = vehicle()
    times = segment_times_from_speed(ZIGZAG, 0.3)

    # Test
    fitted = fit_to_vehicle("minsnap", ZIGZAG, times, nano)

    # Assert
    np.testing.assert_allclose(fitted.segment_times_s, times, rtol=1e-14)


def test_that_a_vehicle_that_cannot_hover_within_its_margin_is_refused() -> None:
    # Fixture: 0.2 kg needs 1.96 N; 2.4 N x 0.8 = 1.92 N available
    weak = vehicle(max_thrust_n=2.4, thrust_margin=0.8)

    # Test / Assert
    with pytest.raises(InfeasibleTrajectory, match="cannot hover within its thrust margin"):
        fit_to_vehicle("cubic", ZIGZAG, 1.0, weak)


def test_that_an_unknown_time_scaling_mode_is_refused() -> None:
    # Fixture / Test / Assert
    with pytest.raises(ValueError, match="time_scaling"):
        fit_to_vehicle("cubic", ZIGZAG, 1.0, vehicle(), time_scaling="sometimes")  # type: ignore[arg-type]


def test_that_limit_based_times_follow_the_trapezoid() -> None:
    # Fixture: v = 2 m/s, a = 1 m/s^2: cruising needs d >= 4 m
    points = [[0, 0, 0], [10, 0, 0], [10, 1, 0], [10, 1, 0]]

    # Test
    times = segment_times_from_limits(points, 2.0, 1.0, min_segment_s=0.5)

    # Assert: 10/2 + 2/1 = 7 s; triangular 2 sqrt(1/1) = 2 s; zero length floored
    np.testing.assert_allclose(times, [7.0, 2.0, 0.5])


def test_that_vehicle_acceleration_is_the_tightest_of_tilt_and_thrust() -> None:
    # Fixture
    nano = vehicle()
    available = nano.max_thrust_n * 0.8 / nano.mass_kg

    # Test
    a_max = max_acceleration_m_s2(nano)
    times = segment_times_for_vehicle(ZIGZAG, nano)

    # Assert
    assert a_max == pytest.approx(min(GRAVITY_M_S2 * math.tan(math.radians(35)),
                                      math.sqrt(available**2 - GRAVITY_M_S2**2),
                                      available - GRAVITY_M_S2))
    np.testing.assert_allclose(times, segment_times_from_limits(ZIGZAG, 3.0, a_max))


def test_that_the_summary_has_exactly_the_plan_json_fields() -> None:
    # Fixture
    nano = vehicle()
    traj = build("minsnap", ZIGZAG, segment_times_from_speed(ZIGZAG, 0.5))

    # Test
    summary = trajectory_summary(traj, nano, samples=11)
    without = trajectory_summary(traj, nano, samples=None)

    # Assert
    peaks = {"peak_speed_m_s", "peak_acceleration_m_s2", "peak_thrust_ratio", "peak_tilt_deg"}
    assert set(without) == {"knots_s", "trajectory_duration_s"} | peaks
    assert set(summary) == set(without) | {"samples"}
    samples = summary["samples"]
    assert set(samples) == {"t", "position", "velocity", "acceleration", "jerk", "snap"}
    assert samples["t"][0] == 0.0 and samples["t"][-1] == traj.duration_s and len(samples["t"]) == 11
    assert all(np.shape(samples[k]) == (11, 3) for k in samples if k != "t")
    np.testing.assert_allclose(samples["position"][-1], ZIGZAG[-1], atol=1e-9)
    assert summary["knots_s"] == traj.knots_s.tolist()
    json.dumps(summary)  # plain floats and lists only
    report = check_feasibility(traj, nano)
    assert summary["peak_tilt_deg"] == report.peak_tilt_deg
