"""The emulator's PX4 state machine: offboard entry, heartbeat fields, failsafe, arming rules.

Numbers come from ``shared/mavlink-facts.md`` sections 1-2 (PX4 behaviour), not
from the module under test.  Flights use :class:`sim_vehicle.dynamics.Quadrotor`.
"""

from __future__ import annotations

import dataclasses
import math

import pytest

from flight.files import load_vehicle
from flight.frames import euler_from_quaternion, quaternion_from_euler
from flight.vehicle import GRAVITY_M_S2, VehicleProfile
from sim_vehicle.autopilot import AutopilotConfig, Px4Autopilot
from sim_vehicle.dynamics import Quadrotor
from sim_vehicle.vehicle_state import AttitudeSetpoint, RigidBodyState

SET_MODE, ARM_DISARM = 176, 400
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED = 0, 1, 2, 3
OFFBOARD = (1.0, 6.0, 0.0)  # base_mode CUSTOM_MODE_ENABLED, main 6, sub 0
AUTO_LAND = (1.0, 4.0, 6.0)
ARM, DISARM, FORCE_DISARM = (1.0, 0.0), (0.0, 0.0), (0.0, 21196.0)
MASK_ATTITUDE_THRUST = 7
THROTTLE_IGNORE = 64
ATTITUDE_IGNORE = 128
LEVEL = (1.0, 0.0, 0.0, 0.0)
ON_GROUND, IN_AIR, LANDING = 1, 2, 4
CONTROL_DT = 0.01


@pytest.fixture
def nano() -> VehicleProfile:
    return load_vehicle("nano")


@pytest.fixture
def autopilot(nano: VehicleProfile) -> Px4Autopilot:
    return Px4Autopilot(nano)


def resting(z: float = 0.0, *, thrust_n: float = 0.0, yaw_rad: float = 0.0) -> RigidBodyState:
    """Level and still at height ``z`` (on the ground at 0), rotors at ``thrust_n`` in total."""
    half = 0.5 * yaw_rad
    return RigidBodyState(
        position_m=(0.0, 0.0, z),
        velocity_m_s=(0.0, 0.0, 0.0),
        attitude=(math.cos(half), 0.0, 0.0, math.sin(half)),
        angular_velocity_rad_s=(0.0, 0.0, 0.0),
        rotor_thrust_n=(thrust_n / 4.0,) * 4,
        on_ground=z == 0.0,
    )


def stream(ap: Px4Autopilot, time_s: float, thrust: float = 0.5, mask: int = MASK_ATTITUDE_THRUST) -> None:
    ap.on_attitude_target(time_s, mask, LEVEL, thrust)


def offboard_armed_in_air(ap: Px4Autopilot, profile: VehicleProfile, time_s: float = 0.0) -> RigidBodyState:
    """Streaming, OFFBOARD, armed, hovering at 1 m; returns the state at ``time_s``."""
    stream(ap, time_s, profile.hover_thrust)
    assert ap.on_command(time_s, SET_MODE, OFFBOARD) == ACCEPTED
    assert ap.on_command(time_s, ARM_DISARM, ARM) == ACCEPTED
    state = resting(1.0, thrust_n=profile.mass_kg * GRAVITY_M_S2)
    ap.control(time_s, state)
    return state


# --- entering OFFBOARD ------------------------------------------------------------------


def test_that_offboard_is_temporarily_rejected_without_a_setpoint_stream(autopilot: Px4Autopilot) -> None:
    # Fixture: a fresh autopilot (boots in POSCTL), nothing streamed

    # Test
    result = autopilot.on_command(5.0, SET_MODE, OFFBOARD)

    # Assert
    assert result == TEMPORARILY_REJECTED
    assert autopilot.main_mode == 3
    assert autopilot.custom_mode == 3 << 16  # 196608, POSCTL


def test_that_offboard_is_accepted_after_one_setpoint(autopilot: Px4Autopilot) -> None:
    # Fixture
    stream(autopilot, 5.0)

    # Test
    result = autopilot.on_command(5.1, SET_MODE, OFFBOARD)

    # Assert
    assert result == ACCEPTED
    assert autopilot.custom_mode == 393216  # 6 << 16


