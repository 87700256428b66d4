"""The motion-capture model: grid, latency, noise statistics, dropouts, reproducibility."""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np
import pytest

from flight.frames import quaternion_conjugate, quaternion_from_euler, quaternion_multiply
from sim_vehicle.mocap import MocapConfig, MocapModel, PoseSample
from sim_vehicle.vehicle_state import RigidBodyState

TRUE_POSITION = (1.0, -2.0, 1.5)
TRUE_ATTITUDE = quaternion_from_euler(0.1, -0.2, 0.8)


@pytest.fixture
def state() -> RigidBodyState:
    return RigidBodyState(
        position_m=TRUE_POSITION,
        velocity_m_s=(0.0, 0.0, 0.0),
        attitude=TRUE_ATTITUDE,
        angular_velocity_rad_s=(0.0, 0.0, 0.0),
        rotor_thrust_n=(0.0, 0.0, 0.0, 0.0),
        on_ground=False,
    )


def run(
    config: MocapConfig,
    state: RigidBodyState,
    duration_s: float,
    *,
    seed: int = 0,
    physics_hz: float = 1000.0,
) -> list[PoseSample]:
    """Capture at every physics step and collect everything delivered."""
    model = MocapModel(config, np.random.default_rng(seed))
    out: list[PoseSample] = []
    for k in range(round(duration_s * physics_hz) + 1):
        t = k / physics_hz
        model.capture(t, state)
        out.extend(model.due(t))
    return out


@pytest.mark.parametrize("rate_hz", [1.0, 100.0, 200.0, 300.0, 500.0])
def test_that_frames_come_at_the_configured_rate_on_the_exact_grid(
    state: RigidBodyState, rate_hz: float
) -> None:
    # Fixture
    config = MocapConfig(rate_hz=rate_hz, latency_s=0.0)

    # Test
    samples = run(config, state, 2.0)

    # Assert
    assert [s.sequence for s in samples] == list(range(round(2.0 * rate_hz) + 1))
    assert [s.capture_time_s for s in samples] == [k / rate_hz for k in range(len(samples))]


def test_that_a_frame_is_delivered_only_after_the_latency(state: RigidBodyState) -> None:
    # Fixture
    model = MocapModel(MocapConfig(rate_hz=100.0, latency_s=0.025), np.random.default_rng(0))
    model.capture(0.0, state)
    model.capture(0.01, state)

    # Test / Assert
    assert model.due(0.0249) == []
    first = model.due(0.025)
    assert [s.sequence for s in first] == [0]
    assert model.due(0.0349) == []
    assert [s.sequence for s in model.due(1.0)] == [1]
    assert model.due(1.0) == []


def test_that_every_delivered_frame_is_exactly_latency_old(state: RigidBodyState) -> None:
    # Fixture
    config = MocapConfig(rate_hz=200.0, latency_s=0.012)
    model = MocapModel(config, np.random.default_rng(0))

    # Test
    ages: list[float] = []
    for k in range(2000):
        t = k / 1000
        model.capture(t, state)
        ages.extend(t - s.capture_time_s for s in model.due(t))

    # Assert: delivered at the first millisecond at or after capture + latency.
    assert len(ages) > 390
    assert min(ages) == pytest.approx(0.012, abs=1e-9)
    assert max(ages) == pytest.approx(0.012, abs=1e-9)


def test_that_noise_has_the_configured_statistics(state: RigidBodyState) -> None:
    # Fixture
    config = MocapConfig(
        rate_hz=500.0, position_noise_m=0.003, attitude_noise_rad=0.004, latency_s=0.0
    )

    # Test
    samples = run(config, state, 40.0, physics_hz=500.0)
    positions = np.array([s.position_m for s in samples]) - np.array(TRUE_POSITION)
    rotations = []
    for s in samples:
        e = quaternion_multiply(quaternion_conjugate(TRUE_ATTITUDE), s.attitude)
        rotations.append([2.0 * c for c in e[1:]])  # small-angle rotation vector, body frame
    rotations_rad = np.array(rotations)

    # Assert: 20001 samples give the std to about 0.5 %; 3 % leaves room for chance.
    assert len(samples) == 20001
    assert np.std(positions, axis=0) == pytest.approx([0.003] * 3, rel=0.03)
    assert np.abs(np.mean(positions, axis=0)).max() < 1e-4
    assert np.std(rotations_rad, axis=0) == pytest.approx([0.004] * 3, rel=0.03)
    correlations = np.corrcoef(np.hstack((positions, rotations_rad)).T)
    assert np.abs(correlations - np.eye(6)).max() < 0.05  # white and independent per axis
    assert np.abs(np.mean(rotations_rad, axis=0)).max() < 1e-4
    assert all(abs(math.fsum(c * c for c in s.attitude) - 1.0) < 1e-12 for s in samples)
    assert all(s.attitude[0] >= 0.0 for s in samples)


def test_that_a_body_offset_turns_every_attitude_in_the_body_frame_and_leaves_the_position(
        state: RigidBodyState) -> None:
    # Fixture: no noise, markers 3 deg off in roll about the vehicle's own forward axis
    from flight.frames import quaternion_from_euler, quaternion_multiply

    config = MocapConfig(position_noise_m=0.0, attitude_noise_rad=0.0, body_offset_rad=(math.radians(3.0), 0.0, 0.0))
    # Test
    samples = run(config, state, 0.1)
    # Assert: q_reported = q_true * q_offset (a body-frame rotation), the position untouched
    expected = quaternion_multiply(TRUE_ATTITUDE, quaternion_from_euler(math.radians(3.0), 0.0, 0.0))
    assert samples
    for s in samples:
        assert s.position_m == TRUE_POSITION
        assert s.attitude == pytest.approx(expected, abs=1e-12)


