"""ArduPilot SITL's sensor smoothing: transparent in flight, a creep on the floor."""

from __future__ import annotations

import pytest

from sim_vehicle.smoothing import SensorSmoothing
from sim_vehicle.vehicle_state import RigidBodyState

DT = 0.01


def state(z: float, vz: float, on_ground: bool = False) -> RigidBodyState:
    return RigidBodyState((0.0, 0.0, z), (0.0, 0.0, vz), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0,) * 4, on_ground)


def test_that_a_smoothing_started_on_the_state_follows_an_accelerating_vehicle_exactly() -> None:
    # Fixture: 2 m/s^2 upward from 1 m at rest
    smoothing = SensorSmoothing(0.1, state(1.0, 0.0))

    # Test
    for k in range(1, 301):
        t = k * DT
        physics = state(1.0 + t * t, 2.0 * t)
        smoothing.advance(DT, physics)

    # Assert: the physics' acceleration feeds it forward: nothing to smooth
    assert smoothing.position_m[2] == pytest.approx(physics.position_m[2], abs=1e-9)
    assert smoothing.velocity_m_s[2] == pytest.approx(physics.velocity_m_s[2], abs=1e-9)


def test_that_a_vehicle_held_on_the_floor_while_its_climb_rate_grows_is_seen_to_creep_then_to_join_it() -> None:
    # Fixture: held at z = 0 while the climb rate grows at 2.07 m/s^2 to 1.2 m/s (0.58 s, as
    # ArduCopter SITL's dataflash log shows), then free at that speed
    smoothing = SensorSmoothing(0.1, state(0.0, 0.0, on_ground=True))
    held_steps = 58
    for k in range(1, held_steps + 1):
        smoothing.advance(DT, state(0.0, 2.07 * k * DT, on_ground=True))
    crept = smoothing.position_m[2]

    # Test
    z, vz = 0.0, 2.07 * held_steps * DT
    for _ in range(60):
        z += vz * DT
        smoothing.advance(DT, state(z, vz))

    # Assert: it crept towards the climb rate times 0.1 s (SIM.Alt 0.12 m at the release), and
    # 0.6 s after the release it has joined the physics (SIM.Alt had, within its centimetre)
    assert 0.10 < crept < 0.13
    assert smoothing.position_m[2] == pytest.approx(z, abs=0.01)
    assert smoothing.velocity_m_s[2] == pytest.approx(vz, abs=0.05)


def test_that_a_time_constant_that_is_not_positive_is_refused() -> None:
    with pytest.raises(ValueError, match="time constant"):
        SensorSmoothing(0.0, state(0.0, 0.0))
