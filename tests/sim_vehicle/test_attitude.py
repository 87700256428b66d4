"""The onboard attitude controller: tuning, step responses, saturation priority."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flight.files import load_vehicle
from flight.frames import euler_from_quaternion, quaternion_from_euler, rotate_vector
from flight.vehicle import GRAVITY_M_S2, VehicleProfile
from sim_vehicle.attitude import AttitudeGains, axis_gains, rate_setpoint
from sim_vehicle.dynamics import Quadrotor
from sim_vehicle.vehicle_state import AttitudeSetpoint, RigidBodyState

G = GRAVITY_M_S2


@pytest.fixture(params=["nano", "px4_quad"])
def profile(request: pytest.FixtureRequest) -> VehicleProfile:
    return load_vehicle(request.param)


def hovering(profile: VehicleProfile) -> RigidBodyState:
    return RigidBodyState(
        position_m=(0.0, 0.0, 5.0),
        velocity_m_s=(0.0, 0.0, 0.0),
        attitude=(1.0, 0.0, 0.0, 0.0),
        angular_velocity_rad_s=(0.0, 0.0, 0.0),
        rotor_thrust_n=(profile.mass_kg * G / 4,) * 4,
        on_ground=False,
    )


def step_response(
    profile: VehicleProfile, euler_rad: tuple[float, float, float], axis: int, duration_s: float
) -> list[float]:
    """Angle of ``axis`` (0 roll, 1 pitch, 2 yaw) every millisecond after a setpoint step."""
    quad = Quadrotor(profile)
    tilt = math.acos(math.cos(euler_rad[0]) * math.cos(euler_rad[1]))
    setpoint = AttitudeSetpoint(
        quaternion_from_euler(*euler_rad),
        profile.normalized_thrust(profile.mass_kg * G / math.cos(tilt)),
    )
    state = hovering(profile)
    angles = []
    for _ in range(round(duration_s * 1000)):
        state = quad.advance(state, setpoint, 0.001)
        angles.append(euler_from_quaternion(state.attitude)[axis])
    return angles


def first_time_at(angles: list[float], level: float) -> float:
    return next(i + 1 for i, a in enumerate(angles) if a >= level) * 0.001


@pytest.mark.parametrize("axis", [0, 1])
def test_that_a_10_degree_tilt_step_settles_in_a_few_time_constants_without_overshoot(
    profile: VehicleProfile, axis: int
) -> None:
    # Fixture
    target = math.radians(10.0)
    euler = (target, 0.0, 0.0) if axis == 0 else (0.0, target, 0.0)
    t_c = profile.attitude_time_constant_s

    # Test
    angles = step_response(profile, euler, axis, 6 * t_c)

    # Assert
    assert first_time_at(angles, (1 - math.exp(-1)) * target) == pytest.approx(t_c, rel=0.15)
    assert first_time_at(angles, 0.95 * target) < 3 * t_c
    assert max(angles) < 1.02 * target
    assert angles[-1] == pytest.approx(target, rel=0.01)


def test_that_a_yaw_step_turns_the_vehicle_and_keeps_it_level(profile: VehicleProfile) -> None:
    # Fixture
    target = math.radians(10.0)

    # Test
    quad = Quadrotor(profile)
    setpoint = AttitudeSetpoint(quaternion_from_euler(0.0, 0.0, target), profile.hover_thrust)
    state = hovering(profile)
    worst_tilt = 0.0
    for _ in range(300):
        state = quad.advance(state, setpoint, 0.005)
        roll, pitch, _ = euler_from_quaternion(state.attitude)
        worst_tilt = max(worst_tilt, abs(roll), abs(pitch))

    # Assert
    assert euler_from_quaternion(state.attitude)[2] == pytest.approx(target, abs=1e-3)
    assert worst_tilt < 1e-6


def tilt_errors(
    profile: VehicleProfile, euler_rad: tuple[float, float, float], duration_s: float
) -> list[float]:
    """Angle between the body z axis and the setpoint's, every millisecond after a step."""
    quad = Quadrotor(profile)
    target = quaternion_from_euler(*euler_rad)
    target_z = rotate_vector(target, (0.0, 0.0, 1.0))
    setpoint = AttitudeSetpoint(target, profile.hover_thrust)
    state = hovering(profile)
    errors = []
    for _ in range(round(duration_s * 1000)):
        state = quad.advance(state, setpoint, 0.001)
        z = rotate_vector(state.attitude, (0.0, 0.0, 1.0))
        errors.append(math.acos(min(1.0, sum(a * b for a, b in zip(z, target_z, strict=True)))))
    return errors


