"""The emulator's control delay (``EmulatorConfig.control_delay_s``): the attitude asked for acts
whole ticks late; the thrust with it, or at once (``thrust_delayed=False``, PX4's model)."""

from __future__ import annotations

from typing import Any

import pytest

from flight.files import load_vehicle
from flight.frames import euler_from_quaternion, quaternion_from_euler
from sim_vehicle.emulator import EmulatorConfig, VehicleSim
from sim_vehicle.vehicle_state import AttitudeSetpoint, RigidBodyState


def _applied(thrust_delayed: bool, ticks: int = 8) -> list[AttitudeSetpoint | None]:
    """What the physics is given at each tick when the autopilot asks, at tick k, for roll 0.01 k
    and thrust 0.1 + 0.01 k, through a 30 ms delay (three 10 ms ticks)."""
    sim = VehicleSim(EmulatorConfig(vehicle=load_vehicle("nano"), control_delay_s=0.03, thrust_delayed=thrust_delayed))
    asked = iter(AttitudeSetpoint(quaternion_from_euler(0.01 * k, 0.0, 0.0), 0.1 + 0.01 * k) for k in range(ticks))
    applied: list[AttitudeSetpoint | None] = []

    def control(time_s: float, state: RigidBodyState) -> AttitudeSetpoint:
        return next(asked)

    class Physics:  # records what it is given, moves nothing
        def advance_steps(self, state: RigidBodyState, setpoint: AttitudeSetpoint | None, *args: Any) -> RigidBodyState:
            applied.append(setpoint)
            return state

    sim.autopilot.control = control  # type: ignore[method-assign]
    sim.quad = Physics()  # type: ignore[assignment]
    for _ in range(ticks):
        sim.tick()
    return applied


@pytest.mark.parametrize("thrust_delayed", [True, False])
def test_that_the_attitude_acts_three_ticks_late_and_the_thrust_as_configured(thrust_delayed: bool) -> None:
    # Test
    applied = _applied(thrust_delayed)
    # Assert: nothing for the first three ticks, then tick k flies the roll asked at k - 3
    assert applied[:3] == [None, None, None]
    for k, setpoint in enumerate(applied[3:], start=3):
        assert setpoint is not None
        assert euler_from_quaternion(setpoint.attitude)[0] == pytest.approx(0.01 * (k - 3), abs=1e-12), k
        assert setpoint.thrust == pytest.approx(0.1 + 0.01 * (k - 3 if thrust_delayed else k), abs=1e-12), k
