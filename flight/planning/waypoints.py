"""Waypoint filters: from a dense path (planner output, a sampled helix) to waypoints.

Two filters, both returning a subset of the input points, first and last kept:

* ``seed``: the seed's Section III pseudo-code, exactly.  It keeps interior point
  ``i`` when any coordinate's second difference ``|2 x_i - x_{i-1} - x_{i+1}|``
  exceeds ``epsilon``.  The second difference of a curve sampled every ``h``
  metres is about ``kappa h^2``, so the test depends on the sampling density:
  a helix of radius 1 m sampled with 1000 points gives second differences near
  1e-4 and collapses to its two end points at the seed's ``epsilon = 0.01``
  (seed experiment 5).
* ``chord`` (the default): Douglas-Peucker.  A run of points is replaced by its
  chord when every skipped point lies within ``tolerance_m`` metres of that
  chord.  The tolerance is a distance in the world, so the result does not
  depend on how densely the path was sampled: a helix keeps about
  ``pi / sqrt(2 tolerance / radius)`` points per turn, and a straight run
  reduces to its corners.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "FILTER_METHODS",
    "chord_filter_indices",
    "filter_waypoints",
    "remove_duplicates",
    "seed_filter",
    "seed_filter_indices",
]

FILTER_METHODS = ("chord", "seed")
"""Names accepted by :func:`filter_waypoints`."""


def _as_path(path_m: ArrayLike) -> NDArray[np.float64]:
    path = np.asarray(path_m, dtype=float)
    if path.ndim != 2 or path.shape[1] != 3:
        raise ValueError(f"path_m must have shape (N, 3), got {path.shape}")
    if path.shape[0] < 2:
        raise ValueError(f"a path needs at least 2 points, got {path.shape[0]}")
    if not np.all(np.isfinite(path)):
        bad = int(np.argwhere(~np.isfinite(path))[0, 0])
        raise ValueError(f"path point {bad} is not finite: {path[bad].tolist()}")
    return path


def seed_filter_indices(path_m: ArrayLike, epsilon: float = 0.01) -> NDArray[np.intp]:
    """Indices the seed's filter keeps (Section III pseudo-code, exactly).

    The first point, every interior point ``i`` with
    ``any(|2 p_i - p_{i-1} - p_{i+1}| > epsilon)`` over x, y, z, and the last.

    Parameters
    ----------
    path_m:
        ``(N, 3)`` path, ENU, m, ``N >= 2``.
    epsilon:
        Threshold on the second difference, m (the seed used 0.01, then 0.001).

    Returns
    -------
    ``(M,)`` increasing indices into ``path_m``.
    """
    path = _as_path(path_m)
    if not (math.isfinite(epsilon) and epsilon >= 0):
        raise ValueError(f"epsilon must be finite and >= 0, got {epsilon}")
    second = np.abs(2.0 * path[1:-1] - path[:-2] - path[2:])
    interior = np.flatnonzero(np.any(second > epsilon, axis=1)) + 1
    return np.concatenate(([0], interior, [path.shape[0] - 1])).astype(np.intp)


def seed_filter(path_m: ArrayLike, epsilon: float = 0.01) -> NDArray[np.float64]:
    """``(M, 3)`` the points :func:`seed_filter_indices` keeps, ENU, m."""
    path = _as_path(path_m)
    return path[seed_filter_indices(path, epsilon)]


def remove_duplicates(path_m: ArrayLike, tolerance_m: float = 1e-9) -> NDArray[np.float64]:
    """``(M, 3)`` the path without consecutive points closer than ``tolerance_m`` metres.

    The first of each run of duplicates is kept; if the whole path is one point,
    that point is returned twice so the result is still a (stationary) path.
    """
    path = _as_path(path_m)
    step = np.linalg.norm(np.diff(path, axis=0), axis=1)
    keep = np.concatenate(([True], step > tolerance_m))
    out = path[keep]
    if out.shape[0] < 2:
        return path[[0, -1]]
    if not keep[-1]:
        out[-1] = path[-1]  # end exactly where the path ends
    return out


def _segment_distances(points: NDArray[np.float64], a: NDArray[np.float64],
                       b: NDArray[np.float64]) -> NDArray[np.float64]:
    """Distance of each point to the segment ``a``-``b`` (to ``a`` if they coincide), m."""
    ab = b - a
    length2 = float(ab @ ab)
    rel = points - a
    if length2 == 0.0:
        to_a: NDArray[np.float64] = np.linalg.norm(rel, axis=1)
        return to_a
    s = np.clip(rel @ ab / length2, 0.0, 1.0)
    to_segment: NDArray[np.float64] = np.linalg.norm(rel - s[:, None] * ab, axis=1)
    return to_segment


def chord_filter_indices(path_m: ArrayLike, tolerance_m: float = 0.02) -> NDArray[np.intp]:
    """Indices Douglas-Peucker keeps with a chord tolerance of ``tolerance_m`` metres.

    Every dropped point lies within ``tolerance_m`` of the segment joining the
    kept points around it.  Iterative (no recursion limit), vectorised per chord.

    Parameters
    ----------
    path_m:
        ``(N, 3)`` path, ENU, m, ``N >= 2``.
    tolerance_m:
        Largest allowed deviation of a skipped point from its chord, m, > 0.

    Returns
    -------
    ``(M,)`` increasing indices into ``path_m``, first and last included.
    """
    path = _as_path(path_m)
    if not (math.isfinite(tolerance_m) and tolerance_m > 0):
        raise ValueError(f"tolerance_m must be finite and > 0, got {tolerance_m}")
    n = path.shape[0]
    keep = np.zeros(n, dtype=bool)
    keep[0] = keep[-1] = True
    stack = [(0, n - 1)]
    while stack:
        first, last = stack.pop()
        if last - first < 2:
            continue
        dist = _segment_distances(path[first + 1:last], path[first], path[last])
        worst = int(np.argmax(dist))
        if dist[worst] > tolerance_m:
            split = first + 1 + worst
            keep[split] = True
            stack.append((first, split))
            stack.append((split, last))
    return np.flatnonzero(keep).astype(np.intp)


def filter_waypoints(path_m: ArrayLike, method: str = "chord", tolerance_m: float = 0.02,
                     epsilon: float = 0.01) -> NDArray[np.float64]:
    """Reduce a dense path to waypoints.

    Parameters
    ----------
    path_m:
        ``(N, 3)`` path, ENU, m, ``N >= 2``.
    method:
        ``"chord"`` (default, scale-aware, uses ``tolerance_m``) or ``"seed"``
        (the seed's filter, uses ``epsilon``).
    tolerance_m:
        Chord tolerance, m (``chord`` only).
    epsilon:
        Second-difference threshold, m (``seed`` only).

    Returns
    -------
    ``(M, 3)`` waypoints, ENU, m.  ``chord`` also drops consecutive duplicates;
    ``seed`` returns exactly the points the seed's pseudo-code keeps.
    """
    if method == "seed":
        return seed_filter(path_m, epsilon)
    if method == "chord":
        path = remove_duplicates(path_m)
        return path[chord_filter_indices(path, tolerance_m)]
    raise ValueError(f"unknown waypoint filter {method!r}; use one of {', '.join(FILTER_METHODS)}")
