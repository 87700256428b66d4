"""The emulator's ArduCopter flavour against ArduCopter's documented behaviour (fact sheet sections 1, 8).

Each test flies the pure state machine on the real dynamics (no sockets), 100 Hz ticks.
"""

from __future__ import annotations

import math

import pytest

from flight.files import load_vehicle
from flight.frames import quaternion_from_euler
from sim_vehicle.ardupilot import GUIDED, GUIDED_NOGPS, LAND, STABILIZE, ArduCopterAutopilot
from sim_vehicle.autopilot import MAV_RESULT, AutopilotConfig
from sim_vehicle.dynamics import Quadrotor, RigidBodyState

LEVEL = quaternion_from_euler(0.0, 0.0, 0.0)
TICK_S = 0.01


class Flight:
    """Autopilot + quadrotor stepped together; ``setpoint`` is re-sent every tick unless None."""

    def __init__(self, **config: object) -> None:
        self.profile = load_vehicle("nano")
        self.autopilot = ArduCopterAutopilot(self.profile, AutopilotConfig(**config))  # type: ignore[arg-type]
        self.quad = Quadrotor(self.profile)
        self.state: RigidBodyState = self.quad.initial_state((0.0, 0.0, 0.0))
        self.t = 0.0

    def run(self, seconds: float, thrust: float | None = None, type_mask: int = 7) -> None:
        for _ in range(round(seconds / TICK_S)):
            if thrust is not None:
                self.autopilot.on_attitude_target(self.t, type_mask, LEVEL, thrust)
            sp = self.autopilot.control(self.t, self.state)
            self.state = self.quad.advance(self.state, sp, TICK_S)
            self.t += TICK_S

    def command(self, command: int, *params: float) -> int:
        padded = tuple(params) + (0.0,) * (7 - len(params))
        return self.autopilot.on_command(self.t, command, padded)

    def arm_in(self, mode: int) -> None:
        assert self.command(176, 1, mode) == MAV_RESULT["ACCEPTED"]
        assert self.command(400, 1) == MAV_RESULT["ACCEPTED"]


def test_that_it_boots_in_stabilize_and_reports_ardupilot_in_the_heartbeat() -> None:
    # Fixture / Test
    ap = Flight().autopilot
    # Assert
    assert ap.mav_autopilot == 3
    assert ap.custom_mode == STABILIZE
    assert ap.base_mode & 1 and not ap.base_mode & 128


def test_that_attitude_targets_act_only_in_guided_modes() -> None:
    # Fixture
    flight = Flight()
    # Test: a setpoint in STABILIZE is ignored; in GUIDED_NOGPS it is taken.
    flight.autopilot.on_attitude_target(0.0, 7, LEVEL, 0.6)
    ignored = flight.autopilot.setpoints_ignored
    flight.command(176, 1, GUIDED_NOGPS)
    flight.autopilot.on_attitude_target(0.0, 7, LEVEL, 0.6)
    # Assert
    assert ignored == 1
    assert flight.autopilot.setpoints_received == 1


@pytest.mark.parametrize("mask", [64, 1, 3, 128])
def test_that_throttle_ignore_partial_rates_and_rate_only_targets_are_rejected(mask: int) -> None:
    # Fixture
    flight = Flight()
    flight.command(176, 1, GUIDED_NOGPS)
    # Test
    flight.autopilot.on_attitude_target(0.0, mask, LEVEL, 0.6)
    # Assert
    assert flight.autopilot.setpoints_received == 0 and flight.autopilot.setpoints_ignored == 1


def test_that_a_non_unit_quaternion_is_rejected() -> None:
    # Fixture
    flight = Flight()
    flight.command(176, 1, GUIDED_NOGPS)
    # Test: |q| = 1.01 (ArduCopter wants 1 +- 1e-3).
    flight.autopilot.on_attitude_target(0.0, 7, (1.01, 0.0, 0.0, 0.0), 0.6)
    # Assert
    assert flight.autopilot.setpoints_received == 0


