"""The autopilot estimate's error model (sim_vehicle.estimate) has the statistics it is given."""

from __future__ import annotations

import dataclasses
import math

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


def test_that_a_body_frame_error_turns_with_the_vehicle_and_a_world_one_does_not() -> None:
    # Fixture: the same process as the vehicle's (forward / left / up) and as the world's
    body = EstimateError(dataclasses.replace(CONFIG, body_frame=True), 3)
    world = EstimateError(CONFIG, 3)
    body.advance(7.0)
    world.advance(7.0)
    (fx, lx, ux), (fv, lv, uv) = body.position_m, body.velocity_m_s
    # Test / Assert: facing east the two agree; facing north forward is +y and left is -x
    assert body.in_world(0.0) == world.in_world(0.0)
    (px, py, pz), (vx, vy, vz) = body.in_world(math.pi / 2)
    assert (px, py, pz, vx, vy, vz) == pytest.approx((-lx, fx, ux, -lv, fv, uv))
    assert world.in_world(math.pi / 2) == (world.position_m, world.velocity_m_s)
    # PX4 SIH's EKF2 error is the vehicle's: measured facing east, larger to its left
    px4 = firmware_model("px4", "px4_sih")
    assert px4 is not None and px4.estimate.body_frame
    assert px4.estimate.position_sd_m[1] > px4.estimate.position_sd_m[0]