@pytest.mark.parametrize(("age_s", "result"), [(0.99, ACCEPTED), (1.0, TEMPORARILY_REJECTED), (3.0, TEMPORARILY_REJECTED)])
def test_that_the_stream_must_be_younger_than_com_of_loss_t(autopilot: Px4Autopilot, age_s: float, result: int) -> None:
    # Fixture: COM_OF_LOSS_T = 1.0 s by default
    stream(autopilot, 10.0)

    # Test / Assert
    assert autopilot.on_command(10.0 + age_s, SET_MODE, OFFBOARD) == result


@pytest.mark.parametrize("mask", [MASK_ATTITUDE_THRUST | THROTTLE_IGNORE, THROTTLE_IGNORE, ATTITUDE_IGNORE])
def test_that_thrust_less_or_rate_only_setpoints_are_no_proof_of_life(autopilot: Px4Autopilot, mask: int) -> None:
    # Fixture: PX4 PR 27627: THROTTLE_IGNORE no longer keeps offboard alive
    for k in range(5):
        stream(autopilot, 0.1 * k, mask=mask)

    # Test
    result = autopilot.on_command(0.45, SET_MODE, OFFBOARD)

    # Assert
    assert result == TEMPORARILY_REJECTED
    assert (autopilot.setpoints_ignored, autopilot.setpoints_received) == (5, 0)


@pytest.mark.parametrize(
    ("attitude", "thrust"),
    [((0.0, 0.0, 0.0, 0.0), 0.5), ((math.nan, 0.0, 0.0, 0.0), 0.5), (LEVEL, math.inf), (LEVEL, math.nan)],
)
def test_that_unusable_setpoints_are_ignored(autopilot: Px4Autopilot, attitude: tuple[float, ...], thrust: float) -> None:
    # Fixture / Test
    autopilot.on_attitude_target(0.0, MASK_ATTITUDE_THRUST, attitude, thrust)  # type: ignore[arg-type]

    # Assert
    assert autopilot.setpoints_ignored == 1
    assert autopilot.on_command(0.1, SET_MODE, OFFBOARD) == TEMPORARILY_REJECTED


def test_that_arming_in_offboard_needs_a_live_stream(autopilot: Px4Autopilot) -> None:
    # Fixture: OFFBOARD entered, then the stream stopped 1.5 s ago
    stream(autopilot, 0.0)
    autopilot.on_command(0.0, SET_MODE, OFFBOARD)

    # Test
    stale = autopilot.on_command(1.5, ARM_DISARM, ARM)
    stream(autopilot, 1.6)
    fresh = autopilot.on_command(1.7, ARM_DISARM, ARM)

    # Assert
    assert stale == TEMPORARILY_REJECTED
    assert fresh == ACCEPTED and autopilot.armed


# --- heartbeat fields -------------------------------------------------------------------


def test_that_the_heartbeat_of_armed_offboard_has_the_px4_mode_and_armed_bit(autopilot: Px4Autopilot, nano: VehicleProfile) -> None:
    # Fixture
    offboard_armed_in_air(autopilot, nano)

    # Test
    custom, base, status = autopilot.custom_mode, autopilot.base_mode, autopilot.system_status

    # Assert: PX4's mavlink_messages.cpp sets auto_mode_flags (AUTO 4 | GUIDED 8 | STABILIZE 16)
    # for OFFBOARD, on top of CUSTOM_MODE_ENABLED 1 and SAFETY_ARMED 128
    assert custom == 393216
    assert base & 128 and base & 1
    assert base == 1 | 4 | 8 | 16 | 128
    assert status == 4  # ACTIVE


def test_that_the_heartbeat_of_a_disarmed_vehicle_is_standby_without_the_armed_bit(autopilot: Px4Autopilot) -> None:
    # Fixture / Test
    base, status = autopilot.base_mode, autopilot.system_status

    # Assert: POSCTL, custom mode enabled and stabilized, not armed
    assert base == 1 | 16
    assert not base & 128
    assert status == 3  # STANDBY


def test_that_auto_land_reports_main_4_sub_6(autopilot: Px4Autopilot) -> None:
    # Fixture / Test
    result = autopilot.on_command(0.0, SET_MODE, AUTO_LAND)

    # Assert
    assert result == ACCEPTED
    assert autopilot.custom_mode == (4 << 16) | (6 << 24)


