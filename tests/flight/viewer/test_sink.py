"""Unit tests of :mod:`flight.viewer.sink`: every row and event reaches the recording.

The recording goes to a file in the test's folder and is read back with
Rerun's own reader; nothing here opens a socket.
"""

from __future__ import annotations

from pathlib import Path

from rerun.chunk import RrdReader

from flight.flightplan import make_flight_plan
from flight.mission import load_mission
from flight.offboard.result import FlightResult
from flight.viewer.sink import RerunSink
from tests.flight.viewer.recordings import file_recording, read_temporal, sample_rows

MISSIONS = Path(__file__).resolve().parents[3] / "missions"


def test_that_the_sink_sends_every_row_and_event_including_those_added_after_the_loop(tmp_path: Path) -> None:
    # Fixture
    mission = load_mission(MISSIONS / "go2waypoint.yaml")
    plan = make_flight_plan(mission)
    rows = sample_rows(250)
    path = tmp_path / "sink.rrd"
    sink = RerunSink(file_recording(path), period_s=0.001, close=True)
    result = FlightResult(events=[(1.0, "phase TRACK"), (1.5, "pose dropout"), (2.0, "link: 3 packets in")])
    # Test
    sink.start(mission, plan)
    for i, row in enumerate(rows):
        sink.sample(tuple(row))
        if i == 10:
            sink.event(1.0, "phase TRACK")
        if i == 100:
            sink.event(1.5, "pose dropout")
    sink.finish(result)
    # Assert
    data = read_temporal(path)
    assert len(data["/position/x"]) == len(rows)
    assert len(data["/world/flown_path"]) == len(rows)
    events = [(t, sorted(s for column in v for s in column)) for t, v in data["/events"]]
    assert events == [(1_000_000_000, ["INFO", "phase TRACK"]), (1_500_000_000, ["WARN", "pose dropout"]),
                      (2_000_000_000, ["INFO", "link: 3 packets in"])]
    static = {str(c.entity_path) for c in RrdReader(path).stream() if c.is_static}
    assert {"/world/bounds", "/world/path", "/world/waypoints", "/world/trajectory", "/world/vehicle/body"} <= static
