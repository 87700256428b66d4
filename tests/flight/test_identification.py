"""Step responses read off samples, against the closed forms of first- and second-order systems."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flight.identification import delay_and_lag, step_response


def test_that_a_first_order_rise_is_tau_ln9_and_its_delay_tau_ln_10_9() -> None:
    # Fixture: 1 - exp(-(t - 2) / tau) from 0.1 to 0.5, sampled at 100 Hz
    tau = 0.25
    t = np.arange(0.0, 6.0, 0.01)
    y = 0.1 + 0.4 * np.where(t >= 2.0, 1.0 - np.exp(-(t - 2.0) / tau), 0.0)
    # Test
    r = step_response(t, y, 2.0, 0.5, 3.0)
    # Assert
    assert r.before == pytest.approx(0.1)
    assert r.rise_time_s == pytest.approx(tau * math.log(9.0), abs=0.002)
    assert r.delay_s == pytest.approx(tau * math.log(10.0 / 9.0), abs=0.002)
    assert r.overshoot == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("zeta", [0.3, 0.5, 0.7])
def test_that_a_second_order_overshoot_is_exp_of_minus_pi_zeta_over_root(zeta: float) -> None:
    # Fixture: the underdamped step response with natural frequency 8 rad/s, a step down of 2
    wn, t = 8.0, np.arange(0.0, 5.0, 0.001)
    wd = wn * math.sqrt(1.0 - zeta * zeta)
    s = np.clip(t - 1.0, 0.0, None)
    unit = 1.0 - np.exp(-zeta * wn * s) * (np.cos(wd * s) + zeta / math.sqrt(1.0 - zeta * zeta) * np.sin(wd * s))
    y = 3.0 - 2.0 * np.where(t >= 1.0, unit, 0.0)
    # Test
    r = step_response(t, y, 1.0, 1.0, 4.0)
    # Assert
    assert r.overshoot == pytest.approx(math.exp(-math.pi * zeta / math.sqrt(1.0 - zeta * zeta)), abs=0.002)


def test_that_a_response_that_never_gets_there_is_an_error_not_a_number() -> None:
    t = np.arange(0.0, 3.0, 0.01)
    with pytest.raises(ValueError, match="never reaches 90 %"):
        step_response(t, np.where(t >= 1.0, 0.5, 0.0), 1.0, 1.0, 1.5)


def _delayed_lag_of_steps(t: np.ndarray, delay: float, lag: float) -> tuple[np.ndarray, np.ndarray]:
    """A command held from sample to sample: small steps (a controller's roll) then a 0.1 doublet at
    7 s (0.8 s each way); and its closed-form answer through ``exp(-delay s) / (1 + lag s)``, each
    step starting at the sample where the held command takes it."""
    steps = [(5.0, 0.02), (5.6, -0.035), (6.3, 0.025), (6.7, -0.01), (7.0, 0.1), (7.8, -0.2), (8.6, 0.1), (9.1, 0.02)]
    asked = np.zeros_like(t)
    response = np.zeros_like(t)
    for nominal, size in steps:
        at = float(t[np.searchsorted(t, nominal)])
        asked += size * (t >= at)
        response += size * np.where(t >= at + delay, 1.0 - np.exp(-np.clip(t - at - delay, 0.0, None) / lag), 0.0)
    return asked, response


@pytest.mark.parametrize(("delay", "lag"), [(0.11, 0.15), (0.05, 0.3), (0.2, 0.05)])
def test_that_the_fit_finds_the_delay_and_lag_of_a_closed_form_response(delay: float, lag: float) -> None:
    # Fixture: sampled at 100 Hz, a command held from sample to sample (the doublet's edges on samples)
    t = np.arange(0.0, 12.0, 0.01)
    asked, response = _delayed_lag_of_steps(t, delay, lag)
    # Test
    fit = delay_and_lag(t, asked, response, 7.0, 8.6)
    # Assert
    assert fit.delay_s == pytest.approx(delay, abs=0.003)
    assert fit.lag_s == pytest.approx(lag, abs=0.003)
    assert fit.rms < 0.002


def test_that_the_fit_of_a_noisy_response_stays_within_a_few_milliseconds() -> None:
    # Fixture: 0.23 deg of white noise on a 6 deg doublet, at an uneven 70-90 Hz (LOCAL_POSITION_NED's rate)
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(1.0 / 90.0, 1.0 / 70.0, 1000))
    asked, response = _delayed_lag_of_steps(t, 0.11, 0.15)
    # Test
    fit = delay_and_lag(t, asked, response + rng.normal(0.0, 0.004, len(t)), 7.0, 8.6)
    # Assert
    assert fit.delay_s == pytest.approx(0.11, abs=0.008)
    assert fit.lag_s == pytest.approx(0.15, abs=0.01)


def test_that_a_fit_without_samples_around_the_step_is_an_error() -> None:
    t = np.arange(0.0, 3.0, 0.01)
    with pytest.raises(ValueError, match="too few samples"):
        delay_and_lag(t, np.zeros_like(t), np.zeros_like(t), 7.0, 8.6)
