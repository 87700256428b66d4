"""Replaying a run directory: its recording rebuilt from the files a flight wrote.

:func:`replay_run` reads ``plan.json``, ``samples.csv``, the events (``summary.json``,
or the run log's ``events.jsonl`` of a flight killed before it wrote one: see
:mod:`flight.runlog`) and ``mission.yaml`` for the flight volume of runs whose plan
does not carry it
and writes them through the same :class:`.recorder.FlightRecorder` as the live
sink, so the replay gives the live recording's data.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import rerun as rr
import yaml

from flight.errors import ConfigError
from flight.offboard.result import SAMPLE_COLUMNS
from flight.runlog import read_samples, read_summary
from flight.viewer.recorder import FlightRecorder

__all__ = ["replay_run"]


def replay_run(run_dir: Path, rec: rr.RecordingStream) -> int:
    """Rebuild a flight's recording from its run directory; returns the number of rows.

    Raises
    ------
    ConfigError
        A file of the run directory is missing or unreadable.
    """
    doc = _read_json(run_dir / "plan.json")
    summary = read_summary(run_dir)  # rebuilt from the run log if the flight never wrote one
    mission_file = run_dir / "mission.yaml"
    if "flight_volume_m" not in doc and mission_file.is_file():
        flown = yaml.safe_load(mission_file.read_text(encoding="utf-8")) or {}
        volume = (flown.get("vehicle_profile") or {}).get("flight_volume_m")
        if volume is not None:
            doc["flight_volume_m"] = volume
    rows = read_samples(run_dir / "samples.csv")  # a last line cut short (a killed flight) is dropped
    recorder = FlightRecorder(rec)
    recorder.log_scene(doc)
    recorder.log_styles()
    recorder.log_samples(rows.reshape(-1, len(SAMPLE_COLUMNS)))
    recorder.log_events([(float(e["t_s"]), str(e["event"])) for e in summary.get("events", [])])
    return len(rows)


def _read_json(path: Path) -> dict[str, Any]:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(str(path), "", f"cannot read ({exc.strerror})", "give a run directory written by 'flight fly'") from exc
    except json.JSONDecodeError as exc:
        raise ConfigError(str(path), "", f"not valid JSON ({exc.msg})", "give a run directory written by 'flight fly'") from exc
    if not isinstance(doc, dict):
        raise ConfigError(str(path), "", "not a JSON object", "give a run directory written by 'flight fly'")
    return doc
