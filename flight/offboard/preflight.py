"""The checks before arming, on the pose stream and the vehicle's reports.

:class:`PoseStreamStats` watches the poses of the PREFLIGHT phase (rate,
jumps, where the vehicle rests); :func:`preflight_checks` turns them, the
trajectory, the geofence and the battery into the first reason not to arm,
or ``None``.  Pure functions of their arguments: the offboard loop
(:mod:`flight.offboard.machine`) calls them and records the events they return.
"""

from __future__ import annotations

import collections
import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from flight.mavlink.events import SysStatus
from flight.offboard.config import PathCheck
from flight.trajectory.piecewise import Trajectory
from flight.vehicle import VehicleProfile

__all__ = ["Fence", "PoseStreamStats", "format_fence", "format_point", "inside_fence", "preflight_checks", "rate_problem"]

Fence = tuple[float, float, float, float, float, float]
"""``(x0, x1, y0, y1, z0, z1)``, ENU, m."""


@dataclass(slots=True)
class PoseStreamStats:
    """Rate and steadiness of the poses seen on the ground, over the latest ``window_s``.

    The rate is measured over the latest window only: an autopilot asked for a
    faster stream takes a few hundred milliseconds to change its rate.
    """

    window_s: float = 0.5
    count: int = 0
    previous_m: tuple[float, float, float] | None = None
    max_jump_m: float = 0.0
    recent: collections.deque[tuple[float, float, float, float]] = field(
        default_factory=lambda: collections.deque(maxlen=2000))

    def add(self, now: float, position_m: tuple[float, float, float]) -> None:
        """One pose, received at ``now``."""
        self.count += 1
        if self.previous_m is not None:
            self.max_jump_m = max(self.max_jump_m, math.dist(self.previous_m, position_m))
        self.previous_m = position_m
        recent = self.recent
        recent.append((now, *position_m))
        while len(recent) > 2 and recent[1][0] <= now - self.window_s:
            recent.popleft()

    @property
    def span_s(self) -> float:
        """Time covered by the window's poses."""
        return self.recent[-1][0] - self.recent[0][0] if len(self.recent) >= 2 else 0.0

    @property
    def rate_hz(self) -> float | None:
        """The stream's rate over the window: one over the median interval (None before two poses).

        The median, not the count, so that a short dropout in the window does not
        read as a slow stream (dropouts have their own failsafe)."""
        times = [p[0] for p in self.recent]
        gaps = sorted(b - a for a, b in itertools.pairwise(times) if b > a)
        return 1.0 / gaps[len(gaps) // 2] if gaps else None

    @property
    def spread_m(self) -> float:
        """The largest range of x, y or z over the window (how still the pose stands)."""
        if not self.recent:
            return 0.0
        return max(max(p[i] for p in self.recent) - min(p[i] for p in self.recent) for i in (1, 2, 3))

    @property
    def resting_z_m(self) -> float:
        """The median height over the window (where the vehicle stands)."""
        z = sorted(p[3] for p in self.recent)
        return z[len(z) // 2] if z else 0.0


def inside_fence(fence: Fence, p: Sequence[float]) -> bool:
    """Whether ``p`` lies inside ``fence`` (bounds included)."""
    return fence[0] <= p[0] <= fence[1] and fence[2] <= p[1] <= fence[3] and fence[4] <= p[2] <= fence[5]


def format_point(p: Sequence[float]) -> str:
    """``[x, y, z]`` with mm resolution."""
    return "[" + ", ".join(f"{v:.3f}" for v in p) + "]"


def format_fence(f: Fence) -> str:
    """The fence in words."""
    return f"x {f[0]:g}..{f[1]:g}, y {f[2]:g}..{f[3]:g}, z {f[4]:g}..{f[5]:g} m"


def rate_problem(stats: PoseStreamStats, expected_rate_hz: float, min_rate_fraction: float) -> str | None:
    """Why the pose stream is too slow, or None (also None before the rate is known)."""
    rate = stats.rate_hz
    if rate is not None and rate < min_rate_fraction * expected_rate_hz:
        return f"pose rate {rate:.1f} Hz is below {min_rate_fraction:g} x the expected {expected_rate_hz:g} Hz"
    return None


def preflight_checks(
    position_m: tuple[float, float, float], stats: PoseStreamStats, *, vehicle: VehicleProfile,
    trajectory: Trajectory, fence: Fence | None, status: SysStatus | None, expected_rate_hz: float,
    min_rate_fraction: float, max_jump_m: float, min_battery_pct: float,
    takeoff_m: NDArray[np.float64] | None = None, path_check: PathCheck | None = None,
) -> tuple[str | None, list[str]]:
    """Every check before arming: ``(the first failure or None, the events of the checks that passed)``.

    ``takeoff_m`` is the take-off's path from where the vehicle rests (its corners), checked
    against the fence and, with ``path_check``, against the mission's map.
    """
    events: list[str] = []
    rate = stats.rate_hz
    if rate is not None:
        events.append(f"preflight: pose rate {rate:.1f} Hz (expected {expected_rate_hz:g})")
    slow = rate_problem(stats, expected_rate_hz, min_rate_fraction)
    if slow is not None:
        return slow, events
    if stats.max_jump_m > max_jump_m:
        return (f"the pose jumped {stats.max_jump_m:.3f} m between two samples on the ground (limit {max_jump_m:g} m)",
                events)
    x, y, z = position_m
    # Mocap noise puts a vehicle on the floor a few mm below z = 0: allow 5 cm.
    if not vehicle.contains((x, y, z + 0.05)) and not vehicle.contains((x, y, z - 0.05)):
        return f"vehicle at {format_point(position_m)} is outside the flight volume", events
    events.append(f"preflight: pose at {format_point(position_m)}, no jumps (largest step {stats.max_jump_m:.3f} m)")
    if fence is not None:
        if not inside_fence(fence, position_m):
            return f"vehicle at {format_point(position_m)} is outside the geofence {format_fence(fence)}", events
        n = max(2, int(trajectory.duration_s * 20.0) + 1)
        for i in range(n):
            p = trajectory.sample(trajectory.duration_s * i / (n - 1)).position_m
            if not inside_fence(fence, p):
                return f"the trajectory leaves the geofence {format_fence(fence)} at {format_point(p)}", events
        for p in () if takeoff_m is None else takeoff_m:
            if not inside_fence(fence, p):
                return f"the take-off leaves the geofence {format_fence(fence)} at {format_point(p)}", events
        events.append(f"preflight: trajectory inside the geofence {format_fence(fence)}")
    if takeoff_m is not None and path_check is not None:
        blocked = path_check(takeoff_m)
        if blocked is not None:
            return (f"the take-off from where the vehicle rests, {format_point(takeoff_m[0])}, to the first waypoint "
                    f"{format_point(takeoff_m[-1])} {blocked}; place the vehicle on the floor under the first waypoint "
                    "(the mission's route.start or route.waypoints[0])"), events
        events.append("preflight: take-off path clear of the map's obstacles")
    if status is not None and status.battery_remaining_pct >= 0:
        if status.battery_remaining_pct < min_battery_pct:
            return f"battery at {status.battery_remaining_pct} % (minimum {min_battery_pct:g} %)", events
        events.append(f"preflight: battery {status.battery_remaining_pct} %, {status.battery_voltage_v:.2f} V")
    else:
        events.append("preflight: battery not reported")
    return None, events
