"""Rigid-body dynamics against closed forms, invariants and the ground."""

from __future__ import annotations

import dataclasses
import importlib.util
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flight.files import load_vehicle
from flight.frames import euler_from_quaternion, quaternion_from_euler, rotate_vector
from flight.vehicle import GRAVITY_M_S2, VehicleProfile
from sim_vehicle.dynamics import Quadrotor
from sim_vehicle.motors import body_torque, mix
from sim_vehicle.vehicle_state import AttitudeSetpoint, RigidBodyState

G = GRAVITY_M_S2


@pytest.fixture(params=["nano", "px4_quad"])
def profile(request: pytest.FixtureRequest) -> VehicleProfile:
    return load_vehicle(request.param)


@pytest.fixture
def nano() -> VehicleProfile:
    return load_vehicle("nano")


def without_drag(profile: VehicleProfile) -> VehicleProfile:
    return dataclasses.replace(profile, drag_coefficient_n_s_m=(0.0, 0.0, 0.0))


def airborne(
    position_m: tuple[float, float, float] = (0.0, 0.0, 5.0),
    attitude: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0),
    rotor_thrust_n: float = 0.0,
    angular_velocity_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> RigidBodyState:
    return RigidBodyState(
        position_m=position_m,
        velocity_m_s=(0.0, 0.0, 0.0),
        attitude=attitude,
        angular_velocity_rad_s=angular_velocity_rad_s,
        rotor_thrust_n=(rotor_thrust_n,) * 4,
        on_ground=False,
    )


# --- closed forms -------------------------------------------------------------------------


def test_that_free_fall_with_motors_off_follows_minus_g_t_squared_over_two(
    profile: VehicleProfile,
) -> None:
    # Fixture
    quad = Quadrotor(without_drag(profile))
    state = quad.initial_state((0.0, 0.0, 20.0))

    # Test
    trajectory = []
    for _ in range(100):
        state = quad.advance(state, None, 0.01)
        trajectory.append(state)

    # Assert
    for k, s in enumerate(trajectory, start=1):
        t = 0.01 * k
        assert s.position_m[2] == pytest.approx(20.0 - 0.5 * G * t * t, abs=1e-9)
        assert s.velocity_m_s[2] == pytest.approx(-G * t, abs=1e-9)
        assert s.position_m[:2] == (0.0, 0.0)
        assert not s.on_ground


def test_that_free_fall_with_drag_follows_the_exponential_closed_form(nano: VehicleProfile) -> None:
    # Fixture
    quad = Quadrotor(nano)
    rate = nano.drag_coefficient_n_s_m[2] / nano.mass_kg
    terminal = G / rate

    # Test
    state = quad.advance(quad.initial_state((0.0, 0.0, 20.0)), None, 1.5)

    # Assert
    t = 1.5
    assert state.velocity_m_s[2] == pytest.approx(-terminal * (1 - math.exp(-rate * t)), abs=1e-9)
    expected_drop = terminal * (t - (1 - math.exp(-rate * t)) / rate)
    assert state.position_m[2] == pytest.approx(20.0 - expected_drop, abs=1e-9)


def test_that_hover_thrust_holds_the_vehicle_still(profile: VehicleProfile) -> None:
    # Fixture
    quad = Quadrotor(profile)
    hover_n = profile.mass_kg * G
    state = airborne((1.0, -2.0, 1.9), rotor_thrust_n=hover_n / 4)
    setpoint = AttitudeSetpoint((1.0, 0.0, 0.0, 0.0), profile.normalized_thrust(hover_n))

    # Test
    for _ in range(400):
        state = quad.advance(state, setpoint, 0.005)

    # Assert
    assert state.position_m == pytest.approx((1.0, -2.0, 1.9), abs=1e-9)
    assert state.velocity_m_s == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
    assert state.total_thrust_n == pytest.approx(hover_n, rel=1e-9)