def test_that_zero_noise_reports_the_true_pose(state: RigidBodyState) -> None:
    # Fixture
    config = MocapConfig(position_noise_m=0.0, attitude_noise_rad=0.0)

    # Test
    samples = run(config, state, 0.1)

    # Assert
    assert samples
    for s in samples:
        assert s.position_m == TRUE_POSITION
        assert s.attitude == pytest.approx(TRUE_ATTITUDE, abs=1e-15)


def test_that_scheduled_dropouts_lose_every_frame_inside_their_windows(
    state: RigidBodyState,
) -> None:
    # Fixture: the seed's two Vicon losses.
    windows = ((28.0, 0.4), (43.0, 0.4))
    config = MocapConfig(rate_hz=100.0, scheduled_dropouts=windows)

    # Test
    times = [s.capture_time_s for s in run(config, state, 50.0)]

    # Assert
    for start, duration in windows:
        assert not [t for t in times if start - 1e-9 <= t < start + duration - 1e-9]
        assert any(abs(t - (start - 0.01)) < 1e-9 for t in times)
        assert any(abs(t - (start + duration)) < 1e-9 for t in times)
    assert len(times) == 5000 - 2 * 40  # the frame at 50.0 s is still in flight


def test_that_random_dropouts_are_reproducible_per_seed_and_about_as_frequent_as_configured(
    state: RigidBodyState,
) -> None:
    # Fixture: bursts start with probability 0.01 per frame, last 0.1 s on average.
    config = MocapConfig(rate_hz=100.0, dropout_probability=0.01, dropout_mean_s=0.1)

    # Test
    first = [s.sequence for s in run(config, state, 200.0, seed=7)]
    again = [s.sequence for s in run(config, state, 200.0, seed=7)]
    other = [s.sequence for s in run(config, state, 200.0, seed=8)]

    # Assert: a burst costs its own frame plus about mean/period more, so roughly
    # 11 p / (1 + 11 p) = 10 % of the frames are lost.
    assert first == again
    assert first != other
    lost = 1 - len(first) / 20001
    assert 0.06 < lost < 0.14
    gaps = [b - a - 1 for a, b in itertools.pairwise(first) if b - a > 1]
    assert 100 < len(gaps) < 300
    assert np.mean(gaps) == pytest.approx(11.0, rel=0.25)


def test_that_the_same_seed_gives_the_same_samples(state: RigidBodyState) -> None:
    # Fixture
    config = MocapConfig(rate_hz=200.0, dropout_probability=0.02)

    # Test
    first = run(config, state, 5.0, seed=42)
    again = run(config, state, 5.0, seed=42)
    other = run(config, state, 5.0, seed=43)

    # Assert
    assert first == again
    assert first != other


def test_that_coarse_capture_calls_take_the_latest_frame_and_leave_a_gap(
    state: RigidBodyState,
) -> None:
    # Fixture: 500 Hz mocap, captured only every 5 ms.
    model = MocapModel(MocapConfig(rate_hz=500.0, latency_s=0.0), np.random.default_rng(0))

    # Test
    for k in range(5):
        model.capture(k * 0.005, state)
    samples = model.due(1.0)

    # Assert
    assert [s.sequence for s in samples] == [0, 2, 5, 7, 10]
    assert model.next_capture_time_s() == pytest.approx(11 / 500)


def test_that_capturing_twice_at_one_instant_takes_one_frame(state: RigidBodyState) -> None:
    # Fixture
    model = MocapModel(MocapConfig(latency_s=0.0), np.random.default_rng(0))

    # Test
    model.capture(0.01, state)
    model.capture(0.01, state)
    model.capture(0.015, state)

    # Assert
    assert [s.sequence for s in model.due(1.0)] == [1]


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"rate_hz": 0.5}, "rate_hz"),
        ({"rate_hz": 501.0}, "rate_hz"),
        ({"rate_hz": math.nan}, "rate_hz"),
        ({"position_noise_m": -0.001}, "position_noise_m"),
        ({"attitude_noise_rad": -1e-6}, "attitude_noise_rad"),
        ({"latency_s": -0.01}, "latency_s"),
        ({"latency_s": math.inf}, "latency_s"),
        ({"dropout_probability": 1.5}, "dropout_probability"),
        ({"dropout_mean_s": 0.0}, "dropout_mean_s"),
        ({"scheduled_dropouts": ((28.0, -0.4),)}, "scheduled_dropouts"),
        ({"scheduled_dropouts": ((28.0,),)}, "scheduled_dropouts"),
        ({"scheduled_dropouts": ((math.nan, 0.4),)}, "scheduled_dropouts"),
        ({"body_offset_rad": (0.6, 0.0, 0.0)}, "body_offset_rad"),
        ({"body_offset_rad": (0.1, 0.0)}, "body_offset_rad"),
    ],
)
def test_that_bad_config_values_are_rejected_with_the_field_named(
    kwargs: dict[str, Any], field: str
) -> None:
    # Test / Assert
    with pytest.raises(ValueError, match=field):
        MocapConfig(**kwargs)


def test_that_a_non_number_and_a_non_generator_are_type_errors() -> None:
    # Test / Assert
    with pytest.raises(TypeError, match="rate_hz"):
        MocapConfig(rate_hz="100")  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="Generator"):
        MocapModel(MocapConfig(), 42)  # type: ignore[arg-type]
