"""Clocks: where the offboard loop's notion of "now" comes from.

Real flights read :class:`MonotonicClock`.  In lockstep the emulator is the
time master: :class:`SimClock` holds the simulated time of the last tick and
is advanced only by the loop, from the vehicle's TIMESYNC stamps.  Nothing in
the core reads a clock; times arrive as arguments.
"""

from __future__ import annotations

import time
from typing import Protocol

__all__ = ["Clock", "MonotonicClock", "SimClock"]


class Clock(Protocol):
    """A source of the current time in seconds."""

    def now(self) -> float:
        """Current time, s."""


class MonotonicClock:
    """Wall time from ``time.monotonic``, zeroed at construction."""

    def __init__(self) -> None:
        self._origin = time.monotonic()

    def now(self) -> float:
        return time.monotonic() - self._origin


class SimClock:
    """Simulated time, advanced explicitly; it never runs backwards."""

    def __init__(self) -> None:
        self._now = 0.0

    def now(self) -> float:
        return self._now

    def advance_to(self, time_s: float) -> None:
        """Move to ``time_s`` (ignored if it lies in the past)."""
        self._now = max(self._now, time_s)
