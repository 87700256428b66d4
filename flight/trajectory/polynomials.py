"""Trajectory generators: piecewise polynomials through waypoints (a
:class:`~flight.trajectory.piecewise.Trajectory`), sampled by the control loop.

The kinds (seed Section III, plus minimum snap):

* ``quintic``: eq. (8)-(12), one 5th-order polynomial per segment with zero
  velocity and acceleration at every waypoint (the vehicle stops at each one);
* ``cubic``: eq. (13)-(18), the clamped C2 cubic spline: zero velocity at the
  start and end, position, velocity and acceleration continuous inside;
* ``minsnap``: 7th order, minimising the integral of squared snap, rest-to-rest
  (velocity, acceleration and jerk zero at both ends), C6 at interior waypoints
  (Richter, Bry and Roy's unconstrained formulation, solved as a banded system).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import CubicSpline
from scipy.linalg.lapack import dgbtrf, dgbtrs

from flight.trajectory.piecewise import _DUPLICATE_M, _FACTORS, KINDS, Trajectory, _frozen

__all__ = ["build", "cubic", "minsnap", "quintic", "segment_times_from_speed"]


def _prepare(waypoints_m: ArrayLike, segment_times_s: ArrayLike
             ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Validate, then drop consecutive duplicate waypoints together with their segments.

    A zero-length segment carries no motion: removing it (and its time) keeps the
    splines free of artificial loops and the maths free of division by zero.  If
    every waypoint is the same point, one stationary segment of the total time
    is kept.
    """
    points = np.asarray(waypoints_m, dtype=float)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"waypoints_m must have shape (N, 3), got {points.shape}")
    if points.shape[0] < 2:
        raise ValueError(f"a trajectory needs at least 2 waypoints, got {points.shape[0]}")
    if not np.all(np.isfinite(points)):
        bad = int(np.argwhere(~np.isfinite(points))[0, 0])
        raise ValueError(f"waypoint {bad} is not finite: {points[bad].tolist()}")
    times = np.asarray(segment_times_s, dtype=float)
    if times.ndim == 0:
        times = np.full(points.shape[0] - 1, float(times))
    if times.shape != (points.shape[0] - 1,):
        raise ValueError(f"need {points.shape[0] - 1} segment times for {points.shape[0]} "
                         f"waypoints, got shape {times.shape}")
    if not np.all(np.isfinite(times)) or np.any(times <= 0):
        bad = int(np.argwhere(~(np.isfinite(times) & (times > 0)))[0, 0])
        raise ValueError(f"segment times must be finite and > 0 s; segment {bad} has {times[bad]}")
    moving = np.linalg.norm(np.diff(points, axis=0), axis=1) > _DUPLICATE_M
    if not np.any(moving):
        return points[[0, -1]], np.array([times.sum()])
    keep = np.concatenate(([True], moving))
    return points[keep], times[moving]


