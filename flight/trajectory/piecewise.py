"""Piecewise polynomial trajectories: :class:`Trajectory` (x, y, z and yaw per segment, sampled and
differentiated exactly) and the :class:`Setpoint` a sample gives the controller.

The generators that fit them through waypoints are in :mod:`flight.trajectory.polynomials`.

A :class:`Trajectory` holds one polynomial per segment and per axis (x, y, z in the
ENU world, metres, and yaw, radians) on a single time scale.  Segment ``k`` runs
from ``knots_s[k]`` to ``knots_s[k + 1]`` and is stored in *local* time
``tau = t - knots_s[k]`` (seconds), ascending powers, padded to degree 7::

    p_k(tau) = c[k, axis, 0] + c[k, axis, 1] tau + ... + c[k, axis, 7] tau^7

Outside ``[0, duration_s]`` a trajectory holds its end point: the position of
the nearest end and zero velocity, acceleration, jerk and snap.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flight.frames import Vector3

__all__ = ["KINDS", "Setpoint", "Trajectory"]


KINDS = ("quintic", "cubic", "minsnap")
"""Trajectory kinds understood by :func:`flight.trajectory.polynomials.build`."""


_NCOEF = 8  # coefficients per polynomial (degree 7); lower kinds are zero-padded


_DUPLICATE_M = 1e-9  # consecutive waypoints closer than this are the same point


@dataclass(frozen=True, slots=True)
class Setpoint:
    """What the controller should track at one instant.

    Attributes
    ----------
    position_m:
        Desired position, ENU world, m.
    velocity_m_s:
        Desired velocity, ENU world, m/s.
    acceleration_m_s2:
        Feed-forward acceleration, ENU world, m/s^2 (gravity not included).
    yaw_rad:
        Desired heading, ENU (counter-clockwise from east), rad.
    yaw_rate_rad_s:
        Desired yaw rate, rad/s.
    """

    position_m: Vector3
    velocity_m_s: Vector3
    acceleration_m_s2: Vector3
    yaw_rad: float
    yaw_rate_rad_s: float


def _derivative_factors() -> NDArray[np.float64]:
    """``f[d, j] = (j + d)! / j!``: coefficient ``j`` of the ``d``-th derivative."""
    f = np.zeros((_NCOEF, _NCOEF))
    for d in range(_NCOEF):
        for j in range(_NCOEF - d):
            f[d, j] = math.factorial(j + d) / math.factorial(j)
    return f


def _frozen(array: NDArray[np.float64]) -> NDArray[np.float64]:
    array.setflags(write=False)
    return array


_FACTORS = _frozen(_derivative_factors())  # read-only constant


class Trajectory:
    """An immutable piecewise polynomial in x, y, z (ENU, m) and yaw (rad).

    Build one with :func:`quintic`, :func:`cubic`, :func:`minsnap` or :func:`build`
    rather than by hand.

    Parameters
    ----------
    kind:
        ``"quintic"``, ``"cubic"`` or ``"minsnap"``.
    knots_s:
        ``(N,)`` strictly increasing waypoint times, s; ``knots_s[0] == 0``.
    coefficients:
        ``(N - 1, 4, k)`` polynomial coefficients, ``k <= 8``, per segment and axis
        (x, y, z, yaw), ascending powers of local time (seconds).
    waypoints_m:
        ``(N, 3)`` the waypoints the trajectory passes at ``knots_s``, ENU, m.
    """

    __slots__ = (
        "_coef",
        "_duration",
        "_final",
        "_kind",
        "_knot_list",
        "_knots",
        "_segments",
        "_start",
        "_waypoints",
        "_yaw_fixed",
    )

    def __init__(self, kind: str, knots_s: ArrayLike, coefficients: ArrayLike,
                 waypoints_m: ArrayLike) -> None:
        knots = np.array(knots_s, dtype=float)
        coef_in = np.asarray(coefficients, dtype=float)
        waypoints = np.array(waypoints_m, dtype=float)
        if knots.ndim != 1 or knots.size < 2 or knots[0] != 0.0 or np.any(np.diff(knots) <= 0):
            raise ValueError("knots_s must be strictly increasing, start at 0 and hold >= 2 times")
        segments = knots.size - 1
        if coef_in.ndim != 3 or coef_in.shape[:2] != (segments, 4) or coef_in.shape[2] > _NCOEF:
            raise ValueError(f"coefficients must have shape ({segments}, 4, <=8), got {coef_in.shape}")
        if waypoints.shape != (knots.size, 3):
            raise ValueError(f"waypoints_m must have shape ({knots.size}, 3), got {waypoints.shape}")
        coef = np.zeros((segments, 4, _NCOEF))
        coef[:, :, : coef_in.shape[2]] = coef_in
        for array in (knots, coef, waypoints):
            array.setflags(write=False)
        self._kind = kind
        self._knots = knots
        self._coef = coef
        self._waypoints = waypoints
        self._duration = float(knots[-1])
        # The hot path works on plain Python floats: a knot list for bisect and, per
        # segment, the position, velocity and acceleration coefficients of x, y, z
        # plus yaw and yaw rate as nested lists.  Those tables are built for each
        # segment on its first use (a cache, never visible from outside), so
        # generating a 10,000-segment trajectory does not pay for 780,000 floats.
        self._knot_list = knots[:-1].tolist()
        self._segments: list[Any] = [None] * segments
        self._yaw_fixed = bool(np.all(coef[:, 3, 1:] == 0.0) and np.all(coef[:, 3, 0] == coef[0, 3, 0]))
        zero = (0.0, 0.0, 0.0)
        start_yaw = float(coef[0, 3, 0])
        end_yaw = float(self._eval(np.array([self._duration]), 0, axes=slice(3, 4))[0, 0])
        self._start = Setpoint(tuple(float(v) for v in waypoints[0]), zero, zero,  # type: ignore[arg-type]
                               start_yaw, 0.0)
        self._final = Setpoint(tuple(float(v) for v in waypoints[-1]), zero, zero,  # type: ignore[arg-type]
                               end_yaw, 0.0)

    @property
    def kind(self) -> str:
        """``"quintic"``, ``"cubic"`` or ``"minsnap"``."""
        return self._kind

    @property
    def duration_s(self) -> float:
        """Time from the first waypoint to the last, s."""
        return self._duration

    @property
    def knots_s(self) -> NDArray[np.float64]:
        """``(N,)`` read-only waypoint times, s; ``knots_s[0] == 0``."""
        return self._knots

    @property
    def waypoints_m(self) -> NDArray[np.float64]:
        """``(N, 3)`` read-only waypoints, ENU, m (consecutive duplicates removed)."""
        return self._waypoints

    @property
    def coefficients(self) -> NDArray[np.float64]:
        """``(N - 1, 4, 8)`` read-only coefficients: segment, axis (x, y, z, yaw), power.

        Ascending powers of local time ``t - knots_s[k]`` in seconds.
        """
        return self._coef

    @property
    def segment_times_s(self) -> NDArray[np.float64]:
        """``(N - 1,)`` duration of each segment, s."""
        return np.diff(self._knots)

    def __repr__(self) -> str:
        return (f"Trajectory(kind={self._kind!r}, segments={len(self._segments)}, "
                f"duration_s={self._duration:.3f})")

    def sample(self, t_s: float) -> Setpoint:
        """The setpoint at time ``t_s`` (s since the start); the control loop's hot path.

        Before the start it returns the start point, after the end the final point,
        both with zero velocity and acceleration.  Raises ``ValueError`` for NaN.
        """
        if t_s <= 0.0:
            if t_s < 0.0:
                return self._start
            k = 0
        elif t_s <= self._duration:
            k = bisect_right(self._knot_list, t_s) - 1
        elif t_s > self._duration:
            return self._final
        else:  # only NaN fails every comparison; a NaN setpoint must not reach the controller
            raise ValueError("sample time is NaN")
        d = t_s - self._knot_list[k]
        seg = self._segments[k]
        if seg is None:
            seg = self._segments[k] = self._hot_segment(k)
        (px, py, pz), (vx, vy, vz), (ax, ay, az), yw, yr = seg
        a0, a1, a2, a3, a4, a5, a6, a7 = px
        x = a0 + d * (a1 + d * (a2 + d * (a3 + d * (a4 + d * (a5 + d * (a6 + d * a7))))))
        a0, a1, a2, a3, a4, a5, a6, a7 = py
        y = a0 + d * (a1 + d * (a2 + d * (a3 + d * (a4 + d * (a5 + d * (a6 + d * a7))))))
        a0, a1, a2, a3, a4, a5, a6, a7 = pz
        z = a0 + d * (a1 + d * (a2 + d * (a3 + d * (a4 + d * (a5 + d * (a6 + d * a7))))))
        a0, a1, a2, a3, a4, a5, a6 = vx
        u = a0 + d * (a1 + d * (a2 + d * (a3 + d * (a4 + d * (a5 + d * a6)))))
        a0, a1, a2, a3, a4, a5, a6 = vy
        v = a0 + d * (a1 + d * (a2 + d * (a3 + d * (a4 + d * (a5 + d * a6)))))
        a0, a1, a2, a3, a4, a5, a6 = vz
        w = a0 + d * (a1 + d * (a2 + d * (a3 + d * (a4 + d * (a5 + d * a6)))))
        a0, a1, a2, a3, a4, a5 = ax
        p = a0 + d * (a1 + d * (a2 + d * (a3 + d * (a4 + d * a5))))
        a0, a1, a2, a3, a4, a5 = ay
        q = a0 + d * (a1 + d * (a2 + d * (a3 + d * (a4 + d * a5))))
        a0, a1, a2, a3, a4, a5 = az
        r = a0 + d * (a1 + d * (a2 + d * (a3 + d * (a4 + d * a5))))
        if self._yaw_fixed:
            return Setpoint((x, y, z), (u, v, w), (p, q, r), yw[0], 0.0)
        a0, a1, a2, a3, a4, a5, a6, a7 = yw
        yaw = a0 + d * (a1 + d * (a2 + d * (a3 + d * (a4 + d * (a5 + d * (a6 + d * a7))))))
        a0, a1, a2, a3, a4, a5, a6 = yr
        rate = a0 + d * (a1 + d * (a2 + d * (a3 + d * (a4 + d * (a5 + d * a6)))))
        return Setpoint((x, y, z), (u, v, w), (p, q, r), yaw, rate)

    def _hot_segment(self, k: int) -> tuple[Any, ...]:
        """Plain-float Horner tables of segment ``k`` for :meth:`sample`."""
        c = self._coef[k]
        return (*((c[:3, d:] * _FACTORS[d, : _NCOEF - d]).tolist() for d in range(3)),
                c[3].tolist(), (c[3, 1:] * _FACTORS[1, : _NCOEF - 1]).tolist())

    def evaluate(self, t_s: ArrayLike, derivative: int = 0) -> NDArray[np.float64]:
        """Position (or a derivative) at many times, vectorised.

        Parameters
        ----------
        t_s:
            ``(M,)`` times, s.
        derivative:
            0 position (m), 1 velocity (m/s), 2 acceleration (m/s^2), 3 jerk (m/s^3),
            4 snap (m/s^4); 5..7 are accepted too (m/s^d).

        Returns
        -------
        ``(M, 3)`` ENU values.  Outside ``[0, duration_s]`` the trajectory holds its
        end point, so derivatives there are zero.
        """
        if derivative not in range(_NCOEF):
            raise ValueError(f"derivative must be 0..4 (position..snap) or up to 7, got {derivative}")
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        if t.ndim != 1:
            raise ValueError(f"t_s must be one-dimensional, got shape {t.shape}")
        return self._eval(t, derivative, axes=slice(0, 3))

    def evaluate_yaw(self, t_s: ArrayLike, derivative: int = 0) -> NDArray[np.float64]:
        """``(M,)`` yaw (rad) or its ``derivative``-th time derivative (rad/s^d)."""
        if derivative not in (0, 1, 2, 3, 4):
            raise ValueError(f"derivative must be 0..4, got {derivative}")
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        return self._eval(t, derivative, axes=slice(3, 4))[:, 0]

    def _eval(self, t: NDArray[np.float64], derivative: int, axes: slice) -> NDArray[np.float64]:
        tc = np.clip(t, 0.0, self._duration)
        k = np.clip(np.searchsorted(self._knots, tc, side="right") - 1, 0, len(self._segments) - 1)
        d = tc - self._knots[k]
        factors = _FACTORS[derivative, : _NCOEF - derivative]
        c = self._coef[k, axes, derivative:] * factors  # (M, axes, n)
        out = c[:, :, -1].copy()
        for j in range(c.shape[2] - 2, -1, -1):
            out = out * d[:, None] + c[:, :, j]
        if derivative > 0:
            out[(t < 0.0) | (t > self._duration)] = 0.0
        return out

    def time_scaled(self, factor: float) -> Trajectory:
        """The same path flown ``factor`` times slower (every segment time times ``factor``).

        Velocity scales by ``1 / factor``, acceleration by ``1 / factor**2``.
        """
        if not (math.isfinite(factor) and factor > 0):
            raise ValueError(f"time scale factor must be finite and > 0, got {factor}")
        powers = factor ** -np.arange(_NCOEF, dtype=float)
        return Trajectory(self._kind, self._knots * factor, self._coef * powers, self._waypoints)