# --- commands ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("command", "params", "result"),
    [
        (SET_MODE, (0.0, 6.0, 0.0), UNSUPPORTED),  # base_mode without CUSTOM_MODE_ENABLED
        (SET_MODE, (1.0, 9.0, 0.0), UNSUPPORTED),  # no main mode 9
        (ARM_DISARM, (0.5, 0.0), DENIED),  # param1 must be 0 or 1
        (31000, (0.0,), UNSUPPORTED),
        (511, (33.0, 10000.0), ACCEPTED),  # SET_MESSAGE_INTERVAL
    ],
)
def test_that_odd_commands_get_the_px4_answer(autopilot: Px4Autopilot, command: int, params: tuple[float, ...], result: int) -> None:
    # Fixture / Test / Assert
    assert autopilot.on_command(0.0, command, params) == result


def test_that_disarm_in_the_air_is_refused_unless_forced(autopilot: Px4Autopilot, nano: VehicleProfile) -> None:
    # Fixture: armed and hovering at 1 m
    offboard_armed_in_air(autopilot, nano)
    assert autopilot.landed_state == IN_AIR

    # Test
    plain = autopilot.on_command(0.1, ARM_DISARM, DISARM)
    still_armed = autopilot.armed
    forced = autopilot.on_command(0.2, ARM_DISARM, FORCE_DISARM)

    # Assert
    assert plain == TEMPORARILY_REJECTED and still_armed
    assert forced == ACCEPTED and not autopilot.armed
    assert autopilot.control(0.3, resting(1.0)) is None  # motors off


def test_that_disarm_on_the_ground_is_accepted(autopilot: Px4Autopilot) -> None:
    # Fixture
    autopilot.on_command(0.0, ARM_DISARM, ARM)
    autopilot.control(0.0, resting(0.0))

    # Test
    result = autopilot.on_command(0.5, ARM_DISARM, DISARM)

    # Assert
    assert result == ACCEPTED and not autopilot.armed


def test_that_an_armed_vehicle_that_never_takes_off_disarms_after_com_disarm_prflt(autopilot: Px4Autopilot) -> None:
    # Fixture: armed on the ground in POSCTL at t = 2 s (preflight_disarm_s = 10 s)
    autopilot.on_command(2.0, ARM_DISARM, ARM)
    ground = resting(0.0)

    # Test
    autopilot.control(2.0, ground)
    armed_before = autopilot.armed
    autopilot.control(11.99, ground)
    armed_just_before = autopilot.armed
    autopilot.control(12.0, ground)

    # Assert
    assert armed_before and armed_just_before
    assert not autopilot.armed


# --- what the attitude loop gets --------------------------------------------------------


def test_that_offboard_hands_the_latest_setpoint_through_with_thrust_clamped(autopilot: Px4Autopilot, nano: VehicleProfile) -> None:
    # Fixture
    state = offboard_armed_in_air(autopilot, nano)
    tilted = quaternion_from_euler(0.1, -0.2, 0.3)

    # Test
    autopilot.on_attitude_target(0.05, MASK_ATTITUDE_THRUST, tilted, 1.3)
    held = autopilot.control(0.06, state)

    # Assert
    assert held == AttitudeSetpoint(tilted, 1.0)


def test_that_setpoints_outside_offboard_do_not_reach_the_attitude_loop(autopilot: Px4Autopilot, nano: VehicleProfile) -> None:
    # Fixture: ticked while disarmed (as the server does), armed in POSCTL, hovering,
    # while someone streams a 30 deg roll
    state = resting(1.0, thrust_n=nano.mass_kg * GRAVITY_M_S2, yaw_rad=0.4)
    autopilot.control(0.0, state)
    autopilot.on_command(0.0, ARM_DISARM, ARM)
    autopilot.control(0.0, state)
    autopilot.on_attitude_target(0.01, MASK_ATTITUDE_THRUST, quaternion_from_euler(0.5, 0.0, 0.0), 0.9)

    # Test
    held = autopilot.control(0.02, state)

    # Assert: level at the yaw held since arming, hover thrust (zero climb error at rest)
    assert held is not None
    roll, pitch, yaw = euler_from_quaternion(held.attitude)
    assert (roll, pitch) == pytest.approx((0.0, 0.0), abs=1e-12)
    assert yaw == pytest.approx(0.4)
    assert held.thrust == pytest.approx(nano.hover_thrust)