@pytest.mark.parametrize(
    ("roll_deg", "pitch_deg", "yaw_deg"), [(20, 0, 0), (0, -15, 0), (10, 10, 60)]
)
def test_that_a_constant_tilt_accelerates_horizontally_at_g_tan_tilt(
    profile: VehicleProfile, roll_deg: float, pitch_deg: float, yaw_deg: float
) -> None:
    # Fixture
    profile = without_drag(profile)
    quad = Quadrotor(profile)
    attitude = quaternion_from_euler(*(math.radians(a) for a in (roll_deg, pitch_deg, yaw_deg)))
    body_z = rotate_vector(attitude, (0.0, 0.0, 1.0))
    tilt = math.acos(body_z[2])
    thrust_n = profile.mass_kg * G / math.cos(tilt)
    state = airborne(attitude=attitude, rotor_thrust_n=thrust_n / 4)
    setpoint = AttitudeSetpoint(attitude, profile.normalized_thrust(thrust_n))

    # Test
    state = quad.advance(state, setpoint, 1.0)

    # Assert: the horizontal acceleration g tan(tilt) points along the thrust's horizontal part.
    horizontal = math.hypot(body_z[0], body_z[1])
    expected_a = (
        G * math.tan(tilt) * body_z[0] / horizontal,
        G * math.tan(tilt) * body_z[1] / horizontal,
    )
    assert state.velocity_m_s[0] == pytest.approx(expected_a[0], abs=1e-6)
    assert state.velocity_m_s[1] == pytest.approx(expected_a[1], abs=1e-6)
    assert state.position_m[0] == pytest.approx(0.5 * expected_a[0], abs=1e-6)
    assert state.position_m[1] == pytest.approx(0.5 * expected_a[1], abs=1e-6)
    assert state.position_m[2] == pytest.approx(5.0, abs=1e-6)


def test_that_a_pure_yaw_rotation_turns_at_constant_rate(profile: VehicleProfile) -> None:
    # Fixture
    quad = Quadrotor(profile)
    rate = 2.0
    state = airborne((0.0, 0.0, 50.0), angular_velocity_rad_s=(0.0, 0.0, rate))

    # Test
    state = quad.advance(state, None, 1.0)

    # Assert: q(t) = (cos(r t / 2), 0, 0, sin(r t / 2)), exactly up to RK4's error.
    assert state.attitude == pytest.approx(
        (math.cos(rate / 2), 0.0, 0.0, math.sin(rate / 2)), abs=1e-10
    )
    assert state.angular_velocity_rad_s == pytest.approx((0.0, 0.0, rate), abs=1e-12)


def test_that_torque_free_tumbling_conserves_energy_and_angular_momentum(
    nano: VehicleProfile,
) -> None:
    # Fixture: an asymmetric body spinning about no principal axis feels the gyroscopic term.
    profile = dataclasses.replace(nano, inertia_kg_m2=(1e-4, 2e-4, 3e-4))
    quad = Quadrotor(profile)
    inertia = np.array(profile.inertia_kg_m2)
    state = airborne((0.0, 0.0, 100.0), angular_velocity_rad_s=(3.0, 0.5, -2.0))

    def invariants(s: RigidBodyState) -> tuple[float, tuple[float, float, float]]:
        w = np.array(s.angular_velocity_rad_s)
        energy = 0.5 * float(w @ (inertia * w))
        momentum = rotate_vector(s.attitude, tuple(inertia * w))
        return energy, momentum

    energy0, momentum0 = invariants(state)

    # Test
    state = quad.advance(state, None, 2.0)
    energy1, momentum1 = invariants(state)

    # Assert
    assert state.angular_velocity_rad_s != pytest.approx((3.0, 0.5, -2.0), abs=1e-3)
    assert energy1 == pytest.approx(energy0, rel=1e-9)
    assert momentum1 == pytest.approx(momentum0, rel=1e-8, abs=1e-14)