def _knots(times: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.concatenate(([0.0], np.cumsum(times)))


def _with_yaw(coef_xyz: NDArray[np.float64], yaw_rad: float) -> NDArray[np.float64]:
    """Append a constant-yaw row to ``(S, 3, n)`` coefficients."""
    if not math.isfinite(yaw_rad):
        raise ValueError(f"yaw_rad must be finite, got {yaw_rad}")
    coef = np.zeros((coef_xyz.shape[0], 4, coef_xyz.shape[2]))
    coef[:, :3] = coef_xyz
    coef[:, 3, 0] = yaw_rad
    return coef


def quintic(waypoints_m: ArrayLike, segment_times_s: ArrayLike, yaw_rad: float = 0.0) -> Trajectory:
    """The seed's quintic: one 5th-order segment per pair of waypoints, eq. (9)-(12).

    Each segment starts and ends at rest (zero velocity and acceleration), so the
    vehicle stops at every waypoint.  The solution of eq. (9) in closed form is
    ``x(t) = x_i + (x_f - x_i)(10 s^3 - 15 s^4 + 6 s^5)``, ``s = t / T``.

    Parameters
    ----------
    waypoints_m:
        ``(N, 3)`` waypoints, ENU, m, ``N >= 2``.
    segment_times_s:
        ``(N - 1,)`` segment durations, s (or one number for all).
    yaw_rad:
        Constant heading, rad.
    """
    points, times = _prepare(waypoints_m, segment_times_s)
    delta = np.diff(points, axis=0)  # (S, 3)
    tt = times[:, None]
    coef = np.zeros((times.size, 3, 6))
    coef[:, :, 0] = points[:-1]
    coef[:, :, 3] = 10.0 * delta / tt**3
    coef[:, :, 4] = -15.0 * delta / tt**4
    coef[:, :, 5] = 6.0 * delta / tt**5
    return Trajectory("quintic", _knots(times), _with_yaw(coef, yaw_rad), points)


def cubic(waypoints_m: ArrayLike, segment_times_s: ArrayLike, yaw_rad: float = 0.0) -> Trajectory:
    """The seed's C2 cubic spline, eq. (13)-(18).

    Zero velocity at the first and last waypoint (clamped ends); position,
    velocity and acceleration continuous at every interior waypoint.  The
    acceleration at the ends is generally not zero.  Built with
    :class:`scipy.interpolate.CubicSpline` (``bc_type="clamped"``).

    Parameters are as for :func:`quintic`.
    """
    points, times = _prepare(waypoints_m, segment_times_s)
    knots = _knots(times)
    spline = CubicSpline(knots, points, axis=0, bc_type="clamped")
    # PPoly stores (4, S, 3) in descending powers of local time; ours is ascending.
    coef = np.transpose(spline.c[::-1], (1, 2, 0))
    return Trajectory("cubic", knots, _with_yaw(coef, yaw_rad), points)


def _unit_derivative_rows() -> NDArray[np.float64]:
    """``(2, 7, 8)``: row ``[e, j]`` maps unit-interval coefficients to ``p^(j)(e)``, ``e`` in {0, 1}."""
    rows = np.zeros((2, 7, 8))
    for j in range(7):
        rows[0, j, j] = _FACTORS[j, 0]
        rows[1, j, j:] = _FACTORS[j, : 8 - j]
    return rows


_ROWS = _frozen(_unit_derivative_rows())


def _banded_matvec(ab: NDArray[np.float64], x: NDArray[np.float64]) -> NDArray[np.float64]:
    """``A @ x`` for ``A`` in LAPACK banded storage with 4 sub- and 4 super-diagonals."""
    y: NDArray[np.float64] = ab[4][:, None] * x
    for off in range(1, min(5, x.shape[0])):
        y[:-off] += ab[4 - off, off:][:, None] * x[off:]  # super-diagonal: A[r, r + off]
        y[off:] += ab[4 + off, :-off][:, None] * x[:-off]  # sub-diagonal: A[r + off, r]
    return y


def minsnap(waypoints_m: ArrayLike, segment_times_s: ArrayLike, yaw_rad: float = 0.0) -> Trajectory:
    """Minimum-snap trajectory: 7th-order segments, rest-to-rest, C6 inside.

    Minimises the integral of squared snap over the whole trajectory with the
    waypoints fixed at ``knots_s`` and velocity, acceleration and jerk zero at
    both ends; only positions are imposed at interior waypoints (Richter, Bry
    and Roy's unconstrained formulation).  Its optimality conditions (Euler-
    Lagrange: ``x^(8) = 0`` inside each segment, natural conditions at the
    knots) say the optimum is the degree-7 spline that is C6 at interior
    waypoints, and that square system is what is solved: per segment 8
    coefficients in normalized time ``s = tau / T`` in [0, 1], 2 position rows
    per segment, 6 continuity rows per interior knot, 3 rest rows per end.
    Ordered by segment it is banded with 4 sub- and 4 super-diagonals, so LAPACK's
    banded LU costs O(segments).  Continuity rows are scaled by
    ``(min(T_k, T_k+1) / T)^j`` so that no entry exceeds the unit-interval
    factorials whatever the ratio of neighbouring segment times; this keeps
    derivatives 1..6 continuous to about 1e-12 (relative) where solving the
    3x3-block normal equations of the free derivatives loses up to 1e-2 in the
    6th derivative at 1:400 time ratios.

    Parameters are as for :func:`quintic`.
    """
    points, times = _prepare(waypoints_m, segment_times_s)
    s = times.size
    n = 8 * s
    ab = np.zeros((9, n))  # banded storage: ab[4 + row - col, col] = A[row, col]
    rhs = np.zeros((n, 3))

    def put(rows: NDArray[np.intp], cols0: NDArray[np.intp], values: NDArray[np.float64]) -> None:
        """Write ``values[k, :]`` into row ``rows[k]``, columns ``cols0[k] .. cols0[k] + 7``."""
        cols = cols0[:, None] + np.arange(8)
        band = 4 + rows[:, None] - cols
        mask = values != 0.0
        ab[band[mask], cols[mask]] = values[mask]

    seg = np.arange(s)
    base = 3 + 8 * seg  # first row of segment k's block
    col = 8 * seg
    for j in (1, 2, 3):  # rest at the start: rows 0..2
        put(np.array([j - 1]), np.array([0]), _ROWS[0, j][None])
        put(np.array([base[-1] + 1 + j]), np.array([col[-1]]), _ROWS[1, j][None])  # rest at the end
    put(base, col, np.broadcast_to(_ROWS[0, 0], (s, 8)))
    put(base + 1, col, np.broadcast_to(_ROWS[1, 0], (s, 8)))
    rhs[base] = points[:-1]
    rhs[base + 1] = points[1:]
    if s > 1:
        shortest = np.minimum(times[:-1], times[1:])
        for j in range(1, 7):
            left = (shortest / times[:-1]) ** j
            right = (shortest / times[1:]) ** j
            put(base[:-1] + 1 + j, col[:-1], left[:, None] * _ROWS[1, j])
            put(base[:-1] + 1 + j, col[1:], -right[:, None] * _ROWS[0, j])
    lu = np.zeros((13, n))  # dgbtrf wants 4 extra rows for the fill-in of pivoting
    lu[4:] = ab
    lu, pivots, info = dgbtrf(lu, 4, 4, overwrite_ab=1)
    if info != 0:  # cannot happen for positive segment times; guard against silent NaN
        raise ValueError(f"min-snap system is singular (LAPACK dgbtrf info={info})")
    coef_unit, _ = dgbtrs(lu, 4, 4, rhs, pivots)
    # One step of iterative refinement (O(n)): with neighbouring segment times
    # 1:400 apart it keeps the jumps of acceleration..snap at the knots near 1e-13
    # (relative) instead of 1e-10.  Waypoint residuals stay ~1e-9 m at 1:25 and
    # ~1e-7 m at 1:400: the monomial coefficients themselves cancel at such ratios.
    correction, _ = dgbtrs(lu, 4, 4, rhs - _banded_matvec(ab, coef_unit), pivots)
    coef_unit = coef_unit + correction
    coef = coef_unit.reshape(s, 8, 3) / (times[:, None] ** np.arange(8)[None, :])[:, :, None]
    return Trajectory("minsnap", _knots(times), _with_yaw(np.transpose(coef, (0, 2, 1)), yaw_rad),
                      points)


def build(kind: str, waypoints_m: ArrayLike, segment_times_s: ArrayLike,
          yaw_rad: float = 0.0) -> Trajectory:
    """Build a trajectory of ``kind`` (one of :data:`KINDS`); arguments as for :func:`quintic`."""
    builders: dict[str, Any] = {"quintic": quintic, "cubic": cubic, "minsnap": minsnap}
    if kind not in builders:
        raise ValueError(f"unknown trajectory kind {kind!r}; use one of {', '.join(KINDS)}")
    trajectory: Trajectory = builders[kind](waypoints_m, segment_times_s, yaw_rad)
    return trajectory


def segment_times_from_speed(waypoints_m: ArrayLike, speed_m_s: float,
                             min_segment_s: float = 0.5) -> NDArray[np.float64]:
    """Segment durations from an average speed, as the seed did: ``T = |x_f - x_i| / v``.

    Each time is floored at ``min_segment_s`` so that short (or zero-length)
    segments do not demand violent accelerations.

    Parameters
    ----------
    waypoints_m:
        ``(N, 3)`` waypoints, ENU, m.
    speed_m_s:
        Average speed along each segment, m/s, > 0.
    min_segment_s:
        Shortest allowed segment, s, > 0.

    Returns
    -------
    ``(N - 1,)`` durations, s.
    """
    points = np.asarray(waypoints_m, dtype=float)
    if points.ndim != 2 or points.shape[1] != 3 or points.shape[0] < 2:
        raise ValueError(f"waypoints_m must have shape (N >= 2, 3), got {points.shape}")
    if not np.all(np.isfinite(points)):
        raise ValueError("waypoints_m must be finite")
    if not (math.isfinite(speed_m_s) and speed_m_s > 0):
        raise ValueError(f"speed_m_s must be finite and > 0, got {speed_m_s}")
    if not (math.isfinite(min_segment_s) and min_segment_s > 0):
        raise ValueError(f"min_segment_s must be finite and > 0, got {min_segment_s}")
    distance = np.linalg.norm(np.diff(points, axis=0), axis=1)
    times: NDArray[np.float64] = np.maximum(distance / speed_m_s, min_segment_s)
    return times