def test_that_thrust_is_a_climb_rate_by_default() -> None:
    # Fixture: armed in GUIDED_NOGPS, climbed to some height at 0.75 (0.5 * 2 * 2.5 m/s = 1.25 m/s).
    flight = Flight()
    flight.arm_in(GUIDED_NOGPS)
    flight.run(3.0, thrust=0.75)
    climbing = flight.state.velocity_m_s[2]
    # Test: 0.5 holds altitude.
    flight.run(2.0, thrust=0.5)
    z0 = flight.state.position_m[2]
    flight.run(2.0, thrust=0.5)
    # Assert
    # The climb-rate loop is proportional, so drag (0.03 N s/m on the 0.2 kg nano) leaves it
    # short by 0.03 * 1.25 / (0.2 * 3) = 0.06 m/s.
    assert climbing == pytest.approx(1.25 - 0.0625, abs=0.02)
    assert abs(flight.state.position_m[2] - z0) < 0.02
    assert abs(flight.state.velocity_m_s[2]) < 0.02


def test_that_guid_options_bit_3_makes_thrust_thrust() -> None:
    # Fixture
    flight = Flight()
    assert flight.autopilot.set_param("GUID_OPTIONS", 8.0)
    flight.arm_in(GUIDED_NOGPS)
    hover = flight.profile.hover_thrust
    # Test: a little above hover thrust climbs and keeps accelerating (no climb-rate loop).
    flight.run(2.0, thrust=hover + 0.05)
    v1 = flight.state.velocity_m_s[2]
    flight.run(1.0, thrust=hover + 0.05)
    # Assert
    assert flight.state.velocity_m_s[2] > v1 > 0.2


def test_that_guid_timeout_levels_holds_altitude_and_stays_armed() -> None:
    # Fixture: climb, then stop sending.
    flight = Flight()
    flight.arm_in(GUIDED_NOGPS)
    flight.run(2.0, thrust=0.7)
    # Test
    flight.run(8.0, thrust=None)
    # Assert: after GUID_TIMEOUT (3 s) it holds zero climb, armed, no failsafe.
    assert flight.autopilot.armed
    assert abs(flight.state.velocity_m_s[2]) < 0.05
    assert flight.state.position_m[2] > 0.5
    assert any("GUID_TIMEOUT" in text for _, text in flight.autopilot.events)


def test_that_land_descends_at_land_speed_and_disarms_on_touchdown() -> None:
    # Fixture
    flight = Flight()
    flight.arm_in(GUIDED_NOGPS)
    flight.run(2.0, thrust=0.8)
    # Test
    assert flight.command(176, 1, LAND) == MAV_RESULT["ACCEPTED"]
    flight.run(2.0)
    sinking = flight.state.velocity_m_s[2]
    flight.run(30.0)
    # Assert: LAND_SPEED 50 cm/s, then disarmed on the ground.
    assert sinking == pytest.approx(-0.5, abs=0.05)
    assert not flight.autopilot.armed
    assert flight.state.on_ground


def test_that_arming_fails_until_the_estimator_is_ready() -> None:
    # Fixture: the EKF takes 5 s to converge.
    flight = Flight(estimator_ready_s=5.0)
    flight.command(176, 1, GUIDED_NOGPS)
    # Test
    early = flight.command(400, 1)
    flight.run(5.05)
    late = flight.command(400, 1)
    # Assert: FAILED with a PreArm reason, then ACCEPTED.
    assert early == MAV_RESULT["FAILED"]
    assert any(text.startswith("PreArm") for _, text in flight.autopilot.statustexts)
    assert late == MAV_RESULT["ACCEPTED"]


def test_that_an_idle_armed_vehicle_disarms_after_disarm_delay() -> None:
    # Fixture
    flight = Flight()
    flight.arm_in(GUIDED)
    # Test: armed on the ground, nothing asked of it.
    flight.run(9.5)
    still = flight.autopilot.armed
    flight.run(1.0)
    # Assert: DISARM_DELAY is 10 s.
    assert still and not flight.autopilot.armed


def test_that_nav_takeoff_in_guided_climbs_to_the_altitude_and_holds() -> None:
    # Fixture
    flight = Flight()
    flight.arm_in(GUIDED)
    # Test
    assert flight.command(22, 0, 0, 0, 0, 0, 0, 1.5) == MAV_RESULT["ACCEPTED"]
    flight.run(12.0)
    # Assert
    assert flight.state.position_m[2] == pytest.approx(1.5, abs=0.1)
    assert math.isclose(flight.state.velocity_m_s[2], 0.0, abs_tol=0.05)