def test_that_drag_pulls_a_falling_vehicle_to_the_wind_speed(nano: VehicleProfile) -> None:
    # Fixture
    quad = Quadrotor(nano, wind_m_s=(2.0, -1.0, 0.0))
    rate_x = nano.drag_coefficient_n_s_m[0] / nano.mass_kg
    rate_y = nano.drag_coefficient_n_s_m[1] / nano.mass_kg

    # Test
    state = quad.advance(quad.initial_state((0.0, 0.0, 30.0)), None, 2.0)

    # Assert: v(t) = wind (1 - exp(-k t / m)).
    assert state.velocity_m_s[0] == pytest.approx(2.0 * (1 - math.exp(-rate_x * 2.0)), abs=1e-9)
    assert state.velocity_m_s[1] == pytest.approx(-1.0 * (1 - math.exp(-rate_y * 2.0)), abs=1e-9)


def test_that_rotor_thrust_follows_its_command_with_a_first_order_lag(
    profile: VehicleProfile,
) -> None:
    # Fixture: half of hover thrust, so the vehicle stays on the ground and the rotors are visible.
    quad = Quadrotor(profile)
    command_n = 0.5 * profile.mass_kg * G
    setpoint = AttitudeSetpoint((1.0, 0.0, 0.0, 0.0), profile.normalized_thrust(command_n))
    tau = profile.motor_time_constant_s

    # Test
    state = quad.advance(quad.initial_state(), setpoint, tau)

    # Assert
    expected = command_n / 4 * (1 - math.exp(-1.0))
    assert state.rotor_thrust_n == pytest.approx((expected,) * 4, rel=1e-9)
    assert state.on_ground


def test_that_disarming_spins_the_rotors_down_through_the_lag(nano: VehicleProfile) -> None:
    # Fixture
    quad = Quadrotor(nano)
    state = airborne(rotor_thrust_n=1.0)

    # Test
    state = quad.advance(state, None, 2 * nano.motor_time_constant_s)

    # Assert
    assert state.rotor_thrust_n == pytest.approx((math.exp(-2.0),) * 4, rel=1e-9)


# --- ground contact -----------------------------------------------------------------------


def test_that_motors_off_from_rest_on_the_ground_stays_on_the_ground(
    profile: VehicleProfile,
) -> None:
    # Fixture
    quad = Quadrotor(profile)
    state = quad.initial_state((1.0, 2.0, 0.0), yaw_rad=0.7)

    # Test
    final = quad.advance(state, None, 3.0)

    # Assert
    assert final == state


def test_that_thrust_below_weight_does_not_lift_off(profile: VehicleProfile) -> None:
    # Fixture
    quad = Quadrotor(profile)
    setpoint = AttitudeSetpoint(
        (1.0, 0.0, 0.0, 0.0), profile.normalized_thrust(0.99 * profile.mass_kg * G)
    )

    # Test
    state = quad.advance(quad.initial_state(), setpoint, 2.0)

    # Assert
    assert state.on_ground
    assert state.position_m == (0.0, 0.0, 0.0)
    assert state.velocity_m_s == (0.0, 0.0, 0.0)
    assert state.total_thrust_n == pytest.approx(0.99 * profile.mass_kg * G, rel=1e-6)


def test_that_thrust_above_weight_lifts_off_and_climbs(profile: VehicleProfile) -> None:
    # Fixture
    quad = Quadrotor(profile)
    setpoint = AttitudeSetpoint(
        (1.0, 0.0, 0.0, 0.0), profile.normalized_thrust(1.2 * profile.mass_kg * G)
    )

    # Test
    state = quad.advance(quad.initial_state(), setpoint, 1.0)

    # Assert
    assert not state.on_ground
    assert state.position_m[2] > 0.3
    assert state.velocity_m_s[2] > 0.5
    assert abs(state.position_m[0]) < 1e-9 and abs(state.position_m[1]) < 1e-9