def test_that_setpoint_loss_starts_the_failsafe_after_com_of_loss_t(autopilot: Px4Autopilot, nano: VehicleProfile) -> None:
    # Fixture: last setpoint at t = 0; COM_OF_LOSS_T = 1 s
    state = offboard_armed_in_air(autopilot, nano)

    # Test
    before = autopilot.control(0.99, state)
    failsafe_before = autopilot.failsafe
    after = autopilot.control(1.0, state)

    # Assert: the stream's setpoint until 0.99 s, then a level descent command, CRITICAL
    assert before == AttitudeSetpoint(LEVEL, nano.hover_thrust) and not failsafe_before
    assert autopilot.failsafe
    assert autopilot.system_status == 5
    assert after is not None and after.attitude == pytest.approx(quaternion_from_euler(0.0, 0.0, 0.0))
    # descending at rest: a = 3 (-0.5 - 0) = -1.5 m/s^2, so F = m (g - 1.5) < m g
    assert nano.thrust_n(after.thrust) == pytest.approx(nano.mass_kg * (GRAVITY_M_S2 - 1.5))


def test_that_the_failsafe_descends_lands_and_disarms(nano: VehicleProfile) -> None:
    # Fixture: a fast disarm (COM_DISARM_LAND 1 s) to keep the flight short; hovering at 1 m
    config = AutopilotConfig(offboard_loss_timeout_s=0.5, failsafe_descent_m_s=0.5, auto_disarm_s=1.0)
    ap = Px4Autopilot(nano, config)
    quad = Quadrotor(nano)
    state = offboard_armed_in_air(ap, nano)

    # Test: no more setpoints; fly the autopilot's output through the dynamics for 6 s
    descent_speeds = []
    landed_at = disarmed_at = None
    statuses = set()
    for k in range(1, 601):
        t = k * CONTROL_DT
        setpoint = ap.control(t, state)
        statuses.add((ap.system_status, ap.landed_state))
        if 1.5 <= t <= 1.8:
            descent_speeds.append(-state.velocity_m_s[2])
        if landed_at is None and ap.landed_state == ON_GROUND:
            landed_at = t
        if disarmed_at is None and not ap.armed:
            disarmed_at = t
        state = quad.advance(state, setpoint, CONTROL_DT)

    # Assert: CRITICAL and LANDING on the way down, at 0.5 m/s; disarmed 1 s after touchdown
    assert (5, LANDING) in statuses
    assert descent_speeds and all(abs(v - 0.5) < 0.05 for v in descent_speeds)
    assert landed_at is not None and 2.0 < landed_at < 3.5
    assert disarmed_at is not None and disarmed_at == pytest.approx(landed_at + 1.0, abs=1.5 * CONTROL_DT)
    assert ap.system_status == 3 and not ap.failsafe
    assert state.on_ground
    assert any("failsafe" in text for _, text in ap.events)


def test_that_throttle_ignore_setpoints_do_not_hold_off_the_failsafe(autopilot: Px4Autopilot, nano: VehicleProfile) -> None:
    # Fixture: in OFFBOARD, the sender switches to thrust-less setpoints after t = 0
    state = offboard_armed_in_air(autopilot, nano)

    # Test
    for k in range(1, 120):
        t = k * CONTROL_DT
        stream(autopilot, t, mask=MASK_ATTITUDE_THRUST | THROTTLE_IGNORE)
        autopilot.control(t, state)

    # Assert: the loss timer ran from the last real setpoint at 0 s
    assert autopilot.failsafe
    assert any(t == pytest.approx(1.0) for t, text in autopilot.events if "failsafe" in text)


def test_that_auto_land_descends_at_the_failsafe_speed(autopilot: Px4Autopilot, nano: VehicleProfile) -> None:
    # Fixture: hovering in OFFBOARD, then AUTO.LAND requested
    state = offboard_armed_in_air(autopilot, nano)
    autopilot.on_command(0.1, SET_MODE, AUTO_LAND)
    moving_down = dataclasses.replace(state, velocity_m_s=(0.0, 0.0, -0.5))

    # Test
    at_rest = autopilot.control(0.2, state)
    at_speed = autopilot.control(0.3, moving_down)

    # Assert: accelerating down from rest, and hover thrust once at -0.5 m/s
    assert autopilot.landed_state == LANDING and not autopilot.failsafe
    assert at_rest is not None and at_speed is not None
    assert nano.thrust_n(at_rest.thrust) == pytest.approx(nano.mass_kg * (GRAVITY_M_S2 - 1.5))
    assert at_speed.thrust == pytest.approx(nano.hover_thrust)