def test_that_a_large_yaw_demand_does_not_slow_the_tilt_response(profile: VehicleProfile) -> None:
    # Fixture: a 20 degree roll step alone, and together with a 120 degree yaw step.
    roll = math.radians(20.0)
    t_c = profile.attitude_time_constant_s

    # Test
    alone = tilt_errors(profile, (roll, 0.0, 0.0), 4 * t_c)
    with_yaw = tilt_errors(profile, (roll, 0.0, math.radians(120.0)), 4 * t_c)

    # Assert: the thrust axis gets there nearly as fast (tilt priority, roll/pitch before
    # yaw in the mixer), within a few time constants.  Without tilt priority
    # (yaw_weight 1) the px4_quad misses 10 % in 4 time constants, the nano takes 2.5x.
    def settle(errors: list[float]) -> float:
        return next(i + 1 for i, e in enumerate(errors) if e <= 0.1 * roll) * 0.001

    assert settle(with_yaw) < 1.5 * settle(alone)
    assert settle(with_yaw) < 3 * t_c


@pytest.mark.parametrize(("time_constant_s", "motor_s"), [(0.06, 0.02), (0.1, 0.04), (0.1, 0.005)])
def test_that_the_tuning_places_the_closed_loop_poles_as_designed(
    time_constant_s: float, motor_s: float
) -> None:
    # Fixture
    k_a, k_r, k_d = axis_gains(time_constant_s, motor_s)

    # Test: the loop's characteristic polynomial tau s^3 + (1 + Kd) s^2 + Kr s + Kr Ka.
    poles = np.roots([motor_s, 1.0 + k_d, k_r, k_r * k_a])

    # Assert: all real and stable; the slowest at -a, a = 3.27 / T.
    assert k_d >= 0.0
    assert np.all(np.abs(poles.imag) < 1e-3 * np.abs(poles.real))
    assert np.all(poles.real < 0)
    assert -max(poles.real) == pytest.approx(3.2745 / time_constant_s, rel=1e-3)


def test_that_gains_from_a_profile_tune_yaw_slower_than_roll_and_pitch(
    profile: VehicleProfile,
) -> None:
    # Test
    gains = AttitudeGains.for_profile(profile)

    # Assert
    assert gains.attitude_p_1_s[0] == gains.attitude_p_1_s[1] > gains.attitude_p_1_s[2] > 0
    assert gains.rate_p_1_s[0] == gains.rate_p_1_s[1] > gains.rate_p_1_s[2] > 0


def test_that_bad_time_constants_are_rejected() -> None:
    # Test / Assert
    with pytest.raises(ValueError, match="time constants"):
        axis_gains(0.0, 0.02)


def test_that_the_rate_setpoint_is_zero_on_target_and_the_same_for_q_and_minus_q() -> None:
    # Fixture
    gains = AttitudeGains(
        (5.0, 5.0, 2.0), (100.0, 100.0, 20.0), (1.0, 1.0, 0.0), yaw_weight=1.0
    ).as_array()
    q = quaternion_from_euler(0.3, -0.2, 1.0)
    s = quaternion_from_euler(0.35, -0.2, 1.0)

    # Test
    on_target = rate_setpoint(*q, *q, 0.0, 0.0, 0.0, 0.0, gains)
    toward = rate_setpoint(*q, *s, 0.0, 0.0, 0.0, 0.0, gains)
    toward_flipped = rate_setpoint(*q, -s[0], -s[1], -s[2], -s[3], 0.0, 0.0, 0.0, 0.0, gains)

    # Assert: a small roll error of 0.05 rad asks for about 5 * 0.05 rad/s about body x.
    assert on_target == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    assert toward == pytest.approx(toward_flipped, abs=1e-12)
    assert toward == pytest.approx((5.0 * 2 * math.sin(0.025), 0.0, 0.0), abs=1e-9)


def test_that_the_yaw_rate_and_body_rate_feed_forwards_and_the_rate_limit_apply() -> None:
    # Fixture
    gains = AttitudeGains(
        (5.0, 5.0, 2.0), (100.0, 100.0, 20.0), (1.0, 1.0, 0.0), (3.0, 3.0, 1.0)
    ).as_array()
    level = (1.0, 0.0, 0.0, 0.0)
    rolled = quaternion_from_euler(0.1, 0.0, 0.0)

    # Test
    feed_forward = rate_setpoint(*level, *level, 0.5, 0.0, 0.0, 0.0, gains)
    body = rate_setpoint(*level, *level, 0.0, 0.2, -0.3, 0.4, gains)
    body_and_error = rate_setpoint(*level, *rolled, 0.0, 0.2, 0.0, 0.0, gains)
    limited = rate_setpoint(*level, *quaternion_from_euler(math.pi / 2, 0.0, 0.0), 0.0, 0.0, 0.0, 0.0, gains)
    limited_with_feed_forward = rate_setpoint(*level, *rolled, 0.0, 2.8, 0.0, 0.0, gains)

    # Assert: the body-rate feed-forward adds to the correction, before the rate limit
    assert feed_forward == pytest.approx((0.0, 0.0, 0.5), abs=1e-12)
    assert body == pytest.approx((0.2, -0.3, 0.4), abs=1e-12)
    assert body_and_error == pytest.approx((0.2 + 5.0 * 2 * math.sin(0.05), 0.0, 0.0), abs=1e-9)
    assert limited == pytest.approx((3.0, 0.0, 0.0), abs=1e-12)
    assert limited_with_feed_forward == pytest.approx((3.0, 0.0, 0.0), abs=1e-12)