@pytest.mark.parametrize(("weights", "lifts_off"), [(0.998, False), (1.002, True)])
def test_that_lift_off_happens_exactly_when_thrust_exceeds_weight(
    profile: VehicleProfile, weights: float, lifts_off: bool
) -> None:
    # Fixture
    quad = Quadrotor(profile)
    thrust = profile.normalized_thrust(weights * profile.mass_kg * G)
    setpoint = AttitudeSetpoint((1.0, 0.0, 0.0, 0.0), thrust)

    # Test
    state = quad.advance(quad.initial_state(), setpoint, 1.0)

    # Assert
    assert state.on_ground is not lifts_off
    assert (state.position_m[2] > 0.0) is lifts_off


def held_until_1_2_m_s(nano: VehicleProfile) -> tuple[Quadrotor, Callable[[float], AttitudeSetpoint]]:
    """ArduPilot SITL's contact (lift-off at 1.2 m/s) on a lag-free nano without drag, and level
    setpoints of a given number of weights: the thrust asked is there from the first step."""
    profile = dataclasses.replace(without_drag(nano), motor_time_constant_s=1e-6)
    return Quadrotor(profile, liftoff_speed_m_s=1.2), lambda weights: AttitudeSetpoint(
        (1.0, 0.0, 0.0, 0.0), profile.normalized_thrust(weights * profile.mass_kg * G))


def test_that_with_a_lift_off_speed_the_vehicle_is_held_on_the_floor_until_its_climb_rate_reaches_it(
    nano: VehicleProfile,
) -> None:
    # Fixture: 1.2 weights, an excess of 0.2 g: held until t = 1.2 / (0.2 g) = 0.612 s
    quad, level = held_until_1_2_m_s(nano)
    setpoint = level(1.2)
    release_s = 1.2 / (0.2 * G)

    # Test
    held = quad.advance(quad.initial_state(), setpoint, release_s - 0.01)
    free = quad.advance(held, setpoint, 0.02)

    # Assert: on the floor, its climb rate growing at 0.2 g; then off at 1.2 m/s, not at rest
    assert held.on_ground
    assert held.position_m == (0.0, 0.0, 0.0)
    assert held.velocity_m_s[2] == pytest.approx(0.2 * G * (release_s - 0.01), abs=2e-3)
    assert not free.on_ground
    assert free.velocity_m_s[2] == pytest.approx(1.2 + 0.2 * G * 0.01, abs=5e-3)
    assert 0.0 < free.position_m[2] < 0.02 * 1.3


def test_that_a_held_vehicle_whose_thrust_falls_below_its_weight_loses_its_climb_rate_and_stays(
    nano: VehicleProfile,
) -> None:
    # Fixture: 0.3 s of 1.2 weights (0.59 m/s built), then 0.8 weights
    quad, level = held_until_1_2_m_s(nano)

    # Test
    state = quad.advance(quad.advance(quad.initial_state(), level(1.2), 0.3), level(0.8), 1.0)

    # Assert: never a downward climb rate on the floor, and never off it
    assert state.on_ground
    assert state.position_m == (0.0, 0.0, 0.0)
    assert state.velocity_m_s[2] == 0.0


def test_that_a_dropped_vehicle_never_goes_below_the_floor_and_comes_to_rest(
    profile: VehicleProfile,
) -> None:
    # Fixture: falling, tilted, drifting and spinning.
    quad = Quadrotor(profile)
    state = dataclasses.replace(
        airborne((0.0, 0.0, 2.0), attitude=quaternion_from_euler(0.2, -0.1, 1.0)),
        velocity_m_s=(1.0, 0.5, -1.0),
        angular_velocity_rad_s=(0.5, 0.2, 1.0),
    )

    # Test
    heights = []
    for _ in range(2000):
        state = quad.advance(state, None, 0.001)
        heights.append(state.position_m[2])

    # Assert
    assert min(heights) == 0.0
    assert state.on_ground
    assert state.velocity_m_s == (0.0, 0.0, 0.0)
    assert state.angular_velocity_rad_s == (0.0, 0.0, 0.0)
    roll, pitch, _ = euler_from_quaternion(state.attitude)
    assert (roll, pitch) == pytest.approx((0.0, 0.0), abs=1e-12)


