"""The autopilot's estimate as the offboard side sees it: the truth plus a seeded, coloured error.

A real autopilot's LOCAL_POSITION_NED is its estimator's output, not the truth. PX4 SITL's SIH
quadrotor flies on EKF2 fed by SIH's simulated GNSS, baro and IMU; measured against SIH's ground
truth in a 150 s hover (``benchmarks/fidelity.py estimate``), its position wanders 7-16 cm per
axis with correlation times of 2-4 s, and its velocity error (10-24 cm/s) moves with the position
error (correlation 0.85-0.93), not as its derivative. The offboard controller, flying that
estimate, chases the velocity error: that, not the airframe, is most of PX4 SIH's tracking error.

The model, per axis ``i`` (ENU): a first-order Gauss-Markov process low-passed once more with
the same time constant ``T_i`` (a second-order process: smooth, as an estimator's output is;
a first-order one would step by a centimetre every 10 ms and the stack's filter would read
metres per second into it), stepped every ``h = step_s`` of simulated time::

    u_i(t + h) = a u_i(t) + sqrt(1 - a^2) w,    a = exp(-h / T_i),  w ~ N(0, 1)
    g_i(t + h) = a g_i(t) + (1 - a) u_i(t)      (variance (1 + a^2) / (1 + a)^2, about 1/2)
    position error = position_sd_i g_i / sd(g),   velocity error = velocity_sd_i g_i / sd(g)

Its autocorrelation is ``(1 + t/T) exp(-t/T)``, which falls to 1/e at ``t = 2.146 T``: the
``correlation_time_s`` given is that time. Measured on PX4 SIH, the error's spectrum falls as
``f^-4`` above about 0.15 Hz (0.3 cm rms between 1 and 3 Hz, 0.1 cm above 3 Hz), as this does.

The error is there from the start and holds still while the vehicle is on the ground (see
:meth:`EstimateError.advance`).
It is drawn from a random stream of its own (seeded from the emulator's seed), so flights that
do not read LOCAL_POSITION_NED (mocap as pose) are the same with it or without it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from flight.frames import Vector3

__all__ = ["EstimateError", "EstimateErrorConfig", "FrozenEstimate"]

_ONE_OVER_E = 2.146193
"""``t / T`` at which ``(1 + t/T) exp(-t/T)`` is ``1/e``."""


@dataclass(frozen=True, slots=True)
class EstimateErrorConfig:
    """The estimate's error model (ENU axes; all zero: the estimate is the truth).

    Attributes
    ----------
    position_sd_m:
        Standard deviation of the position error per axis, m.
    velocity_sd_m_s:
        Standard deviation of the velocity error per axis, m/s (moving with the position's).
    correlation_time_s:
        Correlation time of the error per axis, s.
    step_s:
        Simulated time between two draws, s.
    body_frame:
        The first two axes of ``position_sd_m``, ``velocity_sd_m_s`` and ``correlation_time_s``
        are the vehicle's forward and left, not east and north: the error turns with the
        vehicle's heading (at heading 0, facing east, the two are the same).
    """

    position_sd_m: Vector3 = (0.0, 0.0, 0.0)
    velocity_sd_m_s: Vector3 = (0.0, 0.0, 0.0)
    correlation_time_s: Vector3 = (1.0, 1.0, 1.0)
    step_s: float = 0.01
    body_frame: bool = False
    freezes: tuple[tuple[float, float], ...] = ()
    """Fault injection: ``(start_s, duration_s)`` windows in which the horizontal estimate holds
    the position it had at the start and reports zero horizontal velocity, whatever the vehicle
    does (an estimator that stopped taking its GNSS and lost its way; height keeps working)."""
    resets: tuple[tuple[float, float, float, float], ...] = ()
    """Fault injection: ``(t_s, dx, dy, dz)``: from ``t_s`` on the estimate's position is moved by
    this much more (ENU, m) in one step, its velocity not (an estimator reset: EKF2 switching its
    height source moved PX4 SITL's height 0.56 m in one sample)."""

    def __post_init__(self) -> None:
        for name in ("position_sd_m", "velocity_sd_m_s", "correlation_time_s"):
            values = getattr(self, name)
            if len(values) != 3 or not all(math.isfinite(v) and v >= 0.0 for v in values):
                raise ValueError(f"estimate error {name} must be three finite numbers >= 0, got {values}")
        if not all(t > 0.0 for t in self.correlation_time_s) or not self.step_s > 0.0:
            raise ValueError("estimate error correlation times and step must be > 0")
        for window in self.freezes:
            if len(window) != 2 or not (math.isfinite(window[0]) and window[0] >= 0.0 and window[1] > 0.0):
                raise ValueError(f"an estimate freeze is (start_s >= 0, duration_s > 0), got {window}")
        for reset in self.resets:
            if len(reset) != 4 or not all(math.isfinite(v) for v in reset) or reset[0] < 0.0:
                raise ValueError(f"an estimate reset is (t_s >= 0, dx, dy, dz), finite, got {reset}")

    @property
    def active(self) -> bool:
        return any(self.position_sd_m) or any(self.velocity_sd_m_s) or bool(self.freezes) or bool(self.resets)

    def resets_done(self, time_s: float) -> tuple[tuple[float, float, float, float], ...]:
        """The resets injected up to ``time_s``."""
        return tuple(r for r in self.resets if r[0] <= time_s)

    def reset_offset(self, time_s: float) -> Vector3:
        """The sum of the resets injected up to ``time_s``, ENU m."""
        done = self.resets_done(time_s)
        return (sum(r[1] for r in done), sum(r[2] for r in done), sum(r[3] for r in done))

    def frozen(self, time_s: float) -> bool:
        """Whether a freeze window holds at ``time_s``."""
        return any(start <= time_s < start + duration for start, duration in self.freezes)


class EstimateError:
    """The error process of :class:`EstimateErrorConfig`, advanced with simulated time."""

    def __init__(self, config: EstimateErrorConfig, seed: int) -> None:
        self.config = config
        self._rng = np.random.default_rng([seed, 0x657374])  # its own stream: "est"
        a = np.exp(-config.step_s * _ONE_OVER_E / np.asarray(config.correlation_time_s, dtype=float))
        self._a, self._b = a, np.sqrt(1.0 - a * a)
        # Drawn from the stationary distribution (Cov(u, g) = a / (1 + a)): the estimator has its
        # error from the start, held while the vehicle rests on the ground.
        z = self._rng.standard_normal((2, 3))
        self._u = z[0]
        self._g = a / (1.0 + a) * z[0] + z[1] / (1.0 + a)
        self._steps = 0
        scale = (1.0 + a) / np.sqrt(1.0 + a * a)  # 1 / sd(g)
        self._position = np.asarray(config.position_sd_m, dtype=float) * scale
        self._velocity = np.asarray(config.velocity_sd_m_s, dtype=float) * scale
        self.position_m: Vector3 = (0.0, 0.0, 0.0)
        self.velocity_m_s: Vector3 = (0.0, 0.0, 0.0)
        self._update()

    def advance(self, time_s: float, *, airborne: bool = True) -> None:
        """Step the process up to ``time_s`` of simulated time (whole steps; never backwards).

        On the ground the error holds still: a vehicle at rest gives its estimator zero velocity
        to fuse (PX4 passes the stack's pre-flight check, 3 cm for 1 s, on it).
        """
        target = math.floor(time_s / self.config.step_s + 1e-9)
        if target <= self._steps:
            return
        if not airborne:
            self._steps = target
            return
        u, g, a, b, rng = self._u, self._g, self._a, self._b, self._rng
        for _ in range(target - self._steps):
            g = a * g + (1.0 - a) * u
            u = a * u + b * rng.standard_normal(3)
        self._u, self._g = u, g
        self._steps = target
        self._update()

    def in_world(self, yaw_rad: float) -> tuple[Vector3, Vector3]:
        """The position and velocity errors in the world's axes (ENU) for a vehicle heading ``yaw_rad``
        (ENU, 0 east): turned by the heading when the model is the vehicle's
        (:attr:`EstimateErrorConfig.body_frame`), else as they are."""
        if not self.config.body_frame:
            return self.position_m, self.velocity_m_s
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        (px, py, pz), (vx, vy, vz) = self.position_m, self.velocity_m_s
        return (c * px - s * py, s * px + c * py, pz), (c * vx - s * vy, s * vx + c * vy, vz)

    def _update(self) -> None:
        p, v = self._position * self._g, self._velocity * self._g
        self.position_m = (float(p[0]), float(p[1]), float(p[2]))
        self.velocity_m_s = (float(v[0]), float(v[1]), float(v[2]))


class FrozenEstimate:
    """The horizontal estimate held through a freeze window (:attr:`EstimateErrorConfig.freezes`)."""

    def __init__(self) -> None:
        self.held: tuple[float, float] | None = None
        self.frames = 0
        """Instants (simulated times) at which the estimate was reported frozen so far: one per
        instant however many messages (LOCAL_POSITION_NED, ODOMETRY, ...) carried it."""
        self._last_s: float | None = None

    def apply(self, frozen: bool, position: Vector3, velocity: Vector3, now_s: float) -> tuple[Vector3, Vector3]:
        """``position`` and ``velocity`` as reported at ``now_s``: held in x and y while ``frozen``."""
        if not frozen:
            self.held = None
            return position, velocity
        if self.held is None:
            self.held = (position[0], position[1])
        if now_s != self._last_s:
            self._last_s = now_s
            self.frames += 1
        return (self.held[0], self.held[1], position[2]), (0.0, 0.0, velocity[2])
