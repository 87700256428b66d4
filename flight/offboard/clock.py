"""Clocks: where the offboard loop's notion of "now" comes from.

Three time modes, one clock each:

* lockstep with the bundled emulator: :class:`SimClock` holds the simulated
  time of the last tick, advanced only by the loop from the emulator's
  TIMESYNC stamps;
* real time on the wall: :class:`MonotonicClock` (scaled by a speed factor);
* real time on the vehicle's clock: :class:`VehicleClock` follows the
  timestamps of the autopilot's own telemetry (``time_boot_ms``), so a
  firmware simulation running several times faster than the wall (PX4
  ``--speed``, ArduPilot ``--speedup``), or slower because the machine is
  busy, is flown on the time the vehicle lives in.

Nothing in the core reads a clock; times arrive as arguments.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Protocol

__all__ = ["Clock", "MonotonicClock", "SimClock", "VehicleClock"]


class Clock(Protocol):
    """A source of the current time in seconds."""

    def now(self) -> float:
        """Current time, s."""

    def observe(self, stamp_s: float) -> None:
        """A timestamp from the vehicle's clock arrived (ignored by wall clocks)."""


class MonotonicClock:
    """Wall time from ``time.monotonic``, zeroed at construction, times ``speed``."""

    def __init__(self, speed: float = 1.0, wall: Callable[[], float] = time.monotonic) -> None:
        self._wall = wall
        self._origin = wall()
        self._speed = speed

    def now(self) -> float:
        return (self._wall() - self._origin) * self._speed

    def observe(self, stamp_s: float) -> None:
        """Wall time takes no notice of the vehicle's stamps."""


class SimClock:
    """Simulated time, advanced explicitly; it never runs backwards."""

    def __init__(self) -> None:
        self._now = 0.0

    def now(self) -> float:
        return self._now

    def advance_to(self, time_s: float) -> None:
        """Move to ``time_s`` (ignored if it lies in the past)."""
        self._now = max(self._now, time_s)

    def observe(self, stamp_s: float) -> None:
        """Lockstep time moves only by :meth:`advance_to`."""


class VehicleClock:
    """The vehicle's clock, read from its telemetry's timestamps.

    It starts on the wall clock times ``speed`` (the speed the vehicle is
    expected to run at) and, from the first :meth:`observe`, follows the
    vehicle's stamps: a stamp ahead of the clock moves it there at once; between
    stamps it runs on at the vehicle's measured rate against the wall (its
    real speed-up, re-measured every ``rate_window_s`` of wall time) but never
    faster than the wall, so that watchdogs still fire when the vehicle falls
    silent, and a sped-up simulation that is merely not scheduled for a moment
    (a busy machine: 60 ms of wall are 0.6 s at 10x) does not look lost.  It is continuous (no
    jump at the first stamp: the vehicle's boot time is an offset) and never
    runs backwards.  A stamp far behind the clock (a vehicle that rebooted) is
    taken as a new offset.

    Parameters
    ----------
    speed:
        The expected ratio of vehicle time to wall time until it is measured.
    wall:
        The wall clock (monotonic seconds).
    """

    def __init__(self, speed: float = 1.0, wall: Callable[[], float] = time.monotonic,
                 rate_window_s: float = 1.0, reboot_s: float = 5.0) -> None:
        self._wall = wall
        self._speed = speed
        self._rate_window_s = rate_window_s
        self._reboot_s = reboot_s
        self._anchor_t = 0.0
        self._anchor_wall = wall()
        self._offset: float | None = None
        self._last = 0.0
        self._rate_ref: tuple[float, float] | None = None  # (vehicle stamp, wall) at the window's start

    @property
    def speed(self) -> float:
        """The ratio of vehicle time to wall time in use now."""
        return self._speed

    def now(self) -> float:
        # Silence runs at no more than the wall's pace: a simulation that is not
        # scheduled (a busy machine) does not age its own last message either,
        # and a real vehicle (speed 1) is timed exactly.
        rate = self._speed if self._offset is None else min(self._speed, 1.0)
        t = self._anchor_t + (self._wall() - self._anchor_wall) * rate
        self._last = max(self._last, t)
        return self._last

    def observe(self, stamp_s: float) -> None:
        wall = self._wall()
        if self._offset is None:
            self._offset = stamp_s - self.now()
        t = stamp_s - self._offset
        current = self.now()
        if t < current - self._reboot_s * max(self._speed, 1.0):
            self._offset = stamp_s - current
            self._rate_ref = None
            t = current
        ref = self._rate_ref
        if ref is None:
            self._rate_ref = (stamp_s, wall)
        elif wall - ref[1] >= self._rate_window_s:
            rate = (stamp_s - ref[0]) / (wall - ref[1])
            if rate > 0.0:
                self._speed = min(max(rate, 0.01), 1000.0)
            self._rate_ref = (stamp_s, wall)
        if t >= current:
            self._anchor_t, self._anchor_wall = t, wall
            self._last = t
        else:
            # Ahead of the vehicle (the speed was over-estimated): run on from here at the
            # re-measured rate; the vehicle's stamps overtake the clock again.
            self._anchor_t, self._anchor_wall = current, wall
