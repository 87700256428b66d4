"""Time allocation and feasibility: how long each segment takes, and whether the vehicle can fly it.

Allocation:

* :func:`segment_times_from_speed` (re-exported from :mod:`flight.trajectory.polynomials`):
  the seed's rule, distance over an average speed;
* :func:`segment_times_from_limits`: a rest-to-rest trapezoidal velocity profile
  per segment under a speed and an acceleration limit (a lower bound on what a
  polynomial segment needs; :func:`fit_to_vehicle` stretches the rest).

Feasibility (:func:`check_feasibility`) samples the trajectory densely and
compares, at every sample, with the vehicle's planning limits:

* thrust: ``m |a + g e_z|`` against ``max_thrust_n * thrust_margin``;
* tilt: the angle of ``a + g e_z`` from the world vertical against ``max_tilt_deg``;
* speed: ``|v|`` against ``max_speed_m_s``.

Scaling every segment time by ``s`` leaves the path unchanged and divides
velocity by ``s`` and acceleration by ``s^2``.  With ``u = 1 / s^2`` the thrust
condition is a convex quadratic in ``u`` and the tilt condition is linear, both
feasible at ``u = 0`` (hover), so the smallest feasible ``s`` has a closed form
per sample; :func:`fit_to_vehicle` uses it, then verifies.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flight.errors import InfeasibleTrajectory
from flight.frames import Vector3
from flight.trajectory.piecewise import Trajectory
from flight.trajectory.polynomials import build, segment_times_from_speed
from flight.vehicle import GRAVITY_M_S2, VehicleProfile

__all__ = [
    "FeasibilityReport",
    "Violation",
    "check_feasibility",
    "fit_to_vehicle",
    "max_acceleration_m_s2",
    "segment_times_for_vehicle",
    "segment_times_from_limits",
    "segment_times_from_speed",
    "trajectory_summary",
]

_log = logging.getLogger(__name__)

_UNITS = {"thrust": "N", "tilt": "deg", "speed": "m/s"}


@dataclass(frozen=True, slots=True)
class Violation:
    """The first place a trajectory asks for more than the vehicle may give.

    Attributes
    ----------
    limit:
        ``"thrust"``, ``"tilt"`` or ``"speed"``.
    time_s:
        Time along the trajectory, s.
    position_m:
        Planned position there, ENU, m.
    value:
        What the trajectory needs there: thrust in N, tilt in degrees, speed in m/s.
    allowed:
        The limit in the same unit (thrust: ``max_thrust_n * thrust_margin``).
    """

    limit: str
    time_s: float
    position_m: Vector3
    value: float
    allowed: float

    @property
    def excess(self) -> float:
        """``value - allowed``, in the limit's unit."""
        return self.value - self.allowed

    @property
    def ratio(self) -> float:
        """``value / allowed``."""
        return self.value / self.allowed

    @property
    def unit(self) -> str:
        """Unit of ``value`` and ``allowed``."""
        return _UNITS[self.limit]

    def message(self) -> str:
        """One sentence naming the limit, where, and by how much."""
        x, y, z = self.position_m
        return (f"{self.limit} limit exceeded at t = {self.time_s:.3f} s, position "
                f"({x:.3f}, {y:.3f}, {z:.3f}) m: needs {self.value:.3f} {self.unit}, "
                f"allowed {self.allowed:.3f} {self.unit} (over by {self.excess:.3f} {self.unit}, "
                f"{100.0 * (self.ratio - 1.0):.1f}%)")


@dataclass(frozen=True, slots=True)
class FeasibilityReport:
    """Peaks of a sampled trajectory against a vehicle, and its first violation.

    Attributes
    ----------
    peak_speed_m_s:
        Largest planned speed, m/s.
    peak_acceleration_m_s2:
        Largest planned acceleration magnitude (gravity excluded), m/s^2.
    peak_thrust_ratio:
        Largest required thrust over available thrust (``max_thrust_n * thrust_margin``).
    peak_tilt_deg:
        Largest tilt of the thrust direction from vertical, degrees.
    violation:
        The earliest violated limit, or ``None`` when feasible.
    samples:
        How many instants were checked.
    """

    peak_speed_m_s: float
    peak_acceleration_m_s2: float
    peak_thrust_ratio: float
    peak_tilt_deg: float
    violation: Violation | None
    samples: int

    @property
    def feasible(self) -> bool:
        """Whether no limit is exceeded at any sample."""
        return self.violation is None


