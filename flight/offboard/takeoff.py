"""The take-off's path: from where the vehicle rests to the mission's first waypoint.

A vehicle on the floor cannot tilt to move: its feet hold it, and a reference that sets off
sideways before it has lifted tilts it where it stands. On PX4 SITL (SIH) a planned mission
whose start lay 2.6 m from where the vehicle rested took off along the straight line to it:
still on the floor, the vehicle rolled 36 deg while its estimate stayed put, and the flight
failed safe. A real vehicle tips over. So a vehicle that rests away from under the first
waypoint climbs straight up first, to the waypoint's height (at least ``CLIMB_M`` above the
floor), then flies level to it; one that rests under it climbs straight to it, as before.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

__all__ = ["CLIMB_M", "OFFSET_M", "describe_takeoff", "takeoff_waypoints"]

OFFSET_M = 0.10
"""A vehicle resting farther than this (horizontally) from under the first waypoint climbs before it moves."""

CLIMB_M = 0.3
"""The least height above the floor at which a take-off from aside moves sideways."""


def takeoff_waypoints(start_m: Sequence[float], first_m: Sequence[float], floor_z_m: float) -> NDArray[np.float64]:
    """The take-off's corners, ``(N, 3)`` ENU m, from ``start_m`` (where the vehicle rests) to ``first_m``.

    ``[start, first]`` when the vehicle rests within ``OFFSET_M`` of under the first waypoint;
    else up to ``h = max(first z, floor + CLIMB_M)``, level to above (or at) the first
    waypoint, and down to it if it is lower than ``h``.
    """
    start = np.asarray(start_m, dtype=float)
    first = np.asarray(first_m, dtype=float)
    if math.hypot(first[0] - start[0], first[1] - start[1]) <= OFFSET_M:
        return np.array([start, first])
    h = max(float(first[2]), floor_z_m + CLIMB_M, float(start[2]))
    points = [start, np.array([start[0], start[1], h]), np.array([first[0], first[1], h])]
    if h - first[2] > 1e-9:
        points.append(first)
    return np.array(points)


def describe_takeoff(points_m: NDArray[np.float64]) -> str:
    """The take-off in words, for the flight's events."""
    if len(points_m) == 2:
        return ""
    start, up = points_m[0], points_m[1]
    offset = math.hypot(points_m[-1][0] - start[0], points_m[-1][1] - start[1])
    return (f"take-off: the vehicle rests {offset:.2f} m from under the first waypoint; climbing to "
            f"z = {up[2]:.3f} m before it moves sideways")
