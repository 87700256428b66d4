"""Unit tests of :mod:`flight.viewer.recorder`: batching, pose rate, the posed body.

Every recording goes to a file in the test's folder and is read back with
Rerun's own reader; nothing here opens a socket.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from flight.frames import quaternion_from_euler
from flight.offboard.result import SAMPLE_COLUMNS
from flight.viewer.recorder import FlightRecorder, body_quaternions_xyzw
from flight.viewer.stream import close_recording
from tests.flight.viewer.recordings import COL, file_recording, read_temporal, sample_rows


def test_that_the_recording_does_not_depend_on_how_rows_are_batched(tmp_path: Path) -> None:
    # Fixture
    rows = sample_rows(401)
    one, many = tmp_path / "one.rrd", tmp_path / "many.rrd"
    # Test
    rec = file_recording(one)
    FlightRecorder(rec).log_samples(rows)
    close_recording(rec)
    rec = file_recording(many)
    recorder = FlightRecorder(rec)
    for batch in np.array_split(rows, [1, 2, 50, 51, 230]):
        recorder.log_samples(batch)
    close_recording(rec)
    # Assert
    a, b = read_temporal(one), read_temporal(many)
    assert a == b
    assert all(len(v) == len(rows) for v in a.values())


def test_that_the_pose_rate_recovers_the_mocap_rate(tmp_path: Path) -> None:
    # Fixture: 200 Hz ticks, a pose every other tick = 100 Hz
    rows = sample_rows(600, pose_every=2)
    path = tmp_path / "rate.rrd"
    # Test
    rec = file_recording(path)
    recorder = FlightRecorder(rec)
    for batch in np.array_split(rows, 7):
        recorder.log_samples(batch)
    close_recording(rec)
    # Assert
    rate = [v[0][0] for _, v in read_temporal(path)["/link/pose_rate_hz"]]
    assert rate[-1] == pytest.approx(100.0, abs=1.0)
    assert min(rate[250:]) >= 99.0


def test_that_the_vehicle_pose_is_the_estimate_with_commanded_tilt_and_measured_yaw(tmp_path: Path) -> None:
    # Fixture
    rows = sample_rows(3)
    path = tmp_path / "pose.rrd"
    # Test
    rec = file_recording(path)
    FlightRecorder(rec).log_samples(rows)
    close_recording(rec)
    # Assert
    (_, (quaternion, translation)), *_ = read_temporal(path)["/world/vehicle"]
    x, y, z, w = quaternion[0]
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    assert roll == pytest.approx(0.05, abs=1e-6)
    assert yaw == pytest.approx(0.2, abs=1e-6)
    assert translation[0] == pytest.approx(list(rows[0, [COL["x_m"], COL["y_m"], COL["z_m"]]]))


def test_that_the_drawn_attitude_is_frames_quaternion_from_euler() -> None:
    # Fixture
    rng = np.random.default_rng(6)
    rows = np.zeros((50, len(SAMPLE_COLUMNS)))
    for name, scale in (("roll_rad", 0.6), ("pitch_rad", 0.6), ("yaw_rad", 3.1)):
        rows[:, COL[name]] = rng.uniform(-scale, scale, len(rows))
    # Test
    xyzw = body_quaternions_xyzw(rows)
    # Assert
    for row, q in zip(rows, xyzw):
        w, x, y, z = quaternion_from_euler(row[COL["roll_rad"]], row[COL["pitch_rad"]], row[COL["yaw_rad"]])
        assert np.allclose(q, [x, y, z, w], atol=1e-12) or np.allclose(q, [-x, -y, -z, -w], atol=1e-12)