def max_acceleration_m_s2(vehicle: VehicleProfile) -> float:
    """Largest acceleration (m/s^2) the vehicle may be asked for in any direction.

    The smallest of: horizontal acceleration at the tilt limit ``g tan(tilt)``,
    horizontal acceleration at the thrust limit ``sqrt(A^2 - g^2)`` and upward
    acceleration ``A - g``, with ``A = max_thrust_n * thrust_margin / mass_kg``.

    Raises
    ------
    InfeasibleTrajectory
        The vehicle cannot even hover within its thrust margin.
    """
    available = _available_acceleration(vehicle)
    g = GRAVITY_M_S2
    tilt = g * math.tan(math.radians(vehicle.limits.max_tilt_deg))
    return min(tilt, math.sqrt(available**2 - g**2), available - g)


def _available_acceleration(vehicle: VehicleProfile) -> float:
    available = vehicle.max_thrust_n * vehicle.limits.thrust_margin / vehicle.mass_kg
    if available <= GRAVITY_M_S2:
        raise InfeasibleTrajectory(
            f"thrust limit: vehicle '{vehicle.name}' cannot hover within its thrust margin "
            f"({vehicle.max_thrust_n * vehicle.limits.thrust_margin:.3f} N available, "
            f"{vehicle.mass_kg * GRAVITY_M_S2:.3f} N needed); no time scaling can help")
    return available


def segment_times_from_limits(waypoints_m: ArrayLike, max_speed_m_s: float,
                              max_acceleration_m_s2: float,
                              min_segment_s: float = 0.5) -> NDArray[np.float64]:
    """Segment durations from a rest-to-rest trapezoidal profile per segment.

    A segment of length ``d`` takes ``d / v + v / a`` when it is long enough to
    reach ``v`` (``d >= v^2 / a``), else the triangular ``2 sqrt(d / a)``; each
    time is floored at ``min_segment_s``.

    Parameters
    ----------
    waypoints_m:
        ``(N, 3)`` waypoints, ENU, m.
    max_speed_m_s:
        Cruise speed limit, m/s, > 0.
    max_acceleration_m_s2:
        Acceleration limit, m/s^2, > 0.
    min_segment_s:
        Shortest allowed segment, s, > 0.

    Returns
    -------
    ``(N - 1,)`` durations, s.
    """
    for name, value in (("max_speed_m_s", max_speed_m_s),
                        ("max_acceleration_m_s2", max_acceleration_m_s2),
                        ("min_segment_s", min_segment_s)):
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be finite and > 0, got {value}")
    # Validates shape and finiteness; the distances are recomputed below.
    segment_times_from_speed(waypoints_m, max_speed_m_s, min_segment_s)
    points = np.asarray(waypoints_m, dtype=float)
    d = np.linalg.norm(np.diff(points, axis=0), axis=1)
    v, a = max_speed_m_s, max_acceleration_m_s2
    times = np.where(d >= v * v / a, d / v + v / a, 2.0 * np.sqrt(d / a))
    floored: NDArray[np.float64] = np.maximum(times, min_segment_s)
    return floored


def segment_times_for_vehicle(waypoints_m: ArrayLike, vehicle: VehicleProfile,
                              min_segment_s: float = 0.5) -> NDArray[np.float64]:
    """:func:`segment_times_from_limits` with the vehicle's speed limit and
    :func:`max_acceleration_m_s2`; ``(N - 1,)`` durations, s."""
    return segment_times_from_limits(waypoints_m, vehicle.limits.max_speed_m_s,
                                     max_acceleration_m_s2(vehicle), min_segment_s)


def _sample_times(traj: Trajectory, per_segment: int, max_step_s: float) -> NDArray[np.float64]:
    """Sample instants: ``per_segment`` (or more, to keep ``max_step_s``) per segment, knots included."""
    durations = traj.segment_times_s
    counts = np.maximum(per_segment, np.ceil(durations / max_step_s).astype(int))
    starts = np.repeat(traj.knots_s[:-1], counts)
    fraction = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    t = starts + np.repeat(durations / counts, counts) * fraction
    return np.append(t, traj.duration_s)


