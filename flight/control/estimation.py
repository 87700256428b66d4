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
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from flight.frames import Quaternion, Vector3, euler_from_quaternion

__all__ = ["EstimatedState", "EstimatorConfig", "PoseEstimator"]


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
    """

    measurement_noise_m: float = 0.003
    acceleration_noise_m_s2: float = 0.5
    bias_noise_m_s2_per_sqrt_s: float = 0.1
    initial_bias_m_s2: float = 1.0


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
        """Offboard-clock time the last pose arrived, s."""
        return self._last_receive_s

    def update(self, capture_time_s: float, receive_time_s: float, position_m: Vector3, attitude: Quaternion,
               acceleration_m_s2: Vector3 = (0.0, 0.0, 0.0)) -> None:
        """Fuse one pose.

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
        """
        cfg = self._config
        r = cfg.measurement_noise_m * cfg.measurement_noise_m
        q = cfg.acceleration_noise_m_s2 * cfg.acceleration_noise_m_s2
        qb = cfg.bias_noise_m_s2_per_sqrt_s * cfg.bias_noise_m_s2_per_sqrt_s
        if self._filter is None:
            self._filter = _Filter(position_m, 1.0, r, cfg.initial_bias_m_s2 * cfg.initial_bias_m_s2)
        else:
            dt = capture_time_s - self._last_capture_s
            if dt <= 0.0:
                return  # stale or duplicated sample: ignore, never rewind
            self._filter.step(dt, q, qb, r, position_m, acceleration_m_s2)
        self._last_capture_s = capture_time_s
        self._last_receive_s = receive_time_s
        self._attitude = attitude
        self._yaw_rad = euler_from_quaternion(attitude)[2]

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
