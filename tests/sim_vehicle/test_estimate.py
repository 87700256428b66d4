"""The autopilot estimate's error model (sim_vehicle.estimate) has the statistics it is given."""

from __future__ import annotations

import numpy as np
import pytest

from sim_vehicle.estimate import EstimateError, EstimateErrorConfig
from sim_vehicle.firmware_models import firmware_model

CONFIG = EstimateErrorConfig(position_sd_m=(0.10, 0.16, 0.07), velocity_sd_m_s=(0.13, 0.24, 0.09),
                             correlation_time_s=(4.4, 3.2, 1.7))


def _run(config: EstimateErrorConfig, seconds: float, seed: int = 0) -> np.ndarray:
    error = EstimateError(config, seed)
    rows = []
    for k in range(1, int(seconds / 0.01) + 1):
        error.advance(k * 0.01)
        rows.append((*error.position_m, *error.velocity_m_s))
    return np.array(rows)


def test_that_the_error_has_the_standard_deviation_and_correlation_time_it_is_given() -> None:
    # Fixture / Test: 2000 s of simulated time (about 500 correlation times of the slowest axis)
    rows = _run(CONFIG, 2000.0)
    # Assert
    assert rows[:, :3].std(axis=0) == pytest.approx(CONFIG.position_sd_m, rel=0.12)
    assert rows[:, 3:].std(axis=0) == pytest.approx(CONFIG.velocity_sd_m_s, rel=0.12)
    for axis, tau in enumerate(CONFIG.correlation_time_s):
        x = rows[:, axis] - rows[:, axis].mean()
        lag = int(tau / 0.01)
        correlation = float(np.dot(x[:-lag], x[lag:]) / np.dot(x, x))
        assert correlation == pytest.approx(np.exp(-1.0), abs=0.08), (axis, correlation)
    # Smooth, as an estimator's output: a first-order process of these figures would step by
    # 1-2 cm (one sd) from one 10 ms sample to the next; this one by about a millimetre
    assert np.all(np.diff(rows[:, :3], axis=0).std(axis=0) < 0.002)


def test_that_the_error_holds_still_on_the_ground_and_is_the_same_for_the_same_seed() -> None:
    error = EstimateError(CONFIG, 3)
    held = error.position_m
    error.advance(5.0, airborne=False)
    assert error.position_m == held
    error.advance(6.0)
    assert error.position_m != held
    assert np.array_equal(_run(CONFIG, 20.0, seed=3), _run(CONFIG, 20.0, seed=3))
    assert not np.array_equal(_run(CONFIG, 20.0, seed=3), _run(CONFIG, 20.0, seed=4))


def test_that_only_the_firmware_airframes_under_their_own_autopilot_get_a_firmware_model() -> None:
    assert firmware_model("px4", "px4_sih") is not None
    assert firmware_model("ardupilot", "arducopter_sitl") is not None
    assert firmware_model("ardupilot", "px4_sih") is None
    assert firmware_model("px4", "nano") is None
