"""Unit tests of :mod:`flight.viewer.layout`: the blueprints build and travel in a recording file."""

from __future__ import annotations

import uuid
from pathlib import Path

import rerun as rr
from rerun.chunk import RrdReader

from flight.viewer.layout import flight_blueprint, plan_blueprint
from flight.viewer.schema import TIMELINE
from flight.viewer.stream import close_recording
from tests.flight.viewer.recordings import file_recording


def test_that_the_blueprints_build() -> None:
    # Fixture / Test / Assert
    for blueprint in (flight_blueprint(), plan_blueprint()):
        rec = rr.RecordingStream("blueprint-test", recording_id=uuid.uuid4())
        rec.send_blueprint(blueprint)


def test_that_a_recording_file_carries_the_layout_with_the_time_panel_on_vehicle_time(tmp_path: Path) -> None:
    # Fixture
    path = tmp_path / "layout.rrd"
    # Test
    close_recording(file_recording(path))
    # Assert: the blueprint travels in the file; since Rerun 0.46 it holds no play state
    reader = RrdReader(path)
    (blueprint,) = reader.blueprints()
    panels = {}
    for chunk in reader.stream(store=blueprint):
        batch = chunk.to_record_batch()
        panels[str(chunk.entity_path)] = {n: batch.column(n).to_pylist()[0] for n in batch.schema.names if ":" in n}
    assert panels["/time_panel"]["TimePanelBlueprint:timeline"] == [TIMELINE]
    assert not any("play_state" in name for name in panels["/time_panel"])
    assert panels["/viewport"]["ViewportBlueprint:auto_views"] == [False]
