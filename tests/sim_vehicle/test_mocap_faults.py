"""The motion-capture model's faults: outliers, jumps, freezes, latency and rate steps.

Each fault is checked in the samples it produces; with none asked the samples are
those of the model before faults existed (a digest recorded from it for one seed).
"""

from __future__ import annotations

import hashlib
import math
import struct

import numpy as np
import pytest

from sim_vehicle.mocap import MocapConfig, MocapModel, PoseSample
from sim_vehicle.vehicle_state import RigidBodyState

ATTITUDE = (0.9, 0.1, -0.2, 0.3873)
# The samples of the reference run below, by the model as it was before faults were added.
REFERENCE_DIGEST = "f00eab25fe13fb17a014dea5b430680d51354b9b921d0f21e8af85fcafbd0254"


def moving(t: float) -> RigidBodyState:
    """A vehicle flying along +x at 0.1 m/s from (1, -2, 1.5)."""
    return RigidBodyState((1.0 + 0.1 * t, -2.0, 1.5), (0.1, 0.0, 0.0), ATTITUDE, (0.0,) * 3, (0.0,) * 4, False)


def run(config: MocapConfig, duration_s: float, *, seed: int = 0) -> list[tuple[float, PoseSample]]:
    """Capture at every 1 kHz physics step; every frame with the time it was delivered, s."""
    model = MocapModel(config, np.random.default_rng(seed))
    out: list[tuple[float, PoseSample]] = []
    for k in range(round(duration_s * 1000.0) + 1):
        t = k / 1000.0
        model.capture(t, moving(t))
        out.extend((t, p) for p in model.due(t))
    return out


def digest(samples: list[tuple[float, PoseSample]]) -> str:
    h = hashlib.sha256()
    for _, p in samples:
        h.update(struct.pack("<d3d4dq", p.capture_time_s, *p.position_m, *p.attitude, p.sequence))
    return h.hexdigest()


REFERENCE = {"rate_hz": 200.0, "latency_s": 0.012, "dropout_probability": 0.02, "dropout_mean_s": 0.05,
             "scheduled_dropouts": ((1.0, 0.3),)}  # fmt: skip
CLEAN = {"position_noise_m": 0.0, "attitude_noise_rad": 0.0, "latency_s": 0.0}


def test_that_without_faults_the_samples_are_those_of_the_model_before_faults() -> None:
    # Fixture
    config = MocapConfig(**REFERENCE)  # type: ignore[arg-type]

    # Test
    samples = run(config, 3.0, seed=7)

    # Assert
    assert digest(samples) == REFERENCE_DIGEST


def test_that_faults_not_yet_reached_change_no_sample_and_no_draw() -> None:
    # Fixture: every scheduled fault after the run's end (the fault path runs, does nothing)
    config = MocapConfig(**REFERENCE, jumps=((100.0, 1.0, 1.0, 1.0),), freezes=((100.0, 1.0),),  # type: ignore[arg-type]
                         latency_steps=((100.0, 0.5),), rate_steps=((100.0, 10.0),))

    # Test
    samples = run(config, 3.0, seed=7)

    # Assert
    assert config.has_faults
    assert digest(samples) == REFERENCE_DIGEST


def test_that_outliers_come_at_their_rate_and_size_in_random_directions() -> None:
    # Fixture
    config = MocapConfig(rate_hz=100.0, outlier_probability=0.1, outlier_size_m=0.5, **CLEAN)
    model = MocapModel(config, np.random.default_rng(3))

    # Test
    offsets = []
    for k in range(20001):
        t = k / 1000.0
        model.capture(t, moving(t))
        for p in model.due(t):
            truth = moving(p.capture_time_s).position_m
            offsets.append(np.subtract(p.position_m, truth))
    sizes = np.linalg.norm(offsets, axis=1)
    wild = np.array(offsets)[sizes > 1e-9]

    # Assert: 2001 frames at p = 0.1 (sd 13.4): within 4 sd; each exactly 0.5 m off; no preferred direction
    assert len(sizes) == 2001
    assert abs(len(wild) - 200.1) < 4 * math.sqrt(2001 * 0.1 * 0.9)
    assert model.counts.outliers == len(wild)
    np.testing.assert_allclose(np.linalg.norm(wild, axis=1), 0.5, atol=1e-12)
    assert np.all(np.abs(np.mean(wild / 0.5, axis=0)) < 4 / math.sqrt(3 * len(wild)))


def test_that_a_jump_offsets_every_sample_from_its_time_on() -> None:
    # Fixture
    config = MocapConfig(rate_hz=100.0, jumps=((1.0, 0.1, -0.2, 0.3),), **CLEAN)

    # Test
    samples = [p for _, p in run(config, 2.0)]

    # Assert
    for p in samples:
        truth = moving(p.capture_time_s).position_m
        offset = (0.1, -0.2, 0.3) if p.capture_time_s >= 1.0 else (0.0, 0.0, 0.0)
        np.testing.assert_allclose(np.subtract(p.position_m, truth), offset, atol=1e-12)
    assert sum(p.capture_time_s >= 1.0 for p in samples) == 101