def test_that_landing_under_thrust_below_weight_settles_on_the_floor(nano: VehicleProfile) -> None:
    # Fixture
    quad = Quadrotor(nano)
    hover_n = nano.mass_kg * G
    state = airborne((0.0, 0.0, 0.5), rotor_thrust_n=hover_n / 4)
    setpoint = AttitudeSetpoint((1.0, 0.0, 0.0, 0.0), nano.normalized_thrust(0.9 * hover_n))

    # Test
    lowest = math.inf
    for _ in range(600):
        state = quad.advance(state, setpoint, 0.005)
        lowest = min(lowest, state.position_m[2])

    # Assert
    assert lowest == 0.0
    assert state.on_ground
    assert state.position_m == (0.0, 0.0, 0.0)


# --- the step function itself ---------------------------------------------------------------


def test_that_advancing_in_pieces_equals_advancing_at_once(nano: VehicleProfile) -> None:
    # Fixture
    quad = Quadrotor(nano)
    setpoint = AttitudeSetpoint(quaternion_from_euler(0.1, -0.05, 0.3), 0.6)
    start = quad.initial_state()

    # Test
    once = quad.advance(start, setpoint, 0.5)
    pieces = start
    for _ in range(100):
        pieces = quad.advance(pieces, setpoint, 0.005)

    # Assert
    assert once == pieces


def test_that_a_step_from_the_last_result_equals_a_step_from_an_equal_copy(nano: VehicleProfile) -> None:
    # Fixture: the quadrotor keeps the kernel form of its last result; a copy is not that object.
    quad = Quadrotor(nano)
    setpoint = AttitudeSetpoint(quaternion_from_euler(0.2, -0.1, 0.4), 0.7, 0.3)
    last = quad.advance_steps(quad.initial_state(), setpoint, 300)
    copy = dataclasses.replace(last, on_ground=bool(last.on_ground))
    other = Quadrotor(nano)

    # Test
    from_last = quad.advance_steps(last, setpoint, 7)
    from_copy = quad.advance_steps(copy, setpoint, 7)
    from_fresh = other.advance_steps(copy, setpoint, 7)

    # Assert: same state, and a proper frozen RigidBodyState.
    assert copy is not last and copy == last
    assert from_last == from_copy == from_fresh
    assert type(from_last) is RigidBodyState and hash(from_last) == hash(from_copy)
    assert all(type(v) is float for v in from_last.position_m + from_last.rotor_thrust_n)
    assert type(from_last.on_ground) is bool
    with pytest.raises(dataclasses.FrozenInstanceError):
        from_last.position_m = (0.0, 0.0, 0.0)  # type: ignore[misc]


def test_that_integer_state_fields_are_taken_as_floats(nano: VehicleProfile) -> None:
    # Fixture
    quad = Quadrotor(nano)
    setpoint = AttitudeSetpoint((1, 0, 0, 0), 0.6)
    ints = RigidBodyState((0, 0, 2), (0, 0, 0), (1, 0, 0, 0), (0, 0, 0), (0, 0, 0, 0), False)  # type: ignore[arg-type]

    # Test / Assert
    assert quad.advance(ints, setpoint, 0.05) == quad.advance(airborne((0.0, 0.0, 2.0)), setpoint, 0.05)


