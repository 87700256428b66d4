"""ArduCopter's input shaping (sim_vehicle/shaping.py) and the loop it feeds forward into."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from flight.files import load_vehicle
from flight.frames import quaternion_from_euler
from sim_vehicle.dynamics import Quadrotor
from sim_vehicle.firmware_models import firmware_model
from sim_vehicle.shaping import LOOP_RATE_HZ, InputShaper, sqrt_controller
from sim_vehicle.vehicle_state import AttitudeSetpoint

LEVEL = (1.0, 0.0, 0.0, 0.0)
TICK_S = 0.01
ACCEL = (math.radians(1100.0), math.radians(1100.0), math.radians(270.0))  # ATC_ACCEL_*_MAX defaults


def _roll(q: tuple[float, float, float, float]) -> float:
    """Roll of a rotation about body x alone, rad."""
    return 2.0 * math.atan2(q[1], q[0])


def _asked(roll_rad: float) -> AttitudeSetpoint:
    return AttitudeSetpoint(quaternion_from_euler(roll_rad, 0.0, 0.0), 0.5)


def test_that_sqrt_controller_is_linear_near_zero_and_a_constant_deceleration_beyond() -> None:
    # Fixture: gain 1 / 0.15 s, 20 rad/s^2: linear within 20 / (1 / 0.15)^2 = 0.45 rad
    p, accel = 1.0 / 0.15, 20.0
    linear = accel / p**2
    # Test / Assert
    assert sqrt_controller(0.1, p, accel, 0.0) == pytest.approx(0.1 * p)
    assert sqrt_controller(-0.1, p, accel, 0.0) == pytest.approx(-0.1 * p)
    # Beyond: the rate from which a deceleration of accel stops on the error (less half the linear span)
    assert sqrt_controller(1.0, p, accel, 0.0) == pytest.approx(math.sqrt(2 * accel * (1.0 - linear / 2)))
    assert sqrt_controller(-1.0, p, accel, 0.0) == pytest.approx(-math.sqrt(2 * accel * (1.0 - linear / 2)))
    # Continuous where the two meet, and never more than the error in one step
    assert sqrt_controller(linear * (1 + 1e-9), p, accel, 0.0) == pytest.approx(linear * p, rel=1e-6)
    assert sqrt_controller(0.01, 1000.0, 0.0, 0.0025) == pytest.approx(0.01 / 0.0025)
    assert sqrt_controller(0.3, 0.0, accel, 0.0) == pytest.approx(math.sqrt(2 * accel * 0.3))


def test_that_a_small_step_moves_the_target_as_a_first_order_lag_of_the_time_constant() -> None:
    # Fixture: no acceleration limit, a 2 deg roll asked for at once
    tc = 0.15
    shaper = InputShaper(tc, (0.0, 0.0, 0.0), TICK_S)
    step = math.radians(2.0)
    shaper.shape(AttitudeSetpoint(LEVEL, 0.5), LEVEL)  # starts the target on the level vehicle
    # Test
    rolls = []
    for _ in range(60):
        shaper.shape(_asked(step), LEVEL)
        assert shaper.target is not None
        rolls.append(_roll(shaper.target))
    # Assert: 400 Hz Euler steps of the lag, exactly; the continuous lag within 1 % of the step
    n = np.arange(1, 61) * round(TICK_S * LOOP_RATE_HZ)
    discrete = step * (1.0 - (1.0 - 1.0 / (tc * LOOP_RATE_HZ)) ** n)
    assert np.allclose(rolls, discrete, atol=1e-9)
    assert np.allclose(rolls, step * (1.0 - np.exp(-n / LOOP_RATE_HZ / tc)), atol=0.01 * step)


def test_that_the_feed_forward_is_the_rate_the_target_turns_at_and_the_attitude_held_is_mid_tick() -> None:
    # Fixture
    shaper = InputShaper(0.15, ACCEL, TICK_S)
    shaper.shape(AttitudeSetpoint(LEVEL, 0.5), LEVEL)
    before = 0.0
    # Test / Assert: each tick the target turns by the mean feed-forward times the tick; the
    # attitude handed to the loop lies between the target before and after the tick
    for _ in range(40):
        held = shaper.shape(_asked(math.radians(10.0)), LEVEL)
        assert held is not None and held.body_rate_rad_s is not None and shaper.target is not None
        after = _roll(shaper.target)
        assert after - before == pytest.approx(held.body_rate_rad_s[0] * TICK_S, rel=1e-6, abs=1e-12)
        assert held.body_rate_rad_s[1:] == pytest.approx((0.0, 0.0), abs=1e-12)
        assert before - 1e-12 <= _roll(held.attitude) <= after + 1e-12
        assert held.thrust == 0.5
        before = after


def test_that_a_large_step_is_acceleration_limited_and_stops_on_the_attitude_asked_without_overshoot() -> None:
    # Fixture: 25 deg, beyond sqrt_controller's linear span
    shaper = InputShaper(0.15, ACCEL, TICK_S)
    step = math.radians(25.0)
    shaper.shape(AttitudeSetpoint(LEVEL, 0.5), LEVEL)
    # Test
    rates, rolls = [0.0], []
    for _ in range(150):
        held = shaper.shape(_asked(step), LEVEL)
        assert held is not None and held.body_rate_rad_s is not None and shaper.target is not None
        rates.append(held.body_rate_rad_s[0])
        rolls.append(_roll(shaper.target))
    # Assert: the mean rate changes by at most the limit times a tick (one substep's slack either side)
    assert max(np.abs(np.diff(rates))) <= ACCEL[0] * (TICK_S + 1.0 / LOOP_RATE_HZ) + 1e-9
    # The rate ramps at the limit until it meets the sqrt law's rate for what is left of the error:
    # a t = sqrt(2 a (e0 - a t^2 / 2 - L / 2)) with L = a tc^2 gives a peak of sqrt(a (e0 - L / 2)).
    peak = math.sqrt(ACCEL[0] * (step - ACCEL[0] * 0.15**2 / 2))
    assert max(rates) == pytest.approx(peak, rel=0.03)
    assert np.all(np.diff(rolls) >= -1e-12)
    assert max(rolls) <= step + 1e-9
    assert rolls[-1] == pytest.approx(step, abs=math.radians(0.01))


def test_that_nothing_asked_resets_the_target_onto_the_vehicle() -> None:
    # Fixture
    shaper = InputShaper(0.15, ACCEL, TICK_S)
    tilted = quaternion_from_euler(0.05, -0.02, 1.6)
    for _ in range(20):
        shaper.shape(_asked(0.2), LEVEL)
    # Test
    off = shaper.shape(None, LEVEL)
    after = shaper.target
    held = shaper.shape(AttitudeSetpoint(tilted, 0.4), tilted)
    # Assert: disarmed passes through, and the next start is from the vehicle at its attitude
    assert off is None and after is None
    assert held is not None and held.attitude == pytest.approx(tilted, abs=1e-9)
    assert held.body_rate_rad_s == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"time_constant_s": 0.0}, "time constant"),
    ({"time_constant_s": math.nan}, "time constant"),
    ({"accel_max_rad_s2": (1.0, -1.0, 1.0)}, "accel_max_rad_s2"),
    ({"accel_max_rad_s2": (1.0, 1.0)}, "accel_max_rad_s2"),
    ({"tick_s": 0.0}, "tick_s"),
])
def test_that_bad_shaping_parameters_are_refused(kwargs: dict[str, object], match: str) -> None:
    # Fixture
    args: dict[str, object] = {"time_constant_s": 0.15, "accel_max_rad_s2": ACCEL, "tick_s": TICK_S, **kwargs}
    # Test / Assert
    with pytest.raises(ValueError, match=match):
        InputShaper(**args)  # type: ignore[arg-type]


def _roll_lag_s(shaper: InputShaper | None, quad: Quadrotor) -> tuple[float, float]:
    """Delay (s) and gain with which the vehicle's roll follows a 0.5 Hz, 3 deg roll asked for.

    From the fundamental of the last 8 s of 12 s (the first 4 settle), by least squares."""
    state = dataclasses.replace(quad.initial_state((0.0, 0.0, 5.0)), on_ground=False)
    hover = quad.profile.hover_thrust
    freq, amp = 0.5, math.radians(3.0)
    steps = quad.steps(TICK_S)
    t_all, asked_all, roll_all = [], [], []
    for k in range(1200):
        t = k * TICK_S
        asked = AttitudeSetpoint(quaternion_from_euler(amp * math.sin(2 * math.pi * freq * t), 0.0, 0.0), hover)
        held = asked if shaper is None else shaper.shape(asked, state.attitude)
        state = quad.advance_steps(state, held, steps)
        t_all.append(t + TICK_S)
        asked_all.append(amp * math.sin(2 * math.pi * freq * (t + TICK_S)))
        roll_all.append(_roll((state.attitude[0], state.attitude[1], 0.0, 0.0)))
    t_arr = np.array(t_all)[400:]
    basis = np.column_stack([np.sin(2 * math.pi * freq * t_arr), np.cos(2 * math.pi * freq * t_arr)])
    (a, b), *_ = np.linalg.lstsq(basis, np.array(roll_all)[400:], rcond=None)
    phase = math.atan2(b, a)  # roll = g sin(wt + phase): a lag is a negative phase
    return -phase / (2 * math.pi * freq), math.hypot(a, b) / amp


def test_that_the_arducopter_model_follows_a_smooth_roll_about_its_input_time_constant_late() -> None:
    # Fixture: the ArduCopter SITL airframe with its firmware model's loop, against the 0.29 s loop
    # the model had before (the same step rise) without shaping or feed-forward
    model = firmware_model("ardupilot", "arducopter_sitl")
    assert model is not None
    airframe = model.airframe(load_vehicle("arducopter_sitl"))
    shaped_quad = Quadrotor(airframe, physics_rate_hz=1200.0, gains=model.attitude_gains(airframe))
    plain_quad = Quadrotor(airframe, physics_rate_hz=1200.0)
    # Test
    shaped_delay, shaped_gain = _roll_lag_s(InputShaper(model.input_shaping_s, model.input_accel_max_rad_s2, TICK_S),
                                            shaped_quad)
    plain_delay, plain_gain = _roll_lag_s(None, plain_quad)
    # Assert: a first-order lag of 0.15 s delays a 0.5 Hz sine by atan(w tc) / w = 0.14 s; the loop
    # behind the feed-forward adds little. The 0.29 s loop's double pole at a = 3.27 / 0.29 s (its
    # third pole sits at the fast rotors) lags it by about 2 / a = 0.18 s.
    expected = math.atan(2 * math.pi * 0.5 * model.input_shaping_s) / (2 * math.pi * 0.5)
    assert shaped_delay == pytest.approx(expected, abs=0.03), shaped_delay
    assert shaped_gain == pytest.approx(1.0 / math.hypot(1.0, 2 * math.pi * 0.5 * model.input_shaping_s), abs=0.05)
    assert plain_delay == pytest.approx(2 * 0.29 / 3.2745, abs=0.02), plain_delay
    assert plain_delay > shaped_delay + 0.025, (plain_delay, shaped_delay)
    assert plain_gain == pytest.approx(1.0, abs=0.15)