def _demands(velocity: NDArray[np.float64], acceleration: NDArray[np.float64],
             vehicle: VehicleProfile) -> tuple[NDArray[np.float64], ...]:
    """Speed (m/s), thrust (N), tilt (deg) and acceleration magnitude (m/s^2) per sample."""
    speed = np.linalg.norm(velocity, axis=1)
    specific = acceleration + np.array([0.0, 0.0, GRAVITY_M_S2])
    thrust = vehicle.mass_kg * np.linalg.norm(specific, axis=1)
    tilt = np.degrees(np.arctan2(np.hypot(specific[:, 0], specific[:, 1]), specific[:, 2]))
    return speed, thrust, tilt, np.linalg.norm(acceleration, axis=1)


def check_feasibility(traj: Trajectory, vehicle: VehicleProfile, samples_per_segment: int = 64,
                      max_step_s: float = 0.02) -> FeasibilityReport:
    """Sample ``traj`` densely and compare thrust, tilt and speed with ``vehicle``'s limits.

    Parameters
    ----------
    traj:
        The trajectory to check.
    vehicle:
        Mass, maximum thrust and planning limits (``limits.thrust_margin``,
        ``limits.max_tilt_deg``, ``limits.max_speed_m_s``).
    samples_per_segment:
        Fewest samples per segment.
    max_step_s:
        Largest time between samples, s.

    Returns
    -------
    Peaks over all samples, and the earliest violation if any.
    """
    if samples_per_segment < 1 or not (math.isfinite(max_step_s) and max_step_s > 0):
        raise ValueError("samples_per_segment must be >= 1 and max_step_s finite and > 0")
    t = _sample_times(traj, samples_per_segment, max_step_s)
    speed, thrust, tilt, acc = _demands(traj.evaluate(t, 1), traj.evaluate(t, 2), vehicle)
    limits = vehicle.limits
    available = vehicle.max_thrust_n * limits.thrust_margin
    checks = (("thrust", thrust, available), ("tilt", tilt, limits.max_tilt_deg),
              ("speed", speed, limits.max_speed_m_s))
    first: Violation | None = None
    for name, value, allowed in checks:
        over = np.flatnonzero(value > allowed)
        if over.size and (first is None or t[over[0]] < first.time_s):
            i = int(over[0])
            position = tuple(float(p) for p in traj.evaluate(t[i:i + 1], 0)[0])
            first = Violation(name, float(t[i]), position, float(value[i]), float(allowed))  # type: ignore[arg-type]
    return FeasibilityReport(
        peak_speed_m_s=float(speed.max()),
        peak_acceleration_m_s2=float(acc.max()),
        peak_thrust_ratio=float(thrust.max() / available),
        peak_tilt_deg=float(tilt.max()),
        violation=first,
        samples=int(t.size),
    )


