"""Where a flight's data goes while it flies: the sink protocol.

The offboard loop hands every control tick's samples row and every event to
each sink it was given.  The run directory is written from the loop's own
result; sinks are for live consumers (the status line, the Rerun viewer).
A sink must be cheap on :meth:`FlightSink.sample` (batch, don't block): it
runs on the control loop's hot path.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

if TYPE_CHECKING:
    from flight.flightplan import FlightPlan
    from flight.mission import Mission
    from flight.offboard.result import FlightResult

__all__ = ["FlightSink"]


class FlightSink(Protocol):
    """Receives a flight as it happens.

    ``row`` follows :data:`flight.offboard.result.SAMPLE_COLUMNS` (ENU, SI); ``time_s``
    is the flight clock (simulated time in lockstep).
    """

    def start(self, mission: Mission, plan: FlightPlan) -> None:
        """Called once before the link opens."""

    def sample(self, row: tuple[float, ...]) -> None:
        """One control tick (hot path)."""

    def event(self, time_s: float, text: str) -> None:
        """A phase change, failsafe, dropout or other event."""

    def finish(self, result: FlightResult) -> None:
        """Called once after the flight, with everything it produced."""
