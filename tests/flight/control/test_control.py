"""The seed's PD position law, eqs. (2), (3), (7), against hand-computed numbers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from flight.control.controllers import (
    SEED_HARDWARE_GAINS,
    SEED_SIMULATION_GAINS,
    AttitudeCommand,
    AttitudeLead,
    Gains,
    GeometricController,
    IntegralGains,
    PDController,
)
from flight.control.estimation import EstimatedState
from flight.frames import quaternion_from_euler, rotate_vector
from flight.trajectory.piecewise import Setpoint
from tests.strategies import angles_rad, finite_vectors

G = 9.81
MASS = 0.2  # the nano profile's mass, kg
DEG = math.pi / 180.0


def state(position=(0.0, 0.0, 1.0), velocity=(0.0, 0.0, 0.0), yaw_rad=0.0) -> EstimatedState:
    return EstimatedState(
        time_s=0.0,
        position_m=position,
        velocity_m_s=velocity,
        attitude=quaternion_from_euler(0.0, 0.0, yaw_rad),
        yaw_rad=yaw_rad,
        age_s=0.0,
    )


def setpoint(position=(0.0, 0.0, 1.0), velocity=(0.0, 0.0, 0.0), acceleration=(0.0, 0.0, 0.0), yaw_rad=0.0) -> Setpoint:
    return Setpoint(position, velocity, acceleration, yaw_rad, 0.0)


def controller(gains: Gains = SEED_HARDWARE_GAINS, *, max_tilt_rad: float = 1.2, max_thrust_n: float = 10.0) -> PDController:
    return PDController(gains, mass_kg=MASS, max_thrust_n=max_thrust_n, max_tilt_rad=max_tilt_rad)


# A worked state (kp = 11, kd = 6 on every axis):
#   x_des - x = (0.1, -0.2, 0.05) m, v_des - v = (0.2, 0.1, -0.1) m/s, a_des = (0.5, 0, 0.2) m/s^2
#   a_c,x = 0.5 + 6 * 0.2    + 11 * 0.1    =  2.8
#   a_c,y = 0.0 + 6 * 0.1    + 11 * (-0.2) = -1.6
#   a_c,z = 0.2 + 6 * (-0.1) + 11 * 0.05   =  0.15
WORKED_STATE = {"position": (1.0, 2.0, 1.0), "velocity": (0.1, -0.1, 0.3)}
WORKED_SETPOINT = {"position": (1.1, 1.8, 1.05), "velocity": (0.3, 0.0, 0.2), "acceleration": (0.5, 0.0, 0.2)}


def test_that_eq_2_gives_the_hand_computed_commanded_acceleration() -> None:
    # Fixture
    pd = controller()

    # Test
    a_c = pd.commanded_acceleration(state(**WORKED_STATE), setpoint(**WORKED_SETPOINT))

    # Assert
    assert a_c == pytest.approx((2.8, -1.6, 0.15))


def test_that_eq_2_uses_each_axis_gain_separately() -> None:
    # Fixture: simulation gains kp = (22, 22, 200), kd = (10, 10, 50); unit errors on every axis
    pd = controller(SEED_SIMULATION_GAINS)
    s = state(position=(0.0, 0.0, 0.0), velocity=(0.0, 0.0, 0.0))
    r = setpoint(position=(1.0, 1.0, 1.0), velocity=(1.0, -1.0, 1.0), acceleration=(0.0, 0.0, 0.0))

    # Test
    a_c = pd.commanded_acceleration(s, r)

    # Assert: 22 + 10, 22 - 10, 200 + 50
    assert a_c == pytest.approx((32.0, 12.0, 250.0))


def test_that_the_worked_state_at_zero_yaw_gives_eqs_3_and_7_by_hand() -> None:
    # Fixture: psi = 0, so phi = -a_c,y / g and theta = a_c,x / g
    pd = controller()

    # Test
    cmd = pd.update(state(**WORKED_STATE, yaw_rad=0.0), setpoint(**WORKED_SETPOINT, yaw_rad=0.0))

    # Assert
    assert cmd.thrust_n == pytest.approx(0.2 * (9.81 + 0.15))  # 1.992 N
    assert cmd.roll_rad == pytest.approx(1.6 / 9.81)  # 0.16310
    assert cmd.pitch_rad == pytest.approx(2.8 / 9.81)  # 0.28542
    assert cmd.saturated is False


def test_that_the_worked_state_at_30_degrees_yaw_gives_eq_7_by_hand() -> None:
    # Fixture: psi = 30 deg, sin = 0.5, cos = 0.8660254
    #   phi   = (2.8 * 0.5 - (-1.6) * 0.8660254) / 9.81 = 2.7856406 / 9.81 = 0.2839593
    #   theta = (2.8 * 0.8660254 + (-1.6) * 0.5) / 9.81 = 1.6248711 / 9.81 = 0.1656342
    pd = controller()

    # Test
    cmd = pd.update(state(**WORKED_STATE, yaw_rad=30.0 * DEG), setpoint(**WORKED_SETPOINT, yaw_rad=0.0))

    # Assert
    assert cmd.roll_rad == pytest.approx(0.2839593, abs=1e-7)
    assert cmd.pitch_rad == pytest.approx(0.1656342, abs=1e-7)
    assert cmd.thrust_n == pytest.approx(1.992)


def test_that_eq_7_uses_the_measured_yaw_not_the_setpoint_yaw() -> None:
    # Fixture: pure +x error of 0.1 m (a_c,x = 1.1), vehicle at psi = 90 deg, setpoint yaw 0
    #   phi = 1.1 * sin 90 / g = 0.1121305, theta = 1.1 * cos 90 / g = 0
    pd = controller()
    s = state(position=(0.0, 0.0, 1.0), yaw_rad=90.0 * DEG)
    r = setpoint(position=(0.1, 0.0, 1.0), yaw_rad=0.0)

    # Test
    cmd = pd.update(s, r)

    # Assert
    assert cmd.roll_rad == pytest.approx(1.1 / 9.81)
    assert cmd.pitch_rad == pytest.approx(0.0, abs=1e-12)
    assert cmd.yaw_rad == 0.0


@pytest.mark.parametrize("yaw_setpoint_rad", [0.0, 0.3, -2.5, math.pi / 2])
def test_that_hover_gives_m_g_level_attitude_and_the_setpoint_yaw(yaw_setpoint_rad: float) -> None:
    # Fixture: on the setpoint, at rest, no feed-forward, vehicle yawed 40 deg
    pd = controller()
    s = state(position=(0.5, -0.5, 1.9), yaw_rad=40.0 * DEG)
    r = setpoint(position=(0.5, -0.5, 1.9), yaw_rad=yaw_setpoint_rad)

    # Test
    cmd = pd.update(s, r)

    # Assert: F = m g = 0.2 * 9.81 = 1.962 N
    assert cmd == AttitudeCommand(thrust_n=pytest.approx(1.962), roll_rad=0.0, pitch_rad=0.0, yaw_rad=yaw_setpoint_rad, saturated=False)


def test_that_roll_and_pitch_are_clamped_to_the_tilt_limit_and_flagged() -> None:
    # Fixture: 1 m error in x and -1 m in y at psi = 0: raw theta = 11 / g = 1.12, raw phi = 1.12
    pd = controller(max_tilt_rad=35.0 * DEG)
    s = state(position=(0.0, 0.0, 1.0))
    r = setpoint(position=(1.0, -1.0, 1.0))

    # Test
    cmd = pd.update(s, r)

    # Assert
    assert cmd.roll_rad == pytest.approx(35.0 * DEG)
    assert cmd.pitch_rad == pytest.approx(35.0 * DEG)
    assert cmd.saturated is True
    assert cmd.thrust_n == pytest.approx(1.962)


def test_that_a_negative_tilt_is_clamped_to_minus_the_limit() -> None:
    # Fixture: -1 m error in x at psi = 0: raw theta = -11 / g
    pd = controller(max_tilt_rad=0.5)

    # Test
    cmd = pd.update(state(position=(0.0, 0.0, 1.0)), setpoint(position=(-1.0, 0.0, 1.0)))

    # Assert
    assert cmd.pitch_rad == -0.5
    assert cmd.roll_rad == pytest.approx(0.0, abs=1e-12)
    assert cmd.saturated is True


def test_that_thrust_is_clamped_to_the_maximum_and_flagged() -> None:
    # Fixture: 2 m below the setpoint: a_c,z = 22, F = 0.2 * 31.81 = 6.362 N > 4.9 N
    pd = controller(max_thrust_n=4.9)

    # Test
    cmd = pd.update(state(position=(0.0, 0.0, 0.0)), setpoint(position=(0.0, 0.0, 2.0)))

    # Assert
    assert cmd.thrust_n == 4.9
    assert cmd.saturated is True


def test_that_thrust_never_goes_negative_and_is_flagged() -> None:
    # Fixture: 1 m above the setpoint and rising at 1 m/s: a_c,z = -11 - 6 = -17 < -g
    pd = controller()

    # Test
    cmd = pd.update(state(position=(0.0, 0.0, 2.0), velocity=(0.0, 0.0, 1.0)), setpoint(position=(0.0, 0.0, 1.0)))

    # Assert
    assert cmd.thrust_n == 0.0
    assert cmd.saturated is True


def test_that_a_command_just_inside_every_limit_is_not_flagged() -> None:
    # Fixture: raw theta = 11 * 0.05 / g = 0.0561 < 0.06; thrust 1.962 + 0.2 * 11 * 0.1 = 2.182 < 2.2
    pd = controller(max_tilt_rad=0.06, max_thrust_n=2.2)

    # Test
    cmd = pd.update(state(position=(0.0, 0.0, 1.0)), setpoint(position=(0.05, 0.0, 1.1)))

    # Assert
    assert cmd.pitch_rad == pytest.approx(0.55 / 9.81)
    assert cmd.thrust_n == pytest.approx(2.182)
    assert cmd.saturated is False


def test_that_the_seed_gain_presets_are_table_iii() -> None:
    # Fixture / Test / Assert: Table III of the seed report
    assert SEED_HARDWARE_GAINS == Gains(kp=(11.0, 11.0, 11.0), kd=(6.0, 6.0, 6.0))
    assert SEED_SIMULATION_GAINS == Gains(kp=(22.0, 22.0, 200.0), kd=(10.0, 10.0, 50.0))


@pytest.mark.parametrize(
    ("mass_kg", "max_thrust_n", "max_tilt_rad"),
    [(0.0, 5.0, 0.5), (-1.0, 5.0, 0.5), (0.2, 0.0, 0.5), (0.2, 5.0, 0.0), (0.2, 5.0, math.pi / 2)],
)
def test_that_the_controller_refuses_nonsense_parameters(mass_kg: float, max_thrust_n: float, max_tilt_rad: float) -> None:
    # Fixture / Test / Assert
    with pytest.raises(ValueError, match="max tilt"):
        PDController(SEED_HARDWARE_GAINS, mass_kg=mass_kg, max_thrust_n=max_thrust_n, max_tilt_rad=max_tilt_rad)


@given(finite_vectors(0.5), finite_vectors(0.5), angles_rad())
def test_that_eq_7_inverts_the_linearized_eq_6(
    position_error: tuple[float, float, float], velocity_error: tuple[float, float, float], psi: float
) -> None:
    # Fixture: errors of at most 0.5 m and 0.5 m/s give |a_c| <= 8.5 per axis, so the tilt
    # stays below 12.1 / g = 1.23 rad and thrust above zero: no clamp bites
    pd = controller(max_tilt_rad=1.5, max_thrust_n=1e3)
    s = state(position=(0.0, 0.0, 1.0), yaw_rad=psi)
    r = setpoint(position=tuple(p + q for p, q in zip((0.0, 0.0, 1.0), position_error)), velocity=velocity_error)
    a_c = pd.commanded_acceleration(s, r)

    # Test
    cmd = pd.update(s, r)

    # Assert: eq. (6), a_x = g (theta cos psi + phi sin psi), a_y = g (theta sin psi - phi cos psi)
    ax = G * (cmd.pitch_rad * math.cos(psi) + cmd.roll_rad * math.sin(psi))
    ay = G * (cmd.pitch_rad * math.sin(psi) - cmd.roll_rad * math.cos(psi))
    assert ax == pytest.approx(a_c[0], abs=1e-9)
    assert ay == pytest.approx(a_c[1], abs=1e-9)
    assert cmd.thrust_n == pytest.approx(MASS * (G + a_c[2]), abs=1e-9)


@given(st.floats(-0.3, 0.3), st.floats(-0.3, 0.3), angles_rad())
def test_that_small_commands_produce_the_commanded_acceleration_through_eq_4(
    ax: float, ay: float, psi: float
) -> None:
    # Fixture: a pure feed-forward acceleration (zero error), small enough for the linearization
    pd = controller()
    s = state(yaw_rad=psi)
    r = setpoint(acceleration=(ax, ay, 0.0))

    # Test
    cmd = pd.update(s, r)

    # Assert: the exact eq. (4), [0, 0, -g] + R [0, 0, F / m], with R from the commanded
    # Euler angles at the measured yaw, matches a_c to second order in the tilt (< 0.03 g^-1)
    body_z = rotate_vector(quaternion_from_euler(cmd.roll_rad, cmd.pitch_rad, psi), (0.0, 0.0, 1.0))
    accel = np.array(body_z) * cmd.thrust_n / MASS - np.array((0.0, 0.0, G))
    np.testing.assert_allclose(accel, (ax, ay, 0.0), atol=0.01)


@given(finite_vectors(50.0), finite_vectors(50.0), angles_rad())
def test_that_commands_always_respect_the_limits(
    position_error: tuple[float, float, float], velocity_error: tuple[float, float, float], psi: float
) -> None:
    # Fixture
    pd = controller(max_tilt_rad=35.0 * DEG, max_thrust_n=4.9)
    s = state(yaw_rad=psi)
    r = setpoint(position=position_error, velocity=velocity_error)

    # Test
    cmd = pd.update(s, r)

    # Assert
    assert abs(cmd.roll_rad) <= 35.0 * DEG
    assert abs(cmd.pitch_rad) <= 35.0 * DEG
    assert 0.0 <= cmd.thrust_n <= 4.9


# --------------------------------------------------------------- geometric controller


def _geometric(**kwargs: object) -> GeometricController:
    return GeometricController(
        SEED_HARDWARE_GAINS, mass_kg=0.2, max_thrust_n=4.9, max_tilt_rad=math.radians(35),
        integral=kwargs.get("integral", IntegralGains(ki=(0.0, 0.0, 0.0))),  # type: ignore[arg-type]
    )


def test_that_the_geometric_controller_hovers_on_m_g_level_with_the_setpoint_yaw() -> None:
    # Fixture
    controller = _geometric()
    # Test
    command = controller.update(state(), setpoint(yaw_rad=0.7))
    # Assert
    assert command.thrust_n == pytest.approx(0.2 * 9.81)
    assert command.roll_rad == pytest.approx(0.0, abs=1e-12)
    assert command.pitch_rad == pytest.approx(0.0, abs=1e-12)
    assert command.yaw_rad == pytest.approx(0.7)


@given(ax=st.floats(-5, 5), ay=st.floats(-5, 5), az=st.floats(-3, 3), yaw=st.floats(-3.1, 3.1))
def test_that_the_geometric_controller_realises_the_commanded_acceleration_exactly(ax: float, ay: float, az: float, yaw: float) -> None:
    # Fixture: a feed-forward acceleration only (zero errors), within the tilt limit.
    controller = _geometric()
    horizontal = math.hypot(ax, ay)
    if horizontal > (9.81 + az) * math.tan(math.radians(34)):
        return
    # Test
    command = controller.update(state(), setpoint(acceleration=(ax, ay, az), yaw_rad=yaw))
    # Assert: thrust |f| along the commanded body z axis, minus gravity, gives back a_c
    # (the seed's eq. (4) without the small-angle approximation of eq. (6)).
    q = quaternion_from_euler(command.roll_rad, command.pitch_rad, command.yaw_rad)
    thrust = 0.2 * math.sqrt(ax * ax + ay * ay + (9.81 + az) ** 2)
    realised = rotate_vector(q, (0.0, 0.0, thrust / 0.2))
    assert realised[0] == pytest.approx(ax, abs=1e-9)
    assert realised[1] == pytest.approx(ay, abs=1e-9)
    assert realised[2] - 9.81 == pytest.approx(az, abs=1e-9)
    assert command.yaw_rad == pytest.approx(math.remainder(yaw, 2 * math.pi), abs=1e-9)


def test_that_the_geometric_controller_limits_tilt_but_keeps_the_vertical_thrust() -> None:
    # Fixture: an impossible 20 m/s^2 sideways request.
    controller = _geometric()
    # Test
    command = controller.update(state(), setpoint(acceleration=(20.0, 0.0, 0.0)))
    # Assert
    q = quaternion_from_euler(command.roll_rad, command.pitch_rad, command.yaw_rad)
    body_z = rotate_vector(q, (0.0, 0.0, 1.0))
    assert math.degrees(math.acos(body_z[2])) == pytest.approx(35.0, abs=1e-6)
    assert command.saturated
    # The measured attitude is level, so the thrust projected on it is exactly m g.
    assert command.thrust_n == pytest.approx(0.2 * 9.81)


def test_that_the_integral_builds_up_against_a_steady_error_and_is_clamped() -> None:
    # Fixture: a steady 10 cm sag, integrated at 100 Hz for 20 s.
    controller = _geometric(integral=IntegralGains(ki=(0.0, 0.0, 4.0), limit_m_s2=2.0))
    below = (0.0, 0.0, 0.9)
    # Test
    for k in range(101):
        controller.update(EstimatedState(k * 0.01, below, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), 0.0, 0.0), setpoint())
    after_1s = controller.integral_m_s2[2]
    for k in range(101, 2001):
        controller.update(EstimatedState(k * 0.01, below, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), 0.0, 0.0), setpoint())
    # Assert: ki * integral(0.1 m dt) over 1 s = 0.4 m/s^2; the clamp stops it at 2 m/s^2.
    assert after_1s == pytest.approx(0.4, rel=1e-6)
    assert controller.integral_m_s2[2] == pytest.approx(2.0)
    controller.reset()
    assert controller.integral_m_s2 == (0.0, 0.0, 0.0)


@pytest.mark.parametrize("kind", ["pd", "geometric"])
def test_that_bias_compensation_cancels_the_learned_bias_and_is_off_by_default(kind: str) -> None:
    # Fixture: a hovering vehicle whose estimator learned 0.5 m/s^2 up (it climbs on hover thrust) and drag
    import dataclasses

    biased = dataclasses.replace(state(), bias_m_s2=(-0.3, 0.2, 0.5))
    limits = {"mass_kg": MASS, "max_thrust_n": 10.0, "max_tilt_rad": 1.2}
    make = (lambda on: PDController(SEED_HARDWARE_GAINS, bias_compensation=on, **limits)) if kind == "pd" else (
        lambda on: GeometricController(SEED_HARDWARE_GAINS, integral=IntegralGains(ki=(0.0, 0.0, 0.0)),
                                       bias_compensation=on, **limits))
    # Test
    plain = make(False).commanded_acceleration(biased, setpoint())
    compensated = make(True).commanded_acceleration(biased, setpoint())
    thrust = make(True).update(biased, setpoint()).thrust_n
    # Assert: the seed's law ignores the bias; compensation subtracts it, axis by axis
    assert plain == pytest.approx((0.0, 0.0, 0.0))
    assert compensated == pytest.approx((0.3, -0.2, -0.5))
    assert thrust == pytest.approx(MASS * (G - 0.5))  # level: the vertical part is all the measured body z sees


@pytest.mark.parametrize("kind", ["pd", "geometric"])
def test_that_drag_compensation_asks_for_the_drag_at_the_reference_velocity_and_is_off_by_default(kind: str) -> None:
    # Fixture: on the reference, flying at (1, -2, 0.5) m/s; drag per unit mass 0.5 / 1.0 / 0.2 1/s
    import dataclasses

    moving = dataclasses.replace(state(), velocity_m_s=(1.0, -2.0, 0.5))
    reference = dataclasses.replace(setpoint(), velocity_m_s=(1.0, -2.0, 0.5))
    limits = {"mass_kg": MASS, "max_thrust_n": 10.0, "max_tilt_rad": 1.2}
    drag = (0.5, 1.0, 0.2)

    def make(d: tuple[float, float, float] | None) -> PDController | GeometricController:
        extra = {} if d is None else {"drag_1_s": d}
        if kind == "pd":
            return PDController(SEED_HARDWARE_GAINS, **extra, **limits)  # type: ignore[arg-type]
        return GeometricController(SEED_HARDWARE_GAINS, integral=IntegralGains(ki=(0.0, 0.0, 0.0)), **extra, **limits)  # type: ignore[arg-type]

    # Test
    plain = make(None).commanded_acceleration(moving, reference)
    compensated = make(drag).commanded_acceleration(moving, reference)
    # Assert: the seed's law asks for nothing on the reference; compensation for drag x v_d, axis by axis
    assert plain == pytest.approx((0.0, 0.0, 0.0))
    assert compensated == pytest.approx((0.5, -2.0, 0.1))
    assert make(None).drag_1_s == (0.0, 0.0, 0.0)


# --- the attitude lead ---------------------------------------------------------------------------


def test_that_the_lead_passes_a_steady_command_and_multiplies_a_step_by_tau_over_alpha() -> None:
    # Fixture: PX4's 0.25 s angle loop led to 0.05 s, at the control loop's 10 ms
    lead = AttitudeLead(0.25, 0.05)
    # Test
    steady = [lead.apply(0.01 * i, 1.0, -2.0) for i in range(5)]
    step = lead.apply(0.05, 2.0, -2.0)
    # Assert: nothing added to a command that holds; at a step of 1 in x, the low-pass moved
    # k = 1 - exp(-0.01 / 0.05) of the way, and the rest comes back tau / alpha - 1 = 4 times over
    assert steady == [pytest.approx((1.0, -2.0))] * 5
    k = 1.0 - math.exp(-0.2)
    assert step == pytest.approx((2.0 + 4.0 * (1.0 - k), -2.0))


def test_that_a_first_order_loop_behind_the_lead_follows_a_step_as_a_loop_alpha_fast() -> None:
    # Fixture: the lead at 1 kHz in front of an exact first-order loop of tau = 0.25 s
    tau, alpha, dt = 0.25, 0.05, 0.001
    lead = AttitudeLead(tau, alpha)
    lead.apply(0.0, 0.0, 0.0)
    flown, times, out = 0.0, [], []
    decay = math.exp(-dt / tau)
    # Test: a unit step at t = 0+, held for 0.3 s
    for i in range(1, 301):
        command, _ = lead.apply(i * dt, 1.0, 0.0)
        flown = command + (flown - command) * decay  # the loop, exactly, over a step of constant input
        times.append(i * dt)
        out.append(flown)
    # Assert: 1 - exp(-t / alpha) (to the discretization's 2 %), not the loop's own 1 - exp(-t / tau)
    expected = 1.0 - np.exp(-np.array(times) / alpha)
    assert np.max(np.abs(np.array(out) - expected)) < 0.02
    assert out[49] == pytest.approx(1.0 - math.exp(-1.0), abs=0.02)  # one alpha in: 63 %, the loop alone 18 %


def test_that_a_second_lead_at_the_same_time_uses_the_same_history_and_a_gap_starts_afresh() -> None:
    # Fixture
    lead = AttitudeLead(0.25)
    for i in range(10):
        lead.apply(0.01 * i, 0.0, 0.0)
    twin = AttitudeLead(0.25)
    for i in range(10):
        twin.apply(0.01 * i, 0.0, 0.0)
    # Test: a command, then another at the same instant (the loop's second controller call of a tick)
    lead.apply(0.1, 5.0, 5.0)
    again = lead.apply(0.1, 1.0, 0.0)
    # Assert: the second call leads its own command from the history before the tick, as the twin does
    assert again == pytest.approx(twin.apply(0.1, 1.0, 0.0))
    # Test / Assert: 0.2 s later (a stall) the command passes as it is, and leads from there
    assert lead.apply(0.3, 3.0, 4.0) == (3.0, 4.0)
    assert lead.apply(0.31, 3.0, 4.0) == pytest.approx((3.0, 4.0))
    lead.reset()
    assert lead.apply(0.32, -1.0, 0.0) == (-1.0, 0.0)


@pytest.mark.parametrize(("tau", "alpha"), [(0.05, 0.05), (0.04, 0.05), (0.25, 0.0), (0.25, -0.1), (math.inf, 0.05), (math.nan, 0.05)])
def test_that_the_lead_refuses_a_loop_no_slower_than_the_response_asked(tau: float, alpha: float) -> None:
    with pytest.raises(ValueError, match="attitude lead"):
        AttitudeLead(tau, alpha)


@pytest.mark.parametrize("kind", ["pd", "geometric"])
def test_that_the_lead_turns_roll_and_pitch_but_not_the_pd_thrust_and_is_off_by_default(kind: str) -> None:
    # Fixture: level hover, then a position error appears (2 cm east): a step of the commanded x
    import dataclasses

    limits = {"mass_kg": MASS, "max_thrust_n": 10.0, "max_tilt_rad": 1.2}

    def make(lead_s: float) -> PDController | GeometricController:
        if kind == "pd":
            return PDController(SEED_HARDWARE_GAINS, attitude_lead_s=lead_s, **limits)
        return GeometricController(SEED_HARDWARE_GAINS, integral=IntegralGains(ki=(0.0, 0.0, 0.0)), attitude_lead_s=lead_s, **limits)

    led, plain = make(0.25), make(0.0)
    for c in (led, plain):
        c.update(state(), setpoint())
    later = dataclasses.replace(state(), time_s=0.01)
    away = setpoint(position=(0.02, 0.0, 1.0))
    # Test
    led_cmd, plain_cmd = led.update(later, away), plain.update(later, away)
    # Assert: no lead by default; with it the pitch toward the error is larger (11 * 0.02 m/s^2 asked,
    # 1 + 4 * exp(-0.2) = 4.27 times that at the step), the commanded acceleration logged is the law's
    assert plain.lead is None and led.lead is not None
    assert plain_cmd.pitch_rad == pytest.approx(0.22 / G, rel=1e-3)
    assert led_cmd.roll_rad == pytest.approx(0.0, abs=1e-12)
    tilt = (lambda a: a) if kind == "pd" else math.tan  # eq. (7)'s small angle, or the thrust vector's exact one
    assert tilt(led_cmd.pitch_rad) == pytest.approx((1.0 + 4.0 * math.exp(-0.2)) * tilt(plain_cmd.pitch_rad), rel=1e-6)
    assert led_cmd.acceleration_m_s2 == pytest.approx(plain_cmd.acceleration_m_s2)
    if kind == "pd":
        assert led_cmd.thrust_n == plain_cmd.thrust_n


@pytest.mark.parametrize("kind", ["pd", "geometric"])
def test_that_the_lead_cancels_a_step_of_the_learned_bias_without_leading_it(kind: str) -> None:
    # Fixture: level hover on the reference, then the learned bias steps to 0.3 m/s^2 east
    import dataclasses

    limits = {"mass_kg": MASS, "max_thrust_n": 10.0, "max_tilt_rad": 1.2}

    def make(lead_s: float) -> PDController | GeometricController:
        if kind == "pd":
            return PDController(SEED_HARDWARE_GAINS, bias_compensation=True, attitude_lead_s=lead_s, **limits)
        return GeometricController(SEED_HARDWARE_GAINS, integral=IntegralGains(ki=(0.0, 0.0, 0.0)),
                                   bias_compensation=True, attitude_lead_s=lead_s, **limits)

    led, plain = make(0.25), make(0.0)
    for c in (led, plain):
        c.update(state(), setpoint())
    biased = dataclasses.replace(state(), time_s=0.01, bias_m_s2=(0.3, 0.0, 0.0))
    # Test
    led_cmd, plain_cmd = led.update(biased, setpoint()), plain.update(biased, setpoint())
    # Assert: the led command cancels the bias exactly as the unled one does (led, the step would
    # be multiplied by 1 + 4 exp(-0.2) = 4.27)
    assert plain_cmd.pitch_rad < 0.0
    assert led_cmd.pitch_rad == pytest.approx(plain_cmd.pitch_rad, rel=1e-9)
    assert led_cmd.roll_rad == pytest.approx(plain_cmd.roll_rad, abs=1e-12)