def _required_scale(traj: Trajectory, vehicle: VehicleProfile, samples_per_segment: int,
                    max_step_s: float) -> float:
    """Smallest time scale ``s >= 1`` that makes every sample feasible (closed form)."""
    t = _sample_times(traj, samples_per_segment, max_step_s)
    v, a = traj.evaluate(t, 1), traj.evaluate(t, 2)
    g = GRAVITY_M_S2
    available = _available_acceleration(vehicle)
    scale = max(1.0, float(np.linalg.norm(v, axis=1).max()) / vehicle.limits.max_speed_m_s)
    a2 = np.sum(a * a, axis=1)
    az = a[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        # Thrust: |a|^2 u^2 + 2 g a_z u + g^2 - A^2 <= 0, positive root.
        u_thrust = (-g * az + np.sqrt(g * g * az * az + a2 * (available**2 - g * g))) / a2
        # Tilt: u (|a_xy| - tan(tilt) a_z) <= tan(tilt) g.
        tan_tilt = math.tan(math.radians(vehicle.limits.max_tilt_deg))
        k = np.hypot(a[:, 0], a[:, 1]) - tan_tilt * az
        u_tilt = np.where(k > 0, tan_tilt * g / k, np.inf)
    u = min(float(np.nanmin(np.where(a2 > 0, u_thrust, np.inf))), float(u_tilt.min()))
    if math.isfinite(u):
        scale = max(scale, 1.0 / math.sqrt(u))
    return scale


def fit_to_vehicle(kind: str, waypoints_m: ArrayLike, segment_times_s: ArrayLike,
                   vehicle: VehicleProfile, time_scaling: Literal["auto", "off"] = "auto",
                   yaw_rad: float = 0.0, samples_per_segment: int = 64,
                   max_step_s: float = 0.02) -> Trajectory:
    """Build a trajectory and make sure the vehicle can fly it.

    With ``time_scaling="auto"`` every segment time is multiplied by the smallest
    factor ``s >= 1`` that makes the sampled trajectory feasible; a feasible
    trajectory is returned unchanged.  With ``"off"`` an infeasible trajectory is
    refused.

    Parameters
    ----------
    kind:
        ``"quintic"``, ``"cubic"`` or ``"minsnap"``.
    waypoints_m:
        ``(N, 3)`` waypoints, ENU, m.
    segment_times_s:
        ``(N - 1,)`` segment durations before scaling, s.
    vehicle:
        The vehicle whose limits apply.
    time_scaling:
        ``"auto"`` or ``"off"``.
    yaw_rad:
        Constant heading, rad.
    samples_per_segment, max_step_s:
        Sampling density, as for :func:`check_feasibility`.

    Raises
    ------
    InfeasibleTrajectory
        ``"off"`` and a limit is exceeded; or the vehicle cannot hover within its
        thrust margin.  The message names the limit, the time, the position and
        the excess.
    """
    if time_scaling not in ("auto", "off"):
        raise ValueError(f"time_scaling must be 'auto' or 'off', got {time_scaling!r}")
    traj = build(kind, waypoints_m, segment_times_s, yaw_rad)
    report = check_feasibility(traj, vehicle, samples_per_segment, max_step_s)
    if report.violation is None:
        return traj
    if time_scaling == "off":
        raise InfeasibleTrajectory(f"{kind} trajectory is infeasible for vehicle '{vehicle.name}': "
                                   f"{report.violation.message()}; slow it down or set "
                                   f"time_scaling: auto")
    times = np.asarray(segment_times_s, dtype=float) * np.ones(np.asarray(waypoints_m).shape[0] - 1)
    total = 1.0
    for _ in range(8):
        # Samples of the stretched trajectory fall at the same fractions of each
        # segment unless max_step_s adds some, so this converges in one or two passes.
        step = _required_scale(traj, vehicle, samples_per_segment, max_step_s) * (1.0 + 1e-9)
        total *= step
        traj = build(kind, waypoints_m, times * total, yaw_rad)
        report = check_feasibility(traj, vehicle, samples_per_segment, max_step_s)
        if report.violation is None:
            _log.info("stretched %s trajectory by %.4f to %.3f s for vehicle %s",
                      kind, total, traj.duration_s, vehicle.name)
            return traj
    assert report.violation is not None
    raise InfeasibleTrajectory(f"{kind} trajectory stays infeasible for vehicle '{vehicle.name}' "
                               f"after stretching time by {total:.3f}: {report.violation.message()}")


def trajectory_summary(traj: Trajectory, vehicle: VehicleProfile,
                       samples: int | None = None) -> dict[str, Any]:
    """JSON-ready introspection of a trajectory (``flight plan --json --samples N``).

    Returns
    -------
    A dict with ``knots_s`` (waypoint times, s), ``trajectory_duration_s``,
    ``peak_speed_m_s``, ``peak_acceleration_m_s2``, ``peak_thrust_ratio``
    (required over available thrust), ``peak_tilt_deg``, and, when ``samples``
    is given, ``samples``: ``{"t": [...], "position": [[x, y, z], ...], "velocity",
    "acceleration", "jerk", "snap"}`` at ``samples`` uniformly spaced times over
    the whole trajectory (ENU, SI units).  Only plain floats, lists and dicts.
    """
    report = check_feasibility(traj, vehicle)
    summary: dict[str, Any] = {
        "knots_s": [float(k) for k in traj.knots_s],
        "trajectory_duration_s": traj.duration_s,
        "peak_speed_m_s": report.peak_speed_m_s,
        "peak_acceleration_m_s2": report.peak_acceleration_m_s2,
        "peak_thrust_ratio": report.peak_thrust_ratio,
        "peak_tilt_deg": report.peak_tilt_deg,
    }
    if samples is not None:
        if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
            raise ValueError(f"samples must be an integer >= 1, got {samples!r}")
        t = np.linspace(0.0, traj.duration_s, samples)
        names = ("position", "velocity", "acceleration", "jerk", "snap")
        summary["samples"] = {"t": t.tolist(),
                              **{name: traj.evaluate(t, d).tolist() for d, name in enumerate(names)}}
    return summary
