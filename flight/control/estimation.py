"""State estimation from motion-capture poses.

ATT_POS_MOCAP carries position and attitude but no velocity, and the seed
found Vicon-derived velocity "very noisy".  Each world axis gets a Kalman
filter of position, velocity and an acceleration bias, driven by the
acceleration the caller expects (the offboard loop: its thrust command along
the measured body axis, less gravity).  With the vehicle's own acceleration
explained by the input, little process noise is left to admit, so the
velocity is several times quieter than a constant-velocity filter's at the
same lag (about 5 against 14 mm/s here, with 2 mm mocap noise); the bias
learns what the input misses (an unknown mass, lift lost in a tilt).  The
filter handles irregular sample intervals and coasts through short dropouts
by prediction.  How long it may coast is the caller's policy (see ``age_s``).

Not every pose is fused: :meth:`PoseEstimator.update` says what it did with
each (:class:`PoseVerdict`).  Time is the capture stamp, never arrival order:
a pose not newer than the last one used (a duplicated or reordered packet, a
replayed frame) is ``STALE`` and ignored.  A pose exactly equal, position and
attitude, to the one before it is ``FROZEN`` and not fused: a noisy tracker
never repeats itself to the last bit, so a repeat is a stuck source (the same
pose sent with fresh stamps) and is treated as a dropout, coasted through and,
if long, the caller's pose timeout.  A pose outside the innovation gate is an
``OUTLIER``: farther from the prediction than ``gate_sigmas`` standard
deviations of the innovation (the filter's predicted position covariance plus
the measurement noise) and than ``gate_floor_m``, and not continuous with
the pose before it (that one fused, and this one no farther from it than the
vehicle can fly in between: ``max_speed_m_s`` times the time, plus
``gate_floor_m``); or, whatever the covariance says, farther than that
from the last fused estimate.  The second condition keeps real motion the
model did not predict (a vehicle disarmed in flight falling, a collision, a
gust): it moves continuously from pose to pose, where an outlier or a jump
leaps.  An outlier closer than that reach (11 cm at 100 Hz and 6 m/s) is
fused, and the filter's gain shrinks it.

A jump of the pose source (every later sample offset the same way: a tracker
re-calibrated, a rigid body re-identified) is rejected at first like an
outlier, but not forever: once the rejected samples have agreed with each
other (one offset, within ``relock_consistency_m``) for ``relock_after_s``,
the filter is moved onto them (``RELOCKED``, the offset in
:attr:`PoseEstimator.last_relock_offset_m`).  Refusing them for good would
leave the loop on a prediction that only drifts, which ends in the pose
timeout; re-locking keeps the loop closed on what the source now says, and
the caller decides what a frame that moved means for the flight (the offboard
loop lands from where the vehicle is, see :mod:`flight.offboard.control_loop`).
``relock_after_s`` is shorter than the offboard loop's pose timeout, so a jump
re-locks before it would fail safe as pose lost.

An autopilot's estimate is not gated (``gate_sigmas`` infinite): it is gated by
its own filter, and its resets are deliberate.  With ``follow_resets`` a pose
of it farther from the last fused one than the vehicle can fly in between
(the reach above) is such a reset (EKF2 moved its height 0.56 m in one sample
on PX4 SITL): the filter is moved onto it at once (``RESET``, the offset in
:attr:`PoseEstimator.last_reset_offset_m`), keeping its velocity and bias.
Fused as a measurement, the jump would read as metres per second of velocity
(3.4 m/s there, and the controller cut the thrust to nothing).  What a reset
means for the flight is the caller's (the offboard loop, in the air, lands from
where the vehicle is, as for a jump of the mocap).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from flight.frames import Quaternion, Vector3, euler_from_quaternion

__all__ = ["EstimatedState", "EstimatorConfig", "PoseEstimator", "PoseVerdict"]

# Capture stamps are sums of float steps: within this, a span has reached its length.
_TIME_TOLERANCE_S = 1e-9


@dataclass(frozen=True, slots=True)
class EstimatorConfig:
    """Tuning of :class:`PoseEstimator`.

    Attributes
    ----------
    measurement_noise_m:
        Standard deviation of the mocap position noise, m.
    acceleration_noise_m_s2:
        Standard deviation of the acceleration the input and the bias do not
        explain (white), m/s^2.  Larger trusts the measurements more (faster,
        noisier velocity).  The default suits a caller that gives the input
        (the offboard loop gives the acceleration its thrust command makes);
        without one, 2 m/s^2 or more.
    bias_noise_m_s2_per_sqrt_s:
        Random-walk intensity of the acceleration bias, m/s^2 per sqrt(s): how
        fast what the input misses may change.  0 with ``initial_bias_m_s2`` 0
        and no input is the plain constant-velocity filter.
    initial_bias_m_s2:
        Standard deviation of the bias before the first pose, m/s^2.
    gate_sigmas:
        A pose farther from the prediction than this many standard deviations
        of the innovation (and than ``gate_floor_m``) is an outlier; ``inf``
        turns the gate off (an autopilot's estimate, already gated by its own
        filter, whose resets are deliberate).
    gate_floor_m:
        Innovations up to this size are always fused, m: the gate never
        rejects what model error alone can explain, so a clean stream is never
        cut.
    max_speed_m_s:
        No vehicle flies faster: a pose farther from the last fused position
        than this speed times the time since, plus ``gate_floor_m``, is an
        outlier whatever the covariance says (after a long gap it has grown), m/s.
    relock_after_s:
        Rejected poses that agree on one offset for this long re-lock the
        filter onto them, s (on the capture clock).
    relock_consistency_m:
        How far the offsets of a run of rejected poses may stray from its
        first one and still count as one jump, m.
    reject_repeats:
        Treat a pose exactly equal to the one before it as a frozen source (a
        noisy tracker never repeats itself); off for a source that may
        legitimately repeat (an autopilot's estimate published faster than it
        is computed, a noiseless simulator truth at rest).
    follow_resets:
        With the gate off: move the filter at once onto a pose farther from
        the last fused one than ``max_speed_m_s`` times the time since, plus
        ``gate_floor_m`` (an autopilot's estimator reset), keeping the velocity
        and the bias, rather than fuse the jump as motion.
    """

    measurement_noise_m: float = 0.003
    acceleration_noise_m_s2: float = 0.5
    bias_noise_m_s2_per_sqrt_s: float = 0.1
    initial_bias_m_s2: float = 1.0
    gate_sigmas: float = 10.0
    gate_floor_m: float = 0.05
    max_speed_m_s: float = 20.0
    relock_after_s: float = 0.2
    relock_consistency_m: float = 0.03
    reject_repeats: bool = True
    follow_resets: bool = False


class PoseVerdict(enum.Enum):
    """What :meth:`PoseEstimator.update` did with one pose."""

    FUSED = "fused"
    STALE = "stale"
    """Capture time not newer than the last pose used: a duplicate, a reordered or replayed frame; ignored."""
    FROZEN = "frozen"
    """Exactly the pose before it again: a stuck source; not fused (a dropout)."""
    OUTLIER = "outlier"
    """Outside the innovation gate or the physical bound; not fused."""
    RELOCKED = "relocked"
    """The end of a run of rejected poses that agreed on one offset: the filter moved onto them, then fused."""
    RESET = "reset"
    """An ungated source jumped farther than the vehicle flies (its own reset): the filter moved onto it, then fused."""


@dataclass(frozen=True, slots=True)
class EstimatedState:
    """What the controller knows about the vehicle at ``time_s``.

    Attributes
    ----------
    time_s:
        Time the estimate refers to, on the offboard clock, s.
    position_m, velocity_m_s:
        ENU world frame.
    attitude:
        Body FLU to world ENU quaternion (w, x, y, z) of the last pose.
    yaw_rad:
        ENU heading of the last pose (counter-clockwise from east).
    age_s:
        Time since the last pose was received (0 right after one), s.
    bias_m_s2:
        The acceleration the filter has learned its input misses (ENU, m/s^2):
        what the thrust model gets wrong (mass, thrust curve, hover thrust),
        drag, steady wind.
    """

    time_s: float
    position_m: Vector3
    velocity_m_s: Vector3
    attitude: Quaternion
    yaw_rad: float
    age_s: float
    bias_m_s2: Vector3 = (0.0, 0.0, 0.0)


class _Filter:
    """Kalman filter of position, velocity and acceleration bias on x, y and z (plain floats, hot path).

    Per axis the state is ``(p, v, b)`` with ``p' = v``, ``v' = u + b + w``,
    ``b' = n``: ``u`` the acceleration the caller expects (its input), ``b``
    what that expectation misses and the filter learns (a wrong mass, a
    thrust curve off, lift lost in a tilt), ``w`` white acceleration noise,
    ``n`` the bias's random walk.  The three axes see the same capture times
    and noise, so their 3x3 covariances, and gains, are equal: kept and
    computed once.
    """

    __slots__ = ("bx", "by", "bz", "p00", "p01", "p02", "p11", "p12", "p22", "px", "py", "pz", "vx", "vy", "vz")

    def __init__(self, position: Vector3, velocity_var: float, position_var: float, bias_var: float) -> None:
        self.px, self.py, self.pz = position
        self.vx = self.vy = self.vz = 0.0
        self.bx = self.by = self.bz = 0.0
        self.p00, self.p01, self.p02 = position_var, 0.0, 0.0
        self.p11, self.p12 = velocity_var, 0.0
        self.p22 = bias_var

    def predicted(self, dt: float, q: float, u: Vector3) -> tuple[float, float, float, float]:
        """Position predicted ``dt`` ahead under input ``u``, and its variance per axis (before a correction)."""
        h = 0.5 * dt * dt
        ax, ay, az = u[0] + self.bx, u[1] + self.by, u[2] + self.bz
        a, b, c, d, e, f = self.p00, self.p01, self.p02, self.p11, self.p12, self.p22
        fp00 = a + dt * b + h * c
        fp01 = b + dt * d + h * e
        fp02 = c + dt * e + h * f
        var = fp00 + dt * fp01 + h * fp02 + q * h * h
        return (self.px + self.vx * dt + ax * h, self.py + self.vy * dt + ay * h,
                self.pz + self.vz * dt + az * h, var)

    def step(self, dt: float, q: float, qb: float, r: float, z: Vector3, u: Vector3) -> None:
        """Predict over ``dt`` under input ``u``, then correct with position ``z``.

        ``q`` and ``qb`` are the white-acceleration and bias random-walk
        intensities, ``r`` the position variance.
        """
        h = 0.5 * dt * dt
        # x <- F x + G u with F = [[1, dt, h], [0, 1, dt], [0, 0, 1]], G = (h, dt, 0).
        ax, ay, az = u[0] + self.bx, u[1] + self.by, u[2] + self.bz
        px = self.px + self.vx * dt + ax * h
        py = self.py + self.vy * dt + ay * h
        pz = self.pz + self.vz * dt + az * h
        vx = self.vx + ax * dt
        vy = self.vy + ay * dt
        vz = self.vz + az * dt
        # P <- F P F' + G G' q + diag(0, 0, qb dt).
        a, b, c, d, e, f = self.p00, self.p01, self.p02, self.p11, self.p12, self.p22
        fp00 = a + dt * b + h * c
        fp01 = b + dt * d + h * e
        fp02 = c + dt * e + h * f
        fp11 = d + dt * e
        fp12 = e + dt * f
        n00 = fp00 + dt * fp01 + h * fp02 + q * h * h
        n01 = fp01 + dt * fp02 + q * h * dt
        n02 = fp02
        n11 = fp11 + dt * fp12 + q * dt * dt
        n12 = fp12
        n22 = f + qb * dt
        # Correct with H = (1, 0, 0).
        s = n00 + r
        k0, k1, k2 = n00 / s, n01 / s, n02 / s
        ix, iy, iz = z[0] - px, z[1] - py, z[2] - pz
        self.px, self.py, self.pz = px + k0 * ix, py + k0 * iy, pz + k0 * iz
        self.vx, self.vy, self.vz = vx + k1 * ix, vy + k1 * iy, vz + k1 * iz
        self.bx += k2 * ix
        self.by += k2 * iy
        self.bz += k2 * iz
        self.p00, self.p01, self.p02 = (1.0 - k0) * n00, (1.0 - k0) * n01, (1.0 - k0) * n02
        self.p11, self.p12 = n11 - k1 * n01, n12 - k1 * n02
        self.p22 = n22 - k2 * n02


class PoseEstimator:
    """Position and velocity from timestamped mocap positions.

    Feed every pose with :meth:`update` (capture time on the vehicle's clock);
    ask for the estimate at any time with :meth:`estimate`, which predicts
    forward from the last pose (coasting through dropouts).
    """

    def __init__(self, config: EstimatorConfig | None = None) -> None:
        self._config = config or EstimatorConfig()
        self._filter: _Filter | None = None
        self._last_capture_s = 0.0
        self._last_receive_s = 0.0
        self._attitude: Quaternion = (1.0, 0.0, 0.0, 0.0)
        self._yaw_rad = 0.0
        self._previous: tuple[Vector3, Quaternion] | None = None  # the last pose received, fused or not
        self._newest_capture_s = -math.inf  # the newest capture seen, fused or not
        # A run of rejected poses that may be a jump: its first capture time, offset and count.
        self._run_start_s = 0.0
        self._run_offset: Vector3 | None = None
        self._run_count = 0
        self._relock_offset: Vector3 = (0.0, 0.0, 0.0)
        self._reset_offset: Vector3 = (0.0, 0.0, 0.0)
        self._fused_m: Vector3 = (0.0, 0.0, 0.0)  # the last position fused
        self._previous_fused = False  # whether the last pose received was fused

    @property
    def config(self) -> EstimatorConfig:
        """The tuning in use."""
        return self._config

    def configure(self, config: EstimatorConfig) -> None:
        """Use another tuning from the next pose on (the state and its covariance are kept)."""
        self._config = config

    @property
    def initialized(self) -> bool:
        """Whether at least one pose has been received."""
        return self._filter is not None

    @property
    def last_receive_s(self) -> float:
        """Offboard-clock time the last fused pose arrived, s."""
        return self._last_receive_s

    @property
    def last_relock_offset_m(self) -> Vector3:
        """How far the last re-lock moved the estimate, ENU m (zero before any)."""
        return self._relock_offset

    @property
    def last_reset_offset_m(self) -> Vector3:
        """How far the source's last reset moved the estimate (``follow_resets``), ENU m (zero before any)."""
        return self._reset_offset

    def update(self, capture_time_s: float, receive_time_s: float, position_m: Vector3, attitude: Quaternion,
               acceleration_m_s2: Vector3 = (0.0, 0.0, 0.0)) -> PoseVerdict:
        """Fuse one pose, unless it is stale, frozen or an outlier (see the module's docstring).

        Parameters
        ----------
        capture_time_s:
            When the pose was measured, on the pose source's clock, s.  Only
            differences between captures are used.
        receive_time_s:
            When it arrived, on the offboard clock, s.
        position_m:
            ENU position, m.
        attitude:
            Body FLU to world ENU quaternion (w, x, y, z).
        acceleration_m_s2:
            The acceleration the caller expects the vehicle to have had since
            the previous pose (ENU, m/s^2; for the offboard loop, that of its
            last thrust command), the filter's input.  Zero without one.

        Returns
        -------
        PoseVerdict
            What was done with the pose.
        """
        cfg = self._config
        r = cfg.measurement_noise_m * cfg.measurement_noise_m
        q = cfg.acceleration_noise_m_s2 * cfg.acceleration_noise_m_s2
        qb = cfg.bias_noise_m_s2_per_sqrt_s * cfg.bias_noise_m_s2_per_sqrt_s
        f = self._filter
        if f is None:
            self._filter = _Filter(position_m, 1.0, r, cfg.initial_bias_m_s2 * cfg.initial_bias_m_s2)
            self._accept(capture_time_s, receive_time_s, position_m, attitude)
            return PoseVerdict.FUSED
        dt = capture_time_s - self._last_capture_s
        if dt <= 0.0 or capture_time_s <= self._newest_capture_s:
            return PoseVerdict.STALE  # stale or duplicated sample: ignore, never rewind
        self._newest_capture_s = capture_time_s
        previous, self._previous = self._previous, (position_m, attitude)
        previous_fused, self._previous_fused = self._previous_fused, False
        if cfg.reject_repeats and previous == (position_m, attitude):
            return PoseVerdict.FROZEN
        verdict = PoseVerdict.FUSED
        if not math.isinf(cfg.gate_sigmas):
            px, py, pz, var = f.predicted(dt, q, acceleration_m_s2)
            offset = (position_m[0] - px, position_m[1] - py, position_m[2] - pz)
            innovation = math.hypot(*offset)
            reach = cfg.max_speed_m_s * dt + cfg.gate_floor_m  # the farthest the vehicle flies since
            jump = math.hypot(position_m[0] - f.px, position_m[1] - f.py, position_m[2] - f.pz)
            # Continuous with the pose before, itself fused: the vehicle moved there.
            continuous = previous_fused and math.dist(position_m, self._fused_m) <= reach
            gate = max(cfg.gate_sigmas * math.sqrt(var + r), cfg.gate_floor_m)
            if (innovation > gate and not continuous) or jump > reach:
                if not self._relock_due(capture_time_s, offset):
                    return PoseVerdict.OUTLIER
                # A jump of the source: move the filter onto it (the covariance is kept: the
                # offset is known to the consistency of the run), then fuse as usual.
                self._relock_offset = offset
                f.px, f.py, f.pz = f.px + offset[0], f.py + offset[1], f.pz + offset[2]
                verdict = PoseVerdict.RELOCKED
            self._run_offset = None
        elif cfg.follow_resets:
            reach = cfg.max_speed_m_s * dt + cfg.gate_floor_m
            if math.hypot(position_m[0] - f.px, position_m[1] - f.py, position_m[2] - f.pz) > reach:
                # The source's own reset: move the filter by what the prediction did not expect, so
                # that the fusion below sees no innovation and leaves velocity and bias as they were.
                px, py, pz, _ = f.predicted(dt, q, acceleration_m_s2)
                offset = (position_m[0] - px, position_m[1] - py, position_m[2] - pz)
                self._reset_offset = offset
                f.px, f.py, f.pz = f.px + offset[0], f.py + offset[1], f.pz + offset[2]
                verdict = PoseVerdict.RESET
        f.step(dt, q, qb, r, position_m, acceleration_m_s2)
        self._accept(capture_time_s, receive_time_s, position_m, attitude)
        return verdict

    def _accept(self, capture_time_s: float, receive_time_s: float, position_m: Vector3, attitude: Quaternion) -> None:
        self._last_capture_s = capture_time_s
        self._newest_capture_s = capture_time_s
        self._last_receive_s = receive_time_s
        self._previous = (position_m, attitude)
        self._fused_m = position_m
        self._previous_fused = True
        self._attitude = attitude
        self._yaw_rad = euler_from_quaternion(attitude)[2]

    def _relock_due(self, capture_time_s: float, offset: Vector3) -> bool:
        """Extend (or start) the run of rejected poses with this one; True once it is a jump to re-lock on."""
        cfg = self._config
        first = self._run_offset
        if first is None or math.dist(first, offset) > cfg.relock_consistency_m:
            self._run_offset, self._run_start_s, self._run_count = offset, capture_time_s, 1
            return False
        self._run_count += 1
        return capture_time_s - self._run_start_s >= cfg.relock_after_s - _TIME_TOLERANCE_S

    def estimate(self, time_s: float, acceleration_m_s2: Vector3 = (0.0, 0.0, 0.0)) -> EstimatedState:
        """The state at offboard time ``time_s``, predicted from the last pose.

        ``acceleration_m_s2`` is the acceleration the vehicle is expected to
        follow since then (the input, as for :meth:`update`); with the learned
        bias added, a dropout is dead-reckoned on it rather than on constant
        velocity.

        Raises
        ------
        RuntimeError
            No pose has been received yet.
        """
        f = self._filter
        if f is None:
            raise RuntimeError("no pose received yet")
        age = max(0.0, time_s - self._last_receive_s)
        if age > 0.0:
            h = 0.5 * age * age
            a0, a1, a2 = acceleration_m_s2[0] + f.bx, acceleration_m_s2[1] + f.by, acceleration_m_s2[2] + f.bz
            position = (f.px + f.vx * age + a0 * h, f.py + f.vy * age + a1 * h, f.pz + f.vz * age + a2 * h)
            velocity = (f.vx + a0 * age, f.vy + a1 * age, f.vz + a2 * age)
        else:
            position, velocity = (f.px, f.py, f.pz), (f.vx, f.vy, f.vz)
        return EstimatedState(
            time_s=time_s,
            position_m=position,
            velocity_m_s=velocity,
            attitude=self._attitude,
            yaw_rad=self._yaw_rad,
            age_s=age,
            bias_m_s2=(f.bx, f.by, f.bz),
        )

    @property
    def acceleration_bias_m_s2(self) -> Vector3:
        """What the filter has learned the input misses, ENU m/s^2 (zero before any pose)."""
        f = self._filter
        return (0.0, 0.0, 0.0) if f is None else (f.bx, f.by, f.bz)

    def position_std_m(self) -> float:
        """Position standard deviation of the filter per axis, m (inf before any pose)."""
        if self._filter is None:
            return math.inf
        return math.sqrt(self._filter.p00)
