"""State estimation from motion-capture poses.

ATT_POS_MOCAP carries position and attitude but no velocity, and the seed
found Vicon-derived velocity "very noisy".  Each world axis gets a
constant-velocity Kalman filter (position measured, white-acceleration
process noise), which gives a smooth velocity, handles irregular sample
intervals, and coasts through short dropouts by prediction alone.  How long
it may coast is the caller's policy (see ``age_s``).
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
        Standard deviation of the unmodelled acceleration (white), m/s^2.
        Larger trusts the measurements more (faster, noisier velocity).
    """

    measurement_noise_m: float = 0.003
    acceleration_noise_m_s2: float = 2.0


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
    """

    time_s: float
    position_m: Vector3
    velocity_m_s: Vector3
    attitude: Quaternion
    yaw_rad: float
    age_s: float


class _AxisFilter:
    """Constant-velocity Kalman filter on one axis (plain floats, hot path)."""

    __slots__ = ("p", "p00", "p01", "p11", "v")

    def __init__(self, position: float, velocity_var: float, position_var: float) -> None:
        self.p = position
        self.v = 0.0
        self.p00 = position_var
        self.p01 = 0.0
        self.p11 = velocity_var

    def predict(self, dt: float, q: float) -> None:
        # x <- F x with F = [[1, dt], [0, 1]]; P <- F P F' + Q (white-acceleration Q).
        self.p += self.v * dt
        dt2 = dt * dt
        p00 = self.p00 + dt * (2.0 * self.p01 + dt * self.p11) + q * dt2 * dt2 * 0.25
        p01 = self.p01 + dt * self.p11 + q * dt2 * dt * 0.5
        self.p11 += q * dt2
        self.p00, self.p01 = p00, p01

    def correct(self, z: float, r: float) -> None:
        s = self.p00 + r
        k0 = self.p00 / s
        k1 = self.p01 / s
        innovation = z - self.p
        self.p += k0 * innovation
        self.v += k1 * innovation
        p00, p01, p11 = self.p00, self.p01, self.p11
        self.p00 = (1.0 - k0) * p00
        self.p01 = (1.0 - k0) * p01
        self.p11 = p11 - k1 * p01


class PoseEstimator:
    """Position and velocity from timestamped mocap positions.

    Feed every pose with :meth:`update` (capture time on the vehicle's clock);
    ask for the estimate at any time with :meth:`estimate`, which predicts
    forward from the last pose (coasting through dropouts).
    """

    def __init__(self, config: EstimatorConfig | None = None) -> None:
        self._config = config or EstimatorConfig()
        self._axes: tuple[_AxisFilter, _AxisFilter, _AxisFilter] | None = None
        self._last_capture_s = 0.0
        self._last_receive_s = 0.0
        self._attitude: Quaternion = (1.0, 0.0, 0.0, 0.0)
        self._yaw_rad = 0.0

    @property
    def initialized(self) -> bool:
        """Whether at least one pose has been received."""
        return self._axes is not None

    @property
    def last_receive_s(self) -> float:
        """Offboard-clock time the last pose arrived, s."""
        return self._last_receive_s

    def update(self, capture_time_s: float, receive_time_s: float, position_m: Vector3, attitude: Quaternion) -> None:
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
        """
        cfg = self._config
        r = cfg.measurement_noise_m * cfg.measurement_noise_m
        q = cfg.acceleration_noise_m_s2 * cfg.acceleration_noise_m_s2
        if self._axes is None:
            self._axes = (
                _AxisFilter(position_m[0], 1.0, r),
                _AxisFilter(position_m[1], 1.0, r),
                _AxisFilter(position_m[2], 1.0, r),
            )
        else:
            dt = capture_time_s - self._last_capture_s
            if dt <= 0.0:
                return  # stale or duplicated sample: ignore, never rewind
            for axis, z in zip(self._axes, position_m):
                axis.predict(dt, q)
                axis.correct(z, r)
        self._last_capture_s = capture_time_s
        self._last_receive_s = receive_time_s
        self._attitude = attitude
        self._yaw_rad = euler_from_quaternion(attitude)[2]

    def estimate(self, time_s: float, acceleration_m_s2: Vector3 = (0.0, 0.0, 0.0)) -> EstimatedState:
        """The state at offboard time ``time_s``, predicted from the last pose.

        ``acceleration_m_s2`` is the acceleration the vehicle is believed to
        follow since then (the controller's last command, ENU); through a
        dropout this dead-reckons better than constant velocity.

        Raises
        ------
        RuntimeError
            No pose has been received yet.
        """
        if self._axes is None:
            raise RuntimeError("no pose received yet")
        age = max(0.0, time_s - self._last_receive_s)
        ax, ay, az = self._axes
        if age > 0.0:
            h = 0.5 * age * age
            a0, a1, a2 = acceleration_m_s2
            position = (ax.p + ax.v * age + a0 * h, ay.p + ay.v * age + a1 * h, az.p + az.v * age + a2 * h)
            velocity = (ax.v + a0 * age, ay.v + a1 * age, az.v + a2 * age)
        else:
            position, velocity = (ax.p, ay.p, az.p), (ax.v, ay.v, az.v)
        return EstimatedState(
            time_s=time_s,
            position_m=position,
            velocity_m_s=velocity,
            attitude=self._attitude,
            yaw_rad=self._yaw_rad,
            age_s=age,
        )

    def position_std_m(self) -> float:
        """Largest per-axis position standard deviation of the filter, m (inf before any pose)."""
        if self._axes is None:
            return math.inf
        return math.sqrt(max(a.p00 for a in self._axes))