def test_that_durations_round_to_whole_physics_steps(nano: VehicleProfile) -> None:
    # Fixture
    quad = Quadrotor(nano, physics_rate_hz=500.0)
    setpoint = AttitudeSetpoint((1.0, 0.0, 0.0, 0.0), 0.7)
    start = quad.initial_state()

    # Test / Assert
    assert quad.steps(0.005) == 2 or quad.steps(0.005) == 3  # 2.5 rounds to even
    assert quad.steps(0.006) == 3
    assert quad.steps(0.0) == 0
    assert quad.advance(start, setpoint, 0.0007) == start
    assert quad.advance(start, setpoint, 0.0059) == quad.advance(start, setpoint, 0.006)


@pytest.mark.parametrize("rate_hz", [1000.0, 500.0])
def test_that_the_setpoint_quaternion_need_not_be_unit(
    nano: VehicleProfile, rate_hz: float
) -> None:
    # Fixture
    quad = Quadrotor(nano, physics_rate_hz=rate_hz)
    q = quaternion_from_euler(0.1, 0.0, 0.0)
    start = quad.initial_state((0.0, 0.0, 1.0))

    # Test
    unit = quad.advance(start, AttitudeSetpoint(q, 0.5), 0.2)
    scaled_q = (-3.0 * q[0], -3.0 * q[1], -3.0 * q[2], -3.0 * q[3])
    scaled = quad.advance(start, AttitudeSetpoint(scaled_q, 0.5), 0.2)

    # Assert
    assert scaled.attitude == pytest.approx(unit.attitude, abs=1e-12)
    assert scaled.position_m == pytest.approx(unit.position_m, abs=1e-12)


def test_that_the_attitude_stays_a_unit_quaternion(nano: VehicleProfile) -> None:
    # Fixture
    quad = Quadrotor(nano)
    state = airborne((0.0, 0.0, 5.0), rotor_thrust_n=0.5, angular_velocity_rad_s=(5.0, -3.0, 2.0))
    setpoint = AttitudeSetpoint(quaternion_from_euler(0.5, 0.3, -2.0), 0.55)

    # Test / Assert
    for _ in range(200):
        state = quad.advance(state, setpoint, 0.005)
        assert math.fsum(c * c for c in state.attitude) == pytest.approx(1.0, abs=1e-14)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"physics_rate_hz": 200.0}, "physics_rate_hz"),
        ({"physics_rate_hz": math.nan}, "physics_rate_hz"),
        ({"wind_m_s": (1.0, math.inf, 0.0)}, "wind_m_s"),
        ({"liftoff_speed_m_s": -1.0}, "liftoff_speed_m_s"),
        ({"liftoff_speed_m_s": math.nan}, "liftoff_speed_m_s"),
    ],
)
def test_that_bad_construction_is_rejected(
    nano: VehicleProfile, kwargs: dict[str, Any], message: str
) -> None:
    # Test / Assert
    with pytest.raises(ValueError, match=message):
        Quadrotor(nano, **kwargs)


@pytest.mark.parametrize(
    ("setpoint", "duration_s", "message"),
    [
        (AttitudeSetpoint((0.0, 0.0, 0.0, 0.0), 0.5), 0.01, "normalized"),
        (AttitudeSetpoint((1.0, 0.0, 0.0, 0.0), math.nan), 0.01, "thrust"),
        (AttitudeSetpoint((1.0, 0.0, 0.0, 0.0), 0.5, math.inf), 0.01, "yaw rate"),
        (AttitudeSetpoint((1.0, 0.0, 0.0, 0.0), 0.5, None, (0.0, math.nan, 0.0)), 0.01, "body rates"),
        (None, -0.01, "duration_s"),
        (None, math.inf, "duration_s"),
    ],
)
def test_that_bad_advance_arguments_are_rejected(
    nano: VehicleProfile, setpoint: AttitudeSetpoint | None, duration_s: float, message: str
) -> None:
    # Fixture
    quad = Quadrotor(nano)

    # Test / Assert
    with pytest.raises(ValueError, match=message):
        quad.advance(quad.initial_state(), setpoint, duration_s)


