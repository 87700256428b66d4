"""The live sink: a flight streamed into its recording while it flies.

The live sink never logs on the control loop's thread: :meth:`RerunSink.sample`
appends the row to a deque, and every ``period_s`` of wall time (0.1 s in real
time: a live view refreshed at 10 Hz; 0.5 s in lockstep, where a batch covers
however much flight time went by) it wakes a worker thread that sends what has gathered with
``send_columns``, starting just after the tick, in the gap before the next pose.
Between entities the worker sleeps briefly, which hands the interpreter lock
back to the control loop should a pose arrive.  The data do not depend on how
the rows were batched, so a replay of the run directory (:func:`.replay.replay_run`)
rebuilds the same recording.
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
import rerun as rr

from flight.viewer.recorder import FlightRecorder, plan_document
from flight.viewer.stream import close_recording

if TYPE_CHECKING:
    from flight.flightplan import FlightPlan
    from flight.mission import Mission
    from flight.offboard.result import FlightResult

__all__ = ["LOCKSTEP_PERIOD_S", "REALTIME_PERIOD_S", "RerunSink"]

REALTIME_PERIOD_S = 0.1
"""Wall time between two sends in a real-time flight: the live view refreshes at 10 Hz."""
LOCKSTEP_PERIOD_S = 0.5
"""Wall time between two sends in lockstep, where each send's fixed cost is paid out of the
flight's speed (about 11 % at 0.1 s, 3 % at 0.5 s on a 60 s hover at 200 Hz, 2 cores); a
flight twenty times faster than real time is not watched frame by frame anyway."""


class RerunSink:
    """A :class:`flight.offboard.sinks.FlightSink` streaming the flight into a recording.

    :meth:`sample` and :meth:`event` only append to deques (thread-safe, no
    lock).  Once ``period_s`` of wall time has gone by, :meth:`sample` also
    wakes the worker thread started by :meth:`start`; the worker waits
    ``settle_s`` (the tick sends its command meanwhile), then sends what has
    gathered, so a batch falls in the gap before the next pose.  :meth:`finish`
    sends the rest and, with ``close``, flushes and disconnects the stream.
    """

    def __init__(self, rec: rr.RecordingStream, *, period_s: float = REALTIME_PERIOD_S, settle_s: float = 0.0003,
                 pause_s: float = 0.0001, close: bool = False,
                 wall_clock: Callable[[], float] = time.monotonic) -> None:
        self._rec = rec
        self._recorder = FlightRecorder(rec)
        self._period_s = period_s
        self._settle_s = settle_s
        self._pause_s = pause_s
        self._close = close
        self._wall_clock = wall_clock
        self._next_send_wall = 0.0
        self._rows: collections.deque[tuple[float, ...]] = collections.deque()
        self._events: collections.deque[tuple[float, str]] = collections.deque()
        self._events_seen = 0
        self._due = threading.Event()
        self._stopping = False
        self._worker: threading.Thread | None = None

    @property
    def recording(self) -> rr.RecordingStream:
        """The stream this sink writes to."""
        return self._rec

    def start(self, mission: Mission, plan: FlightPlan) -> None:
        """Log the scene and start the sending thread."""
        self._recorder.log_scene(plan_document(mission, plan))
        self._recorder.log_styles()
        self._next_send_wall = self._wall_clock() + self._period_s
        self._worker = threading.Thread(target=self._run, name="rerun-sink", daemon=True)
        self._worker.start()

    def sample(self, row: tuple[float, ...]) -> None:
        """Queue one samples row (hot path: an append and a clock read)."""
        self._rows.append(row)
        now = self._wall_clock()
        if now >= self._next_send_wall:
            self._next_send_wall = now + self._period_s
            self._due.set()

    def event(self, time_s: float, text: str) -> None:
        """Queue one event."""
        self._events.append((time_s, text))
        self._events_seen += 1

    def finish(self, result: FlightResult) -> None:
        """Send what is left, plus the events added after the loop (link counters)."""
        self._stopping = True
        self._due.set()
        if self._worker is not None:
            self._worker.join()
        self._drain(pause_s=0.0)
        self._recorder.log_events(result.events[self._events_seen:])
        if self._close:
            close_recording(self._rec)

    def _run(self) -> None:
        while True:
            self._due.wait()
            self._due.clear()
            if self._stopping:
                return
            time.sleep(self._settle_s)
            self._drain(pause_s=self._pause_s)

    def _drain(self, *, pause_s: float) -> None:
        n = len(self._rows)
        if n:
            rows = np.array([self._rows.popleft() for _ in range(n)], dtype=float)
            self._recorder.log_samples(rows, pause_s=pause_s)
        m = len(self._events)
        if m:
            self._recorder.log_events([self._events.popleft() for _ in range(m)])