def test_that_a_frozen_tracker_repeats_the_last_pose_with_advancing_stamps() -> None:
    # Fixture: noise on, so a repeat is recognisable bit for bit
    config = MocapConfig(rate_hz=100.0, latency_s=0.0, freezes=((1.0, 0.3),))

    # Test
    samples = [p for _, p in run(config, 2.0, seed=5)]
    before = [p for p in samples if p.capture_time_s < 1.0 - 1e-9][-1]
    frozen = [p for p in samples if 1.0 - 1e-9 <= p.capture_time_s < 1.3 - 1e-9]
    after = [p for p in samples if p.capture_time_s >= 1.3 - 1e-9]

    # Assert
    assert len(frozen) == 30
    assert all(p.position_m == before.position_m and p.attitude == before.attitude for p in frozen)
    np.testing.assert_allclose(np.diff([before.capture_time_s] + [p.capture_time_s for p in frozen]), 0.01, atol=1e-12)
    assert after[0].position_m != before.position_m
    assert abs(after[0].position_m[0] - moving(1.3).position_m[0]) < 0.01


def test_that_a_latency_step_changes_the_delay_from_its_time() -> None:
    # Fixture
    config = MocapConfig(rate_hz=100.0, position_noise_m=0.0, attitude_noise_rad=0.0, latency_s=0.01,
                         latency_steps=((1.0, 0.05),))

    # Test
    samples = run(config, 2.0)
    delays = [(p.capture_time_s, t - p.capture_time_s) for t, p in samples]

    # Assert: 10 ms before the step, 50 ms for every frame captured from it on, in order
    assert all(abs(d - 0.01) < 1e-9 for c, d in delays if c < 1.0 - 1e-9)
    assert all(abs(d - 0.05) < 1e-9 for c, d in delays if c >= 1.0 - 1e-9)
    assert [p.sequence for _, p in samples] == sorted(p.sequence for _, p in samples)


def test_that_a_shorter_latency_keeps_delivery_in_order() -> None:
    # Fixture
    config = MocapConfig(rate_hz=100.0, position_noise_m=0.0, attitude_noise_rad=0.0, latency_s=0.05,
                         latency_steps=((1.0, 0.01),))

    # Test
    samples = run(config, 2.0)

    # Assert: frames after the step wait for those before (first in, first out), then 10 ms
    stamps = [p.capture_time_s for _, p in samples]
    assert stamps == sorted(stamps)
    late = [(t - p.capture_time_s) for t, p in samples if p.capture_time_s >= 1.1]
    assert all(abs(d - 0.01) < 1e-9 for d in late)


def test_that_a_rate_step_changes_the_frame_rate_from_its_time() -> None:
    # Fixture
    config = MocapConfig(rate_hz=100.0, rate_steps=((1.0, 25.0), (1.5, 50.0)), **CLEAN)
    model = MocapModel(config, np.random.default_rng(0))

    # Test: captured once per 10 ms tick, as the emulator does
    stamps = []
    for k in range(201):
        t = k / 100.0
        model.capture(t, moving(t))
        stamps += [p.capture_time_s for p in model.due(t)]
    gaps = np.diff(stamps)
    times = np.array(stamps[1:])

    # Assert
    np.testing.assert_allclose(gaps[times <= 1.0 + 1e-9], 0.01, atol=1e-9)
    np.testing.assert_allclose(gaps[(times > 1.0 + 1e-9) & (times < 1.5 - 1e-9)], 0.04, atol=1e-9)
    np.testing.assert_allclose(gaps[times > 1.5 + 1e-9], 0.02, atol=1e-9)
    assert model.counts.rate_skipped == (50 - 13) + (51 - 26)  # ticks in each step less the frames taken


def test_that_the_same_seed_gives_the_same_faulty_samples_and_another_seed_other_ones() -> None:
    # Fixture
    config = MocapConfig(rate_hz=100.0, outlier_probability=0.2, outlier_size_m=0.3, jumps=((0.5, 0.0, 0.0, 0.1),))

    # Test
    a, b, c = (digest(run(config, 1.0, seed=s)) for s in (11, 11, 12))

    # Assert
    assert a == b
    assert a != c


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"outlier_probability": 1.5}, "outlier_probability"),
        ({"outlier_size_m": -1.0}, "outlier_size_m"),
        ({"jumps": ((1.0, 0.1, 0.2),)}, r"jumps\[0\]"),
        ({"freezes": ((-1.0, 0.2),)}, r"freezes\[0\]"),
        ({"latency_steps": ((1.0, math.nan),)}, r"latency_steps\[0\]"),
        ({"rate_steps": ((1.0, 200.0),)}, r"rate_steps\[0\]"),
    ],
)
def test_that_a_bad_fault_is_refused_naming_its_field(fields: dict[str, object], message: str) -> None:
    # Test / Assert
    with pytest.raises(ValueError, match=message):
        MocapConfig(rate_hz=100.0, **fields)  # type: ignore[arg-type]
