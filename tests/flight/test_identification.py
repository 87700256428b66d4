"""Step responses read off samples, against the closed forms of first- and second-order systems."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flight.identification import step_response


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
