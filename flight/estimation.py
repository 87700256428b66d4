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


class _Filter:
    """Constant-velocity Kalman filter on x, y and z (plain floats, hot path).

    The three axes see the same capture times and noise, so their 2x2
    covariances, and gains, are equal: kept and computed once.
    """

    __slots__ = ("p00", "p01", "p11", "px", "py", "pz", "vx", "vy", "vz")

    def __init__(self, position: Vector3, velocity_var: float, position_var: float) -> None:
        self.px, self.py, self.pz = position
        self.vx = self.vy = self.vz = 0.0
        self.p00 = position_var
        self.p01 = 0.0
        self.p11 = velocity_var

    def step(self, dt: float, q: float, r: float, z: Vector3) -> None:
        """Predict over ``dt`` (white-acceleration noise ``q``), then correct with position ``z`` (variance ``r``)."""
        # x <- F x with F = [[1, dt], [0, 1]]; P <- F P F' + Q.
        px = self.px + self.vx * dt
        py = self.py + self.vy * dt
        pz = self.pz + self.vz * dt
        dt2 = dt * dt
        p00 = self.p00 + dt * (2.0 * self.p01 + dt * self.p11) + q * dt2 * dt2 * 0.25
        p01 = self.p01 + dt * self.p11 + q * dt2 * dt * 0.5
        p11 = self.p11 + q * dt2
        s = p00 + r
        k0 = p00 / s
        k1 = p01 / s
        ix, iy, iz = z[0] - px, z[1] - py, z[2] - pz
        self.px = px + k0 * ix
        self.py = py + k0 * iy
        self.pz = pz + k0 * iz
        self.vx += k1 * ix
        self.vy += k1 * iy
        self.vz += k1 * iz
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
        self._filter: _Filter | None = None
        self._last_capture_s = 0.0
        self._last_receive_s = 0.0
        self._attitude: Quaternion = (1.0, 0.0, 0.0, 0.0)
        self._yaw_rad = 0.0

    @property
    def initialized(self) -> bool:
        """Whether at least one pose has been received."""
        return self._filter is not None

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
        if self._filter is None:
            self._filter = _Filter(position_m, 1.0, r)
        else:
            dt = capture_time_s - self._last_capture_s
            if dt <= 0.0:
                return  # stale or duplicated sample: ignore, never rewind
            self._filter.step(dt, q, r, position_m)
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
        f = self._filter
        if f is None:
            raise RuntimeError("no pose received yet")
        age = max(0.0, time_s - self._last_receive_s)
        if age > 0.0:
            h = 0.5 * age * age
            a0, a1, a2 = acceleration_m_s2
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
        )

    def position_std_m(self) -> float:
        """Position standard deviation of the filter per axis, m (inf before any pose)."""
        if self._filter is None:
            return math.inf
        return math.sqrt(self._filter.p00)
