"""The mocap pose estimator against known truths.

With no bias state (``CV``) the filter is the plain constant-velocity Kalman
filter, whose noise bound is not taken from the estimator: the steady-state
error for a truth without acceleration, fed white position noise only, is the
solution of a discrete Lyapunov equation with the steady-state gain of the
discrete Riccati equation, both solved here by scipy.  The default tuning
(with an acceleration input and a learned bias) is checked against truths
with acceleration, and against that bound.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg

from flight.control.estimation import EstimatorConfig, PoseEstimator, PoseVerdict
from flight.frames import quaternion_from_euler

LEVEL = (1.0, 0.0, 0.0, 0.0)
DT = 0.01  # 100 Hz mocap
NOISE_M = 0.003
VELOCITY = np.array([0.5, -0.3, 0.2])
START = np.array([0.2, -0.1, 1.0])
CV = EstimatorConfig(acceleration_noise_m_s2=2.0, bias_noise_m_s2_per_sqrt_s=0.0, initial_bias_m_s2=0.0)
"""The constant-velocity special case: no input, no bias."""


def steady_state_error_std(dt: float, sigma_r: float, sigma_a: float, sigma_true: float | None = None) -> tuple[float, float]:
    """Std of the position and velocity error at steady state, for a truth without acceleration.

    The gain is that of a filter tuned for ``sigma_r`` and ``sigma_a``; the measurements
    carry white noise of ``sigma_true`` (default ``sigma_r``).
    """
    noise = sigma_r if sigma_true is None else sigma_true
    f = np.array([[1.0, dt], [0.0, 1.0]])
    h = np.array([[1.0, 0.0]])
    q = sigma_a**2 * np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]])
    r = np.array([[sigma_r**2]])
    prior = scipy.linalg.solve_discrete_are(f.T, h.T, q, r)
    gain = prior @ h.T / (h @ prior @ h.T + r)
    a = (np.eye(2) - gain @ h) @ f
    x = scipy.linalg.solve_discrete_lyapunov(a, gain @ gain.T * noise**2)
    return math.sqrt(x[0, 0]), math.sqrt(x[1, 1])


def default_bounds() -> tuple[float, float]:
    """The steady-state error std of the CV tuning at 100 Hz with NOISE_M noise."""
    cfg = CV
    return steady_state_error_std(DT, cfg.measurement_noise_m, cfg.acceleration_noise_m_s2, NOISE_M)


def truth(t: float) -> np.ndarray:
    return START + VELOCITY * t


def feed(estimator: PoseEstimator, times: np.ndarray, rng: np.random.Generator | None) -> None:
    for t in times:
        noise = rng.normal(0.0, NOISE_M, 3) if rng is not None else np.zeros(3)
        estimator.update(float(t), float(t), tuple(truth(t) + noise), LEVEL)


@pytest.mark.parametrize("acceleration_noise_m_s2", [8.0, 2.0])
def test_that_a_constant_velocity_is_recovered_within_the_steady_state_bound(acceleration_noise_m_s2: float) -> None:
    # Fixture: 3 s of 100 Hz poses with 3 mm white noise, seeded; at sigma_a = 8 the
    # closed form gives about 2.0 mm and 66 mm/s, at sigma_a = 2 about 1.6 mm and 28 mm/s
    rng = np.random.default_rng(20240611)
    estimator = PoseEstimator(EstimatorConfig(measurement_noise_m=NOISE_M, acceleration_noise_m_s2=acceleration_noise_m_s2,
                                              bias_noise_m_s2_per_sqrt_s=0.0, initial_bias_m_s2=0.0))
    pos_std, vel_std = steady_state_error_std(DT, NOISE_M, acceleration_noise_m_s2)
    velocity_errors = []
    position_errors = []

    # Test
    for k in range(301):
        t = k * DT
        estimator.update(t, t, tuple(truth(t) + rng.normal(0.0, NOISE_M, 3)), LEVEL)
        if t >= 1.0:  # past the start-up transient
            est = estimator.estimate(t)
            velocity_errors.append(np.array(est.velocity_m_s) - VELOCITY)
            position_errors.append(np.array(est.position_m) - truth(t))
    verr = np.array(velocity_errors)
    perr = np.array(position_errors)

    # Assert: unbiased, with the spread the closed form predicts, and no outlier beyond 4 sigma
    assert np.all(np.abs(verr.mean(axis=0)) < 0.5 * vel_std)
    assert np.all(np.abs(verr.std(axis=0) / vel_std - 1.0) < 0.35)
    assert np.all(np.abs(verr) < 4.0 * vel_std)
    assert np.all(np.abs(perr) < 4.0 * pos_std)


def test_that_irregular_sample_intervals_still_give_the_velocity() -> None:
    # Fixture: intervals drawn from 5..15 ms, the same noise
    rng = np.random.default_rng(7)
    times = np.cumsum(rng.uniform(0.005, 0.015, 400))
    estimator = PoseEstimator(CV)

    # Test
    feed(estimator, times, rng)
    est = estimator.estimate(float(times[-1]))

    # Assert: within 4 sigma of the 10 ms steady state (the mean interval)
    _, vel_std = default_bounds()
    np.testing.assert_array_less(np.abs(np.array(est.velocity_m_s) - VELOCITY), 4.0 * vel_std)


def test_that_noise_free_poses_converge_to_the_exact_velocity() -> None:
    # Fixture
    estimator = PoseEstimator(CV)

    # Test
    feed(estimator, np.arange(0.0, 3.0, DT), None)
    est = estimator.estimate(2.99)

    # Assert
    np.testing.assert_allclose(est.velocity_m_s, VELOCITY, atol=1e-6)
    np.testing.assert_allclose(est.position_m, truth(2.99), atol=1e-8)


def test_that_the_estimate_coasts_on_the_velocity_through_a_gap() -> None:
    # Fixture: noise-free poses until t = 2 s, then nothing
    estimator = PoseEstimator(CV)
    feed(estimator, np.arange(0.0, 2.0 + DT / 2, DT), None)

    # Test: ask 0.25 s after the last pose arrived
    est = estimator.estimate(2.25)

    # Assert: the truth's own extrapolation, and the age of the last pose
    np.testing.assert_allclose(est.position_m, truth(2.25), atol=1e-6)
    np.testing.assert_allclose(est.velocity_m_s, VELOCITY, atol=1e-6)
    assert est.age_s == pytest.approx(0.25)
    assert est.time_s == 2.25


def test_that_tracking_resumes_after_a_dropout() -> None:
    # Fixture: noisy poses with a 0.4 s hole from 1.5 s to 1.9 s
    rng = np.random.default_rng(3)
    times = np.arange(0.0, 3.0, DT)
    times = times[(times < 1.5) | (times > 1.9)]
    estimator = PoseEstimator(CV)

    # Test
    feed(estimator, times, rng)
    est = estimator.estimate(float(times[-1]))

    # Assert
    _, vel_std = default_bounds()
    np.testing.assert_array_less(np.abs(np.array(est.velocity_m_s) - VELOCITY), 4.0 * vel_std)


def test_that_age_is_measured_from_arrival_on_the_offboard_clock() -> None:
    # Fixture: captures stamped on a vehicle clock 1000 s ahead, arriving 10 ms late
    estimator = PoseEstimator(CV)
    for k in range(200):
        t = k * DT
        estimator.update(1000.0 + t, t + 0.010, tuple(truth(t)), LEVEL)

    # Test
    est = estimator.estimate(2.0)
    early = estimator.estimate(1.0)

    # Assert: last arrival at 1.99 + 0.01 = 2.0 s; an earlier query never coasts backwards
    assert estimator.last_receive_s == pytest.approx(2.0)
    assert est.age_s == pytest.approx(0.0, abs=1e-12)
    assert early.age_s == 0.0
    np.testing.assert_allclose(est.velocity_m_s, VELOCITY, atol=1e-6)


@pytest.mark.parametrize("capture_offset_s", [0.0, -0.05])
def test_that_duplicate_and_stale_capture_times_are_ignored(capture_offset_s: float) -> None:
    # Fixture: a settled noise-free track whose last capture is at t = 1.0 s
    estimator = PoseEstimator(CV)
    feed(estimator, np.arange(0.0, 1.0 + DT / 2, DT), None)
    before = estimator.estimate(1.0)

    # Test: a pose 5 m away, re-stamped with the last capture time (or an older one),
    # arriving later with another attitude
    estimator.update(1.0 + capture_offset_s, 1.5, (5.0, 5.0, 5.0), quaternion_from_euler(0.0, 0.0, 1.0))
    after = estimator.estimate(1.0)

    # Assert: nothing moved, not even the arrival time or the yaw
    assert after == before
    assert estimator.last_receive_s == pytest.approx(1.0)


def test_that_the_first_pose_sets_position_attitude_and_yaw() -> None:
    # Fixture: yaw 30 deg ENU
    q = quaternion_from_euler(0.0, 0.0, math.radians(30.0))
    estimator = PoseEstimator(EstimatorConfig(measurement_noise_m=0.004))

    # Test
    estimator.update(12.0, 3.0, (1.0, 2.0, 0.5), q)
    est = estimator.estimate(3.0)

    # Assert: the filter starts on the measurement, at rest, with the measurement's std
    assert est.position_m == (1.0, 2.0, 0.5)
    assert est.velocity_m_s == (0.0, 0.0, 0.0)
    assert est.attitude == q
    assert est.yaw_rad == pytest.approx(math.radians(30.0))
    assert estimator.position_std_m() == pytest.approx(0.004)


def test_that_asking_before_any_pose_raises() -> None:
    # Fixture
    estimator = PoseEstimator()

    # Test / Assert
    assert estimator.initialized is False
    assert estimator.position_std_m() == math.inf
    with pytest.raises(RuntimeError, match="no pose"):
        estimator.estimate(0.0)


def _accelerating(t: float, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position and velocity of a truth starting at START with VELOCITY under constant acceleration ``a``."""
    return START + VELOCITY * t + 0.5 * a * t * t, VELOCITY + a * t