def test_that_an_initial_state_below_the_floor_is_rejected(nano: VehicleProfile) -> None:
    # Test / Assert
    with pytest.raises(ValueError, match="below the floor"):
        Quadrotor(nano).initial_state((0.0, 0.0, -0.1))


def test_that_the_kernel_matches_the_numpy_reference_of_the_benchmark(nano: VehicleProfile) -> None:
    # Fixture: an independent, matrix-form implementation of the same step.
    path = Path(__file__).resolve().parents[2] / "benchmarks" / "bench_physics.py"
    spec = importlib.util.spec_from_file_location("bench_physics", path)
    assert spec is not None and spec.loader is not None
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    quad = Quadrotor(nano, wind_m_s=(0.5, -0.3, 0.1))
    reference = bench.NumpyQuadrotor(nano, physics_rate_hz=1000.0, wind_m_s=(0.5, -0.3, 0.1))
    state = dataclasses.replace(
        airborne(
            (0.0, 0.0, 1.0), attitude=quaternion_from_euler(0.1, -0.2, 0.5), rotor_thrust_n=0.4
        ),
        velocity_m_s=(0.3, -0.2, 0.1),
        angular_velocity_rad_s=(1.0, -0.5, 0.3),
    )
    setpoint = AttitudeSetpoint(quaternion_from_euler(-0.3, 0.4, 1.5), 0.8, 0.4)

    # Test
    fast = quad.advance(state, setpoint, 0.2)
    slow = reference.advance(state, setpoint, 0.2)

    # Assert
    for field in (
        "position_m",
        "velocity_m_s",
        "attitude",
        "angular_velocity_rad_s",
        "rotor_thrust_n",
    ):
        assert getattr(fast, field) == pytest.approx(getattr(slow, field), abs=1e-9), field


angles = st.floats(-0.6, 0.6)


@settings(max_examples=150, deadline=None)
@given(
    name=st.sampled_from(["nano", "px4_quad"]),
    height_m=st.one_of(st.just(0.0), st.floats(0.0, 3.0)),
    velocity_m_s=st.tuples(*[st.floats(-3.0, 3.0)] * 3),
    euler_rad=st.tuples(angles, angles, st.floats(-3.1, 3.1)),
    rates_rad_s=st.tuples(*[st.floats(-4.0, 4.0)] * 3),
    rotor_fraction=st.tuples(*[st.floats(0.0, 1.0)] * 4),
    setpoint_euler_rad=st.tuples(angles, angles, st.floats(-3.1, 3.1)),
    thrust=st.floats(0.0, 1.0),
    yaw_rate=st.one_of(st.none(), st.floats(-2.0, 2.0)),
    armed=st.booleans(),
)
def test_that_any_flight_keeps_the_state_physical(
    name: str,
    height_m: float,
    velocity_m_s: tuple[float, float, float],
    euler_rad: tuple[float, float, float],
    rates_rad_s: tuple[float, float, float],
    rotor_fraction: tuple[float, float, float, float],
    setpoint_euler_rad: tuple[float, float, float],
    thrust: float,
    yaw_rate: float | None,
    armed: bool,
) -> None:
    # Fixture
    profile = load_vehicle(name)
    quad = Quadrotor(profile)
    f_max = profile.max_thrust_n / 4
    on_ground = height_m == 0.0
    state = RigidBodyState(
        position_m=(0.0, 0.0, height_m),
        velocity_m_s=(0.0, 0.0, 0.0) if on_ground else velocity_m_s,
        attitude=quaternion_from_euler(0.0, 0.0, euler_rad[2])
        if on_ground
        else quaternion_from_euler(*euler_rad),
        angular_velocity_rad_s=(0.0, 0.0, 0.0) if on_ground else rates_rad_s,
        rotor_thrust_n=tuple(f * f_max for f in rotor_fraction),  # type: ignore[arg-type]
        on_ground=on_ground,
    )
    setpoint = (
        AttitudeSetpoint(quaternion_from_euler(*setpoint_euler_rad), thrust, yaw_rate)
        if armed
        else None
    )

    # Test / Assert
    for _ in range(20):
        state = quad.advance(state, setpoint, 0.005)
        assert state.position_m[2] >= 0.0
        assert math.fsum(c * c for c in state.attitude) == pytest.approx(1.0, abs=1e-12)
        assert all(0.0 <= f <= f_max for f in state.rotor_thrust_n)
        assert all(math.isfinite(v) for v in (*state.position_m, *state.velocity_m_s))
        if state.on_ground:
            assert state.position_m[2] == 0.0
            assert state.velocity_m_s == (0.0, 0.0, 0.0)


