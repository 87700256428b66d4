"""Faults of the emulated airframe: a payload attached in flight, a gust, one weak motor.

Unit tests hold each against the physics it stands for (Newton's second law with
the airframe's linear drag, in closed form); lockstep flights of the hover mission
over real loopback UDP fly through each.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from flight.files import load_vehicle
from flight.frames import euler_from_quaternion
from flight.mission import load_mission
from flight.offboard.result import SAMPLE_COLUMNS
from flight.runner import RunOptions, fly
from flight.vehicle import GRAVITY_M_S2
from sim_vehicle.dynamics import Quadrotor
from sim_vehicle.vehicle_faults import FaultSchedule, VehicleFaults
from sim_vehicle.vehicle_state import AttitudeSetpoint, RigidBodyState

NANO = load_vehicle("nano")
MISSIONS = Path(__file__).resolve().parents[2] / "missions"
LEVEL = (1.0, 0.0, 0.0, 0.0)


def hovering(z_m: float = 5.0) -> RigidBodyState:
    """The nano level and at rest in the air, its rotors at hover thrust."""
    f = NANO.mass_kg * GRAVITY_M_S2 / 4.0
    return RigidBodyState((0.0, 0.0, z_m), (0.0, 0.0, 0.0), LEVEL, (0.0, 0.0, 0.0), (f, f, f, f), False)


def hover_setpoint() -> AttitudeSetpoint:
    return AttitudeSetpoint(LEVEL, NANO.normalized_thrust(NANO.mass_kg * GRAVITY_M_S2))


def drag_velocity(v0: float, force_n: float, mass_kg: float, drag: float, t: float) -> float:
    """Velocity after ``t`` s under a constant net force (N) and linear drag (N s/m), closed form."""
    v_end = force_n / drag
    return v_end + (v0 - v_end) * math.exp(-drag * t / mass_kg)


def test_that_splitting_an_advance_gives_exactly_the_same_state() -> None:
    # Fixture: the schedule relies on it when it splits a tick at a fault's instant
    quad_a, quad_b = Quadrotor(NANO), Quadrotor(NANO)
    sp = AttitudeSetpoint((0.99, 0.05, -0.03, 0.1), 0.6)

    # Test
    whole = quad_a.advance_steps(hovering(), sp, 10)
    part = quad_b.advance_steps(hovering(), sp, 3)
    part = quad_b.advance_steps(part, sp, 7)

    # Assert
    assert part == whole


def test_that_a_payload_at_hover_thrust_sinks_by_the_weight_added() -> None:
    # Fixture: 25 % of the mass attached at 0.5 s, the rotors still at the old hover thrust
    payload = 0.25 * NANO.mass_kg
    quad = Quadrotor(NANO)
    schedule = FaultSchedule(VehicleFaults(payloads=((0.5, payload),)), quad)
    sp = hover_setpoint()

    # Test
    before = schedule.advance(hovering(), sp, 0, 500)
    after = schedule.advance(before, sp, 500, 100)

    # Assert: still at rest before; after, dv/dt = (T - (m + dm) g - D v) / (m + dm)
    assert abs(before.velocity_m_s[2]) < 1e-6
    mass = NANO.mass_kg + payload
    net = before.total_thrust_n - mass * GRAVITY_M_S2
    expected = drag_velocity(before.velocity_m_s[2], net, mass, NANO.drag_coefficient_n_s_m[2], 0.1)
    assert after.velocity_m_s[2] == pytest.approx(expected, rel=0.01)
    assert expected / 0.1 == pytest.approx(-GRAVITY_M_S2 * payload / mass, rel=0.01)  # -1.96 m/s^2
    assert schedule.counts.payloads_attached == 1


def test_that_a_payload_takes_effect_at_the_physics_step_of_its_instant() -> None:
    # Fixture: 1 kHz physics, attached at 1.0025 s: between ticks, and between steps
    schedule = FaultSchedule(VehicleFaults(payloads=((1.0025, 0.05),), gusts=((0.0, 0.002, 1.0, 0.0, 0.0),)),
                             Quadrotor(NANO))

    # Test / Assert
    assert schedule.load_at(1002) == (0.0, (0.0, 0.0, 0.0))
    assert schedule.load_at(1003) == (0.05, (0.0, 0.0, 0.0))
    assert schedule.load_at(0) == (0.0, (1.0, 0.0, 0.0))
    assert schedule.load_at(1) == (0.0, (1.0, 0.0, 0.0))
    assert schedule.load_at(2) == (0.0, (0.0, 0.0, 0.0))


def test_that_a_gust_pushes_its_way_with_the_impulse_of_its_force() -> None:
    # Fixture: 0.2 N east for 0.5 s on the hovering nano (0.2 kg)
    force, duration = 0.2, 0.5
    quad = Quadrotor(NANO)
    schedule = FaultSchedule(VehicleFaults(gusts=((0.2, duration, force, 0.0, 0.0),)), quad)
    sp = hover_setpoint()

    # Test
    start = schedule.advance(hovering(), sp, 0, 200)
    end = schedule.advance(start, sp, 200, 500)
    later = schedule.advance(end, sp, 700, 100)

    # Assert: dv = F dt / m less what the drag takes (closed form within 0.5 %, F dt / m within 3 %)
    vx, vy, vz = end.velocity_m_s
    drag = NANO.drag_coefficient_n_s_m[0]
    assert vx == pytest.approx(drag_velocity(0.0, force, NANO.mass_kg, drag, duration), rel=0.005)
    assert vx == pytest.approx(force * duration / NANO.mass_kg, rel=0.03)
    assert abs(vy) < 1e-3 * vx and abs(vz) < 0.02
    assert end.position_m[0] > 0.1 and abs(end.position_m[1]) < 1e-3
    assert abs(start.velocity_m_s[0]) < 1e-9
    # After the gust only the drag acts: it slows down, no further push.
    assert later.velocity_m_s[0] == pytest.approx(drag_velocity(vx, 0.0, NANO.mass_kg, drag, 0.1), rel=0.005)
    assert schedule.counts.gust_steps == 500


def test_that_the_attitude_loop_holds_a_weak_motor_with_a_small_steady_tilt_and_yaw_error() -> None:
    # Fixture: front-left rotor (2) at 85 % of its thrust, level hover asked
    quad = Quadrotor(NANO, motor_scale=VehicleFaults(weak_motor=(2, 0.85)).motor_scale)
    sp = hover_setpoint()

    # Test
    state = quad.advance(hovering(50.0), sp, 3.0)
    settled = quad.advance(state, sp, 1.0)
    roll, pitch, yaw = (math.degrees(a) for a in euler_from_quaternion(settled.attitude))
    tilt = math.hypot(roll, pitch)

    # Assert: measured 0.98 deg of tilt (roll -0.69, pitch +0.69: towards the weak
    # rotor), -1.08 deg of yaw (the mixer gives yaw up first), 4.2 % less thrust
    # (the collective is cut to keep roll and pitch); held, not diverging
    assert 0.5 < tilt < 1.5
    assert roll < 0.0 < pitch
    assert -2.0 < yaw < -0.5
    assert max(abs(w) for w in settled.angular_velocity_rad_s) < 1e-3
    assert settled.attitude == pytest.approx(state.attitude, abs=1e-4)
    deficit = 1.0 - settled.total_thrust_n / (NANO.mass_kg * GRAVITY_M_S2)
    assert 0.02 < deficit < 0.06


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"payloads": ((-1.0, 0.1),)}, r"payloads\[0\]"),
        ({"payloads": ((1.0, 0.0),)}, r"payloads\[0\]"),
        ({"gusts": ((1.0, 0.0, 1.0, 0.0, 0.0),)}, r"gusts\[0\]"),
        ({"gusts": ((1.0, 1.0, math.inf, 0.0, 0.0),)}, r"gusts\[0\]"),
        ({"weak_motor": (4, 0.5)}, "weak_motor index"),
        ({"weak_motor": (1, 1.5)}, "weak_motor scale"),
    ],
)
def test_that_a_bad_vehicle_fault_is_refused_naming_its_field(fields: dict[str, Any], message: str) -> None:
    # Test / Assert
    with pytest.raises(ValueError, match=message):
        VehicleFaults(**fields)


# ----------------------------------------------------------------- lockstep flights


def fly_hover(tmp_path: Path, vehicle_faults: dict[str, Any]) -> tuple[dict[str, Any], np.ndarray]:
    """The hover mission (hover at 1.9 m for 30 s) with these faults, in lockstep over loopback UDP."""
    data = yaml.safe_load((MISSIONS / "hover.yaml").read_text(encoding="utf-8"))
    data["emulator"] = {"faults": {"vehicle": vehicle_faults}}
    path = tmp_path / "hover_faults.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    mission = load_mission(path)
    summary = fly(mission, RunOptions(lockstep=True, speed=None, run_dir=tmp_path / "run"))
    samples = np.genfromtxt(tmp_path / "run" / "samples.csv", delimiter=",", names=True)
    return summary, samples


def _column(samples: np.ndarray, name: str) -> np.ndarray:
    assert name in SAMPLE_COLUMNS
    return np.asarray(samples[name], dtype=float)


@pytest.mark.slow
def test_that_a_hover_takes_on_a_payload_of_a_quarter_of_its_mass_and_completes(tmp_path: Path) -> None:
    # Fixture / Test: 0.05 kg on the 0.2 kg nano at 5 s (during the climb)
    summary, samples = fly_hover(tmp_path, {"payloads": [[5.0, 0.05]]})

    # Assert
    assert summary["completed"], summary["events"]
    t, z, z_ref = (_column(samples, c) for c in ("t_s", "z_m", "z_des_m"))
    hold = (t > 15.0) & (t < 35.0)
    sag = float(np.mean(z_ref[hold] - z[hold]))
    # Measured: the seed's PD law (no integral) sags 22.3 cm in the hold under 25 % more
    # weight, the run's average z error 20.3 cm (fault-free: 0.14 cm); x and y unchanged.
    assert 0.18 < sag < 0.27, sag
    assert summary["position_error"]["average"][2] < 0.25
    assert max(summary["position_error"]["average"][:2]) < 0.002


@pytest.mark.slow
def test_that_a_hover_rides_out_a_gust_and_completes(tmp_path: Path) -> None:
    # Fixture / Test: 0.2 N east (a tenth of the weight) for 1 s in the hold
    summary, samples = fly_hover(tmp_path, {"gusts": [[15.0, 1.0, 0.2, 0.0, 0.0]]})

    # Assert
    assert summary["completed"], summary["events"]
    t, x = _column(samples, "t_s"), _column(samples, "x_m")
    window = (t > 15.0) & (t < 18.0)
    # Measured: pushed 10.7 cm east, back within 3.3 mm (the noise floor) by 25 s.
    assert 0.08 < float(np.max(x[window])) < 0.14
    assert float(np.max(np.abs(x[t > 25.0]))) < 0.01


@pytest.mark.slow
def test_that_a_hover_with_one_motor_at_85_percent_completes(tmp_path: Path) -> None:
    # Fixture / Test
    summary, _ = fly_hover(tmp_path, {"weak_motor": [2, 0.85]})

    # Assert
    assert summary["completed"], summary["events"]
    # Measured: average error 1.1 / 1.1 / 4.0 cm (fault-free 0.08 / 0.07 / 0.14 cm): the PD
    # law holds the steady tilt off as a lean and the 4 % thrust loss as a sag.
    x_avg, y_avg, z_avg = summary["position_error"]["average"]
    assert max(x_avg, y_avg) < 0.02 and z_avg < 0.05, summary["position_error"]


def test_that_an_attitude_error_holds_from_its_instant_until_the_next_and_tilts_what_is_reported() -> None:
    # Fixture
    from sim_vehicle.emulator import EmulatorConfig, VehicleSim

    errors = ((5.0, 0.0, -0.02), (1.0, 0.03, 0.0))  # given out of order
    sim = VehicleSim(EmulatorConfig(vehicle=load_vehicle("nano"), attitude_errors=errors))
    # Test / Assert: none before the first, each from its instant on
    assert sim.attitude_error(0.99) is None
    for t, expected in ((1.0, (0.03, 0.0)), (4.99, (0.03, 0.0)), (5.0, (0.0, -0.02)), (60.0, (0.0, -0.02))):
        error = sim.attitude_error(t)
        assert error is not None
        roll, pitch, yaw = euler_from_quaternion(error)
        assert (roll, pitch, yaw) == pytest.approx((*expected, 0.0), abs=1e-12), t
    # At t = 0 the vehicle reports the truth; the truth is level at rest
    assert sim.reported_attitude() == sim.state.attitude
    while sim.time_s < 1.0:
        sim.tick()
    roll, pitch, _ = euler_from_quaternion(sim.reported_attitude())
    assert (roll, pitch) == pytest.approx((0.03, 0.0), abs=1e-6)


def test_that_an_attitude_error_beyond_half_a_radian_is_refused() -> None:
    from sim_vehicle.emulator import EmulatorConfig, VehicleSim

    with pytest.raises(ValueError, match="attitude error"):
        VehicleSim(EmulatorConfig(vehicle=load_vehicle("nano"), attitude_errors=((0.0, 0.6, 0.0),)))