def steady_state_error_std_with_bias(dt: float, cfg: EstimatorConfig, sigma_true: float) -> tuple[float, float]:
    """Std of the position and velocity error at steady state of the (p, v, b) filter tuned by ``cfg``.

    For a truth whose acceleration the input gives exactly (no bias, no process
    noise), measured with white noise of ``sigma_true``: the same Riccati and
    Lyapunov solution as the CV case, on the three-state model.
    """
    h2 = dt * dt / 2
    f = np.array([[1.0, dt, h2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    g = np.array([[h2], [dt], [0.0]])
    q = cfg.acceleration_noise_m_s2**2 * (g @ g.T) + np.diag([0.0, 0.0, cfg.bias_noise_m_s2_per_sqrt_s**2 * dt])
    h = np.array([[1.0, 0.0, 0.0]])
    r = np.array([[cfg.measurement_noise_m**2]])
    prior = scipy.linalg.solve_discrete_are(f.T, h.T, q, r)
    gain = prior @ h.T / (h @ prior @ h.T + r)
    a = (np.eye(3) - gain @ h) @ f
    x = scipy.linalg.solve_discrete_lyapunov(a, gain @ gain.T * sigma_true**2)
    return math.sqrt(x[0, 0]), math.sqrt(x[1, 1])


def test_that_with_the_acceleration_as_input_the_velocity_is_unbiased_and_quieter_than_the_cv_filters() -> None:
    # Fixture: 10 s of 100 Hz poses with 3 mm noise on a truth accelerating at up to
    # 1.5 m/s^2 (the CV filter's assumption is broken; the default filter is told the
    # acceleration), judged after the start-up transient.
    a = np.array([1.5, -1.0, 0.5])
    rng = np.random.default_rng(11)
    with_input, plain = PoseEstimator(), PoseEstimator(CV)
    errors: dict[str, list[np.ndarray]] = {"input": [], "cv": []}
    # Test
    for k in range(1001):
        t = k * DT
        p, v = _accelerating(t, a)
        z = tuple(p + rng.normal(0.0, NOISE_M, 3))
        with_input.update(t, t, z, LEVEL, tuple(a))  # type: ignore[arg-type]
        plain.update(t, t, z, LEVEL)
        if t >= 5.0:
            errors["input"].append(np.array(with_input.estimate(t).velocity_m_s) - v)
            errors["cv"].append(np.array(plain.estimate(t).velocity_m_s) - v)
    ours, cv = np.array(errors["input"]), np.array(errors["cv"])
    _, vel_std = steady_state_error_std_with_bias(DT, EstimatorConfig(), NOISE_M)
    _, cv_std = default_bounds()
    # Assert: about 0.4 of the CV filter's spread, as the closed form says, and unbiased
    # where the CV filter lags the acceleration by tens of mm/s
    assert vel_std < 0.5 * cv_std
    assert np.all(np.abs(ours.std(axis=0) / vel_std - 1.0) < 0.35)
    assert np.all(np.abs(ours.mean(axis=0)) < 0.2 * vel_std)
    assert np.all(np.abs(cv.mean(axis=0)) > 0.02)


def test_that_an_acceleration_the_input_misses_is_learned_as_the_bias() -> None:
    # Fixture: the input says hover (zero) while the truth accelerates at 0.8 m/s^2 up
    # (an unknown mass 8 % lighter than believed); noise-free poses.
    a = np.array([0.0, 0.0, 0.8])
    estimator = PoseEstimator()
    # Test
    for k in range(1001):
        t = k * DT
        estimator.update(t, t, tuple(_accelerating(t, a)[0]), LEVEL)
    p, v = _accelerating(10.0, a)
    est = estimator.estimate(10.0)
    # Assert: the bias is the missed acceleration, and the velocity follows the truth
    np.testing.assert_allclose(estimator.acceleration_bias_m_s2, a, atol=0.02)
    np.testing.assert_allclose(est.velocity_m_s, v, atol=0.005)
    np.testing.assert_allclose(est.position_m, p, atol=1e-4)


def test_that_a_dropout_is_dead_reckoned_on_the_input_plus_the_learned_bias() -> None:
    # Fixture: a truth at 1 m/s^2 sideways whose input is 0.8 m/s^2: the filter learns
    # the missing 0.2; then poses stop.
    a = np.array([1.0, 0.0, 0.0])
    told = (0.8, 0.0, 0.0)
    estimator = PoseEstimator()
    for k in range(1001):
        t = k * DT
        estimator.update(t, t, tuple(_accelerating(t, a)[0]), LEVEL, told)
    # Test: 0.3 s into the dropout
    est = estimator.estimate(10.3, told)
    # Assert: within a millimetre of the truth; constant velocity would be 45 mm off
    p, v = _accelerating(10.3, a)
    np.testing.assert_allclose(est.position_m, p, atol=1e-3)
    np.testing.assert_allclose(est.velocity_m_s, v, atol=0.01)
    assert est.age_s == pytest.approx(0.3)


# Outliers, stale and frozen poses, jumps: what the estimator refuses to fuse.

HOVER = np.array([0.3, -0.2, 1.9])
HOVER_NOISE_M = 0.002  # the emulator's default mocap noise
FLIGHT = EstimatorConfig(max_speed_m_s=6.0)
"""As the offboard loop tunes it for the nano profile: twice its 3 m/s."""


def hover_stream(seconds: float, seed: int) -> list[tuple[float, tuple[float, float, float]]]:
    """(capture time, noisy position) of a vehicle hovering at HOVER, 100 Hz, seeded."""
    rng = np.random.default_rng(seed)
    times = np.arange(0.0, seconds, DT)
    return [(float(t), tuple(float(v) for v in HOVER + rng.normal(0.0, HOVER_NOISE_M, 3))) for t in times]


def fly_stream(estimator: PoseEstimator, stream: list[tuple[float, tuple[float, float, float]]]) -> list[PoseVerdict]:
    return [estimator.update(t, t, p, LEVEL) for t, p in stream]


def test_that_a_30_cm_outlier_in_a_hover_stream_is_rejected_and_the_estimate_stays_within_noise() -> None:
    # Fixture: 2 s of hover with 2 mm noise; at t = 1.0 s the sample is 0.3 m off in a random direction
    stream = hover_stream(2.0, 11)
    direction = np.random.default_rng(12).normal(size=3)
    k = 100
    t_out, p_out = stream[k]
    wild = tuple(float(v) for v in np.array(p_out) + 0.3 * direction / np.linalg.norm(direction))
    bad = [*stream[:k], (t_out, wild), *stream[k + 1:]]
    estimator = PoseEstimator(FLIGHT)

    # Test
    verdicts = []
    errors = []
    for t, p in bad:
        verdicts.append(estimator.update(t, t, p, LEVEL))
        errors.append(float(np.linalg.norm(np.array(estimator.estimate(t).position_m) - HOVER)))

    # Assert: that one sample refused, every other fused, and the estimate never left the noise
    assert verdicts[k] is PoseVerdict.OUTLIER
    assert verdicts.count(PoseVerdict.FUSED) == len(bad) - 1
    assert max(errors[50:]) < 3.0 * HOVER_NOISE_M
    assert estimator.estimate(2.0).age_s == pytest.approx(2.0 - bad[-1][0])


def test_that_duplicated_and_reordered_poses_give_the_estimate_of_the_clean_sequence() -> None:
    # Fixture: a clean noisy hover stream; the link duplicates every 7th pose and swaps every 13th
    # pair, so the later of the pair arrives first and the earlier one, late, is stale
    clean = hover_stream(2.0, 21)
    arrived: list[tuple[float, tuple[float, float, float]]] = []
    late: set[int] = set()
    k = 0
    while k < len(clean):
        if k % 13 == 5 and k + 1 < len(clean):
            arrived += [clean[k + 1], clean[k]]
            late.add(k)
            k += 2
            continue
        arrived.append(clean[k])
        if k % 7 == 3:
            arrived.append(clean[k])
        k += 1
    duplicates = len(arrived) - len(clean)
    faulty, reference = PoseEstimator(FLIGHT), PoseEstimator(FLIGHT)

    # Test
    verdicts = fly_stream(faulty, arrived)
    fly_stream(reference, [s for i, s in enumerate(clean) if i not in late])
    full = PoseEstimator(FLIGHT)
    fly_stream(full, clean)

    # Assert: every duplicate and every late pose ignored as stale; the estimate is exactly that of the
    # clean sequence without the late poses, and within a millimetre of the whole clean sequence's
    assert verdicts.count(PoseVerdict.STALE) == duplicates + len(late)
    assert faulty.estimate(2.0) == reference.estimate(2.0)
    assert math.dist(faulty.estimate(2.0).position_m, full.estimate(2.0).position_m) < 0.001


def test_that_a_frozen_source_is_a_dropout_coasted_through() -> None:
    # Fixture: a vehicle moving at VELOCITY; from t = 1.0 s for 0.3 s the tracker repeats its last
    # pose with fresh stamps
    rng = np.random.default_rng(31)
    times = np.arange(0.0, 2.0, DT)
    positions = [tuple(float(v) for v in truth(t) + rng.normal(0.0, HOVER_NOISE_M, 3)) for t in times]
    frozen_from = 100
    for i in range(frozen_from + 1, frozen_from + 30):
        positions[i] = positions[frozen_from]
    estimator = PoseEstimator(FLIGHT)

    # Test
    verdicts = []
    ages = []
    for t, p in zip(times, positions, strict=True):
        verdicts.append(estimator.update(float(t), float(t), p, LEVEL))
        ages.append(estimator.estimate(float(t)).age_s)

    # Assert: the 29 repeats were not fused, the age grew through them as through a dropout,
    # and the estimate followed the truth, not the frozen pose
    assert verdicts[frozen_from + 1:frozen_from + 30] == [PoseVerdict.FROZEN] * 29
    assert verdicts.count(PoseVerdict.FUSED) == len(times) - 29
    assert ages[frozen_from + 29] == pytest.approx(0.29)
    assert ages[frozen_from + 30] == 0.0
    final = estimator.estimate(float(times[-1]))
    assert math.dist(final.position_m, tuple(truth(float(times[-1])))) < 3.0 * HOVER_NOISE_M


def test_that_an_exact_repeat_is_fused_where_the_source_may_repeat_itself() -> None:
    # Fixture: an autopilot's estimate publishes one solution twice
    estimator = PoseEstimator(EstimatorConfig(reject_repeats=False, gate_sigmas=math.inf))

    # Test
    verdicts = [estimator.update(t, t, (1.0, 1.0, 1.0), LEVEL) for t in (0.0, 0.01, 0.02)]

    # Assert
    assert verdicts == [PoseVerdict.FUSED] * 3


def test_that_a_jump_of_the_source_is_refused_then_relocked_on() -> None:
    # Fixture: hover; from t = 1.0 s every pose is 0.4 m east and 0.1 m up of where it was
    stream = hover_stream(2.0, 41)
    jump = np.array([0.4, 0.0, 0.1])
    jumped = [(t, tuple(float(v) for v in np.array(p) + (jump if t >= 1.0 - 1e-9 else 0.0))) for t, p in stream]
    estimator = PoseEstimator(FLIGHT)

    # Test
    verdicts = fly_stream(estimator, jumped)

    # Assert: refused for relock_after_s (0.2 s: 20 poses), re-locked on the 21st, fused after;
    # the estimate is where the source now says, and the offset is the jump
    first = 100
    assert verdicts[first:first + 20] == [PoseVerdict.OUTLIER] * 20
    assert verdicts[first + 20] is PoseVerdict.RELOCKED
    assert verdicts[first + 21:] == [PoseVerdict.FUSED] * (len(stream) - first - 21)
    assert math.dist(estimator.last_relock_offset_m, tuple(jump)) < 0.01
    assert math.dist(estimator.estimate(2.0).position_m, tuple(HOVER + jump)) < 3.0 * HOVER_NOISE_M


def test_that_random_outliers_never_relock() -> None:
    # Fixture: hover with 10 % of the poses 0.3 m off in a random direction, seeded
    stream = hover_stream(5.0, 51)
    rng = np.random.default_rng(52)
    wild = set()
    for i in range(10, len(stream)):
        if rng.random() < 0.1:
            d = rng.normal(size=3)
            t, p = stream[i]
            stream[i] = (t, tuple(float(v) for v in np.array(p) + 0.3 * d / np.linalg.norm(d)))
            wild.add(i)
    estimator = PoseEstimator(FLIGHT)

    # Test
    verdicts = fly_stream(estimator, stream)

    # Assert: exactly the wild ones refused, no re-lock, the estimate within noise
    assert {i for i, v in enumerate(verdicts) if v is PoseVerdict.OUTLIER} == wild
    assert PoseVerdict.RELOCKED not in verdicts
    assert math.dist(estimator.estimate(5.0).position_m, tuple(HOVER)) < 3.0 * HOVER_NOISE_M


def test_that_after_a_long_gap_the_physical_bound_still_refuses_an_impossible_pose() -> None:
    # Fixture: hover, then 1 s without poses (the covariance has grown: 10 sigma is metres);
    # the vehicle cannot fly faster than 1 m/s
    estimator = PoseEstimator(EstimatorConfig(max_speed_m_s=1.0))
    fly_stream(estimator, hover_stream(1.0, 61))

    # Test: 1 s later a pose 2 m away, then one 0.5 m away
    far = estimator.update(2.0, 2.0, tuple(float(v) for v in HOVER + (2.0, 0.0, 0.0)), LEVEL)
    near = estimator.update(2.01, 2.01, tuple(float(v) for v in HOVER + (0.5, 0.0, 0.0)), LEVEL)

    # Assert: 2 m in 1 s is faster than the vehicle flies; 0.5 m is not, and the covariance admits it
    assert far is PoseVerdict.OUTLIER
    assert near is PoseVerdict.FUSED


def test_that_without_the_gate_every_newer_pose_is_fused() -> None:
    # Fixture: the autopilot's estimate as pose: gated by its own filter already
    estimator = PoseEstimator(EstimatorConfig(gate_sigmas=math.inf, reject_repeats=False))
    fly_stream(estimator, hover_stream(1.0, 71))

    # Test: an EKF reset moves it half a metre
    verdict = estimator.update(1.0, 1.0, tuple(float(v) for v in HOVER + (0.0, 0.0, 0.5)), LEVEL)

    # Assert
    assert verdict is PoseVerdict.FUSED


AUTOPILOT = EstimatorConfig(gate_sigmas=math.inf, reject_repeats=False, follow_resets=True, max_speed_m_s=6.0)
"""As the offboard loop tunes it for an autopilot's estimate as pose."""


def test_that_an_autopilot_reset_is_followed_at_once_without_a_velocity_kick() -> None:
    # Fixture: hovering on the autopilot's estimate, which then resets 0.56 m up (PX4 SITL's EKF2 did)
    followed, fused = PoseEstimator(AUTOPILOT), PoseEstimator(EstimatorConfig(gate_sigmas=math.inf, reject_repeats=False))
    stream = hover_stream(1.0, 91)
    for estimator in (followed, fused):
        fly_stream(estimator, stream)
    reset = tuple(float(v) for v in HOVER + (0.0, 0.0, 0.56))
    # Test
    verdicts = [e.update(1.0, 1.0, reset, LEVEL) for e in (followed, fused)]
    after = [e.estimate(1.0) for e in (followed, fused)]
    # Assert: followed, the estimate is at once where the source says and its velocity still that of
    # a hover; fused as a measurement, the jump reads as metres per second of climb
    assert verdicts == [PoseVerdict.RESET, PoseVerdict.FUSED]
    assert math.dist(followed.last_reset_offset_m, (0.0, 0.0, 0.56)) < 0.01
    assert math.dist(after[0].position_m, reset) < 0.002
    assert math.hypot(*after[0].velocity_m_s) < 0.05
    assert after[1].velocity_m_s[2] > 1.0
    # ... and the stream goes on from there, fused as before
    assert [followed.update(1.0 + k * DT, 1.0 + k * DT, reset, LEVEL) for k in range(1, 4)] == [PoseVerdict.FUSED] * 3


def test_that_motion_the_vehicle_can_fly_is_no_reset() -> None:
    # Fixture: the autopilot's estimate of a vehicle flying 5 m/s (under the 6 m/s bound), in 80 Hz steps
    estimator = PoseEstimator(AUTOPILOT)
    # Test
    verdicts = [estimator.update(k / 80.0, k / 80.0, (5.0 * k / 80.0, 0.0, 1.0), LEVEL) for k in range(80)]
    # Assert
    assert verdicts == [PoseVerdict.FUSED] * 80
    assert estimator.last_reset_offset_m == (0.0, 0.0, 0.0)


def test_that_real_motion_the_model_does_not_predict_is_followed_not_refused() -> None:
    # Fixture: hover, then the vehicle is disarmed in flight: the input still says hover (zero
    # acceleration), the truth falls at g for 0.4 s
    stream = hover_stream(1.0, 81)
    rng = np.random.default_rng(82)
    falling = []
    for k in range(1, 41):
        t = 1.0 + k * DT
        drop = 0.5 * 9.81 * (k * DT) ** 2
        falling.append((t, tuple(float(v) for v in HOVER - (0.0, 0.0, drop) + rng.normal(0.0, HOVER_NOISE_M, 3))))
    estimator = PoseEstimator(FLIGHT)

    # Test
    fly_stream(estimator, stream)
    verdicts = fly_stream(estimator, falling)

    # Assert: every pose of the fall fused, and the estimate went down with it (within 5 cm
    # at the end, falling at 3.9 m/s)
    assert verdicts == [PoseVerdict.FUSED] * len(falling)
    assert abs(estimator.estimate(falling[-1][0]).position_m[2] - falling[-1][1][2]) < 0.05