# --- mixer ------------------------------------------------------------------------------------


@settings(max_examples=300, deadline=None)
@given(
    thrust=st.floats(0.0, 6.0),
    torque=st.tuples(st.floats(-0.3, 0.3), st.floats(-0.3, 0.3), st.floats(-0.05, 0.05)),
)
def test_that_rotor_commands_stay_within_saturation(
    thrust: float, torque: tuple[float, float, float]
) -> None:
    # Fixture
    d, k, f_max = 0.08 / math.sqrt(2), 0.006, 4.9 / 4

    # Test
    commands = mix(thrust, *torque, d, k, f_max)

    # Assert
    assert all(0.0 <= c <= f_max for c in commands)


@settings(max_examples=300, deadline=None)
@given(
    thrust=st.floats(1.0, 3.9),
    torque=st.tuples(st.floats(-0.004, 0.004), st.floats(-0.004, 0.004), st.floats(-0.002, 0.002)),
)
def test_that_feasible_requests_are_met_exactly(
    thrust: float, torque: tuple[float, float, float]
) -> None:
    # Fixture: small torques around a mid-range thrust fit inside the rotors' range.
    d, k, f_max = 0.08 / math.sqrt(2), 0.006, 4.9 / 4

    # Test
    commands = mix(thrust, *torque, d, k, f_max)

    # Assert
    assert sum(commands) == pytest.approx(thrust, abs=1e-12)
    assert body_torque(*commands, d, k) == pytest.approx(torque, abs=1e-12)


def test_that_saturation_sacrifices_yaw_before_roll_and_pitch() -> None:
    # Fixture: full roll/pitch authority is needed, plus a large yaw request.
    d, k, f_max = 0.1, 0.01, 1.0
    roll, pitch = 0.1, -0.05

    # Test
    commands = mix(2.0, roll, pitch, 0.05, d, k, f_max)

    # Assert
    tx, ty, tz = body_torque(*commands, d, k)
    assert (tx, ty) == pytest.approx((roll, pitch), abs=1e-12)
    assert 0.0 <= tz < 0.05
    assert all(0.0 <= c <= f_max for c in commands)


def test_that_saturation_at_full_thrust_gives_up_collective_not_roll() -> None:
    # Fixture
    d, k, f_max = 0.1, 0.01, 1.0

    # Test
    commands = mix(4.0, 0.1, 0.0, 0.0, d, k, f_max)

    # Assert
    tx, ty, _ = body_torque(*commands, d, k)
    assert (tx, ty) == pytest.approx((0.1, 0.0), abs=1e-12)
    assert sum(commands) == pytest.approx(3.0, abs=1e-12)


def test_that_an_impossible_torque_keeps_its_direction() -> None:
    # Fixture
    d, k, f_max = 0.1, 0.01, 1.0

    # Test
    commands = mix(2.0, 1.0, 0.5, 0.0, d, k, f_max)

    # Assert
    tx, ty, _ = body_torque(*commands, d, k)
    assert ty / tx == pytest.approx(0.5, rel=1e-12)
    assert all(0.0 <= c <= f_max for c in commands)
