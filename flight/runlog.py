"""The run directory's flight record, written as the flight goes and read back after it.

:class:`RunLog` is a flight sink (:mod:`flight.offboard.sinks`) that appends every
control tick to ``samples.csv`` and every event to ``events.jsonl`` while the vehicle
flies, so that an offboard process killed mid-flight (``kill -9``, a power cut) leaves
its run directory readable up to its last flush:

* each row is formatted as it comes (8 us a row here: spread over the ticks, not a
  millisecond's burst every flush in the control loop's latency), kept in memory and
  written together, one ``write`` per flush: at least every :data:`FLUSH_PERIOD_S` of
  flight time and at every event, so a crash loses at most that much of the flight;
* each flush hands the bytes to the operating system, which keeps them when the
  process dies; a crash of the operating system itself may still lose what it had not
  written to the disk;
* the finished ``samples.csv`` is byte for byte what the whole table written at the end
  gives (the header :data:`~flight.offboard.result.SAMPLE_COLUMNS`, values ``%.9g``).

:func:`read_summary` gives a run directory's summary: its ``summary.json``, or, where the
offboard process ended without writing one, a summary rebuilt from ``samples.csv``,
``events.jsonl``, ``plan.json`` and ``mission.yaml``, marked incomplete
(``"complete": false``) and naming its last tick's time.  A last line cut short by the
crash (no newline at its end) is dropped.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import numpy as np
import yaml

from flight.errors import ConfigError
from flight.metrics import tracking_errors
from flight.offboard.result import SAMPLE_COLUMNS

if TYPE_CHECKING:
    from flight.flightplan import FlightPlan
    from flight.mission import Mission
    from flight.offboard.result import FlightResult

__all__ = ["EVENTS_FILE", "FLUSH_PERIOD_S", "INCOMPLETE_MESSAGE", "SAMPLES_FILE", "RunLog", "read_summary", "rebuild_summary"]

SAMPLES_FILE = "samples.csv"
EVENTS_FILE = "events.jsonl"
FLUSH_PERIOD_S = 0.5
"""Longest stretch of flight time, s, whose rows wait in memory before they are written."""

INCOMPLETE_MESSAGE = "INCOMPLETE: the offboard process ended without writing its summary"
"""The outcome message of a summary rebuilt from a run directory without ``summary.json``."""

_HEADER = ",".join(SAMPLE_COLUMNS) + "\n"
_ROW_FORMAT = ",".join(["%.9g"] * len(SAMPLE_COLUMNS)) + "\n"  # what np.savetxt(fmt="%.9g") writes


class RunLog:
    """Appends a flight's samples and events to its run directory as they come (a flight sink).

    Parameters
    ----------
    run_dir:
        The run directory (it must exist when :meth:`start` is called).
    flush_period_s:
        Longest stretch of flight time, s, between two writes of the rows.

    Nothing is opened before :meth:`start`; :meth:`close` (also called by
    :meth:`finish`) writes what is left and closes both files, and may be called
    more than once.
    """

    def __init__(self, run_dir: Path, *, flush_period_s: float = FLUSH_PERIOD_S) -> None:
        self.run_dir = run_dir
        self._period_s = flush_period_s
        self._rows: list[str] = []
        self._events: list[str] = []
        self._events_seen = 0
        self._next_flush_s = -math.inf
        self._samples: IO[str] | None = None
        self._event_file: IO[str] | None = None

    def start(self, mission: Mission, plan: FlightPlan) -> None:
        """Create ``samples.csv`` (its header) and ``events.jsonl``, replacing earlier ones."""
        self._samples = open(self.run_dir / SAMPLES_FILE, "w", encoding="utf-8", newline="")  # noqa: SIM115
        self._event_file = open(self.run_dir / EVENTS_FILE, "w", encoding="utf-8", newline="")  # noqa: SIM115
        self._samples.write(_HEADER)
        self._samples.flush()

    def sample(self, row: tuple[float, ...]) -> None:
        """One control tick (hot path): formatted, kept, and written once ``flush_period_s`` of flight time has gone by."""
        self._rows.append(_ROW_FORMAT % row)
        if row[0] >= self._next_flush_s:
            self.flush()
            self._next_flush_s = row[0] + self._period_s

    def event(self, time_s: float, text: str) -> None:
        """An event: written at once, with the rows before it."""
        self._events_seen += 1
        self._events.append(json.dumps({"t_s": time_s, "event": text}) + "\n")
        self.flush()

    def flush(self) -> None:
        """Write the rows and events gathered so far (one write per file) and hand them to the system."""
        if self._samples is not None and self._rows:
            self._samples.write("".join(self._rows))
            self._samples.flush()
        self._rows.clear()
        if self._event_file is not None and self._events:
            self._event_file.write("".join(self._events))
            self._event_file.flush()
        self._events.clear()

    def finish(self, result: FlightResult) -> None:
        """The events the runner added after the loop (link counters), then everything written and closed."""
        for time_s, text in result.events[self._events_seen:]:
            self._events_seen += 1
            self._events.append(json.dumps({"t_s": time_s, "event": text}) + "\n")
        self.close()

    def close(self) -> None:
        """Write what is left and close both files."""
        self.flush()
        for f in (self._samples, self._event_file):
            if f is not None:
                f.close()
        self._samples = self._event_file = None


def read_summary(run_dir: Path) -> dict[str, Any]:
    """The run's ``summary.json`` (``"complete": true`` added), else one rebuilt by :func:`rebuild_summary`.

    Raises
    ------
    ConfigError
        Neither a readable ``summary.json`` nor the files to rebuild one from.
    """
    path = run_dir / "summary.json"
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return rebuild_summary(run_dir)
    except OSError as exc:
        raise ConfigError(str(path), "", f"cannot read ({exc.strerror})", "give a run directory written by 'flight fly'") from exc
    try:
        summary: dict[str, Any] = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ConfigError(str(path), "", f"not valid JSON ({exc.msg})", "give a run directory written by 'flight fly'") from exc
    summary.setdefault("complete", True)
    return summary


def rebuild_summary(run_dir: Path) -> dict[str, Any]:
    """A summary from what a run directory holds without ``summary.json``.

    Tables I-II come from ``samples.csv`` (:func:`flight.metrics.tracking_errors`, as in a
    finished run's summary), the events from ``events.jsonl``, the mission's name and vehicle
    from ``mission.yaml``, the trajectory from ``plan.json``.  The run is marked incomplete:
    ``"complete": false``, ``outcome`` ``INCOMPLETE``; ``last_tick_s`` is its last row's time
    (``None`` without rows), ``wall_time_s`` is ``None`` (unknown).

    Raises
    ------
    ConfigError
        No ``samples.csv`` (not a run directory), or a line inside it that cannot be read.
    """
    samples = read_samples(run_dir / SAMPLES_FILE)
    mission = _read_yaml(run_dir / "mission.yaml")
    plan = _read_json(run_dir / "plan.json")
    flown = mission.get("mission", {}) if isinstance(mission.get("mission"), dict) else {}
    profile = mission.get("vehicle_profile", {}) if isinstance(mission.get("vehicle_profile"), dict) else {}
    errors = tracking_errors(samples, SAMPLE_COLUMNS)
    duration = float(samples[-1, 0] - samples[0, 0]) if len(samples) else 0.0
    kind = plan.get("trajectory_kind", "")
    return {
        "mission": flown.get("name", plan.get("mission", run_dir.name)),
        "complete": False,
        "completed": False,
        "outcome": "INCOMPLETE",
        "outcome_message": INCOMPLETE_MESSAGE,
        "last_tick_s": float(samples[-1, 0]) if len(samples) else None,
        "trajectory_kind": kind,
        "trajectory_duration_s": plan.get("trajectory_duration_s"),
        "vehicle": profile.get("name", ""),
        "duration_s": duration,
        "samples": len(samples),
        "tracked_samples": errors["samples"],
        "wall_time_s": None,
        "position_error": errors["position_error"],
        "velocity_error": errors["velocity_error"],
        "events": read_events(run_dir / EVENTS_FILE),
        "link": {},
    }


_OLDEST_WIDTH = SAMPLE_COLUMNS.index("flags") + 1
"""Columns of the oldest samples table :func:`read_samples` reads."""


def read_samples(path: Path) -> np.ndarray:
    """``samples.csv`` as an ``(N, len(SAMPLE_COLUMNS))`` array; a last line without its newline is dropped.

    Raises
    ------
    ConfigError
        The file is missing, its header is not the samples table's, or a complete line is not a row.
    """
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise ConfigError(str(path), "", f"cannot read ({exc.strerror}), and there is no summary.json either",
                          "give a run directory written by 'flight fly'") from exc
    lines = text.split("\n")[:-1]  # the piece after the last newline was cut short, if anything
    header = lines[0].split(",") if lines else []
    # Runs from before the measured roll and pitch were recorded have the first columns only:
    # those read as they were, the newer columns as NaN.
    if len(header) < _OLDEST_WIDTH or tuple(header) != SAMPLE_COLUMNS[:len(header)]:
        raise ConfigError(str(path), "header", "is not the samples table's header",
                          "give a run directory written by 'flight fly'")
    width = len(header)
    rows = np.full((len(lines) - 1, len(SAMPLE_COLUMNS)), np.nan)
    for i, line in enumerate(lines[1:]):
        fields = line.split(",")
        try:
            if len(fields) != width:
                raise ValueError(f"{len(fields)} values, expected {width}")
            rows[i, :width] = [float(v) for v in fields]
        except ValueError as exc:
            raise ConfigError(str(path), f"line {i + 2}", f"is not a samples row ({exc})",
                              "repair or remove the line; only a last line cut short is dropped on its own") from None
    return rows


def read_events(path: Path) -> list[dict[str, Any]]:
    """``events.jsonl`` as ``{"t_s", "event"}`` records; a missing file gives none, a last line cut short is dropped."""
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except FileNotFoundError:
        return []
    except OSError as exc:
        raise ConfigError(str(path), "", f"cannot read ({exc.strerror})", "give a run directory written by 'flight fly'") from exc
    events = []
    for number, line in enumerate(text.split("\n")[:-1], start=1):
        try:
            record = json.loads(line)
        except json.JSONDecodeError as exc:
            raise ConfigError(str(path), f"line {number}", f"is not a JSON event ({exc.msg})",
                              "repair or remove the line; only a last line cut short is dropped on its own") from None
        if isinstance(record, dict):
            events.append(record)
    return events


def _read_json(path: Path) -> dict[str, Any]:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return {}  # the names and the trajectory are decoration; the samples carry the numbers
    return doc if isinstance(doc, dict) else {}


def _read_yaml(path: Path) -> dict[str, Any]:
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError):
        return {}
    return doc if isinstance(doc, dict) else {}
