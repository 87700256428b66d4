"""Unit tests for the Rerun recording: batching, pose rate, sink lifecycle, layout, options.

Every recording goes to a file in the test's folder and is read back with
Rerun's own reader; nothing here opens a socket.
"""

from __future__ import annotations

import argparse
import math
import socket
import threading
import uuid
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from flight.errors import ConfigError
from flight.flightplan import make_flight_plan
from flight.frames import quaternion_from_euler
from flight.mission import load_mission
from flight.offboard.result import FLAG_COASTING, SAMPLE_COLUMNS, FlightResult
from flight.viewer.layout import flight_blueprint, plan_blueprint
from flight.viewer.options import targets_from_args
from flight.viewer.process import viewer_environment, viewer_executable
from flight.viewer.recorder import FlightRecorder, body_quaternions_xyzw
from flight.viewer.schema import TIMELINE
from flight.viewer.sink import RerunSink
from flight.viewer.stream import RerunTargets, close_recording, follow_newest, open_recording

MISSIONS = Path(__file__).resolve().parents[2] / "missions"
_COL = {name: i for i, name in enumerate(SAMPLE_COLUMNS)}


def _rows(n: int, rate_hz: float = 200.0, pose_every: int = 2) -> np.ndarray:
    """A samples table flying a circle: a pose every ``pose_every`` ticks (age grows in between)."""
    rows = np.zeros((n, len(SAMPLE_COLUMNS)))
    t = 1.0 + np.arange(n) / rate_hz
    rows[:, _COL["t_s"]] = t
    rows[:, _COL["x_des_m"]] = np.cos(t)
    rows[:, _COL["y_des_m"]] = np.sin(t)
    rows[:, _COL["z_des_m"]] = 1.5
    rows[:, _COL["x_m"]] = np.cos(t) + 0.01
    rows[:, _COL["y_m"]] = np.sin(t) - 0.02
    rows[:, _COL["z_m"]] = 1.5
    rows[:, _COL["thrust_n"]] = 0.3
    rows[:, _COL["roll_cmd_rad"]] = 0.05
    rows[:, _COL["yaw_rad"]] = 0.2
    rows[:, _COL["pose_age_s"]] = 0.004 + (np.arange(n) % pose_every) / rate_hz
    rows[::7, _COL["flags"]] = FLAG_COASTING
    return rows


def _recording(path: Path) -> rr.RecordingStream:
    return open_recording("test", RerunTargets(save_path=path), flight_blueprint())


def _read(path: Path) -> dict[str, list[tuple[int, object]]]:
    """Temporal data per entity: sorted ``(time_ns, values)`` pairs."""
    out: dict[str, list[tuple[int, object]]] = {}
    for chunk in RrdReader(path).stream():
        if chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        times = batch.column(TIMELINE).cast("int64").to_pylist()
        data = [batch.column(name).to_pylist() for name in batch.schema.names if ":" in name]
        out.setdefault(str(chunk.entity_path), []).extend(zip(times, zip(*data)))
    return {k: sorted(v, key=repr) for k, v in out.items()}


def test_that_the_recording_does_not_depend_on_how_rows_are_batched(tmp_path: Path) -> None:
    # Fixture
    rows = _rows(401)
    one, many = tmp_path / "one.rrd", tmp_path / "many.rrd"
    # Test
    rec = _recording(one)
    FlightRecorder(rec).log_samples(rows)
    close_recording(rec)
    rec = _recording(many)
    recorder = FlightRecorder(rec)
    for batch in np.array_split(rows, [1, 2, 50, 51, 230]):
        recorder.log_samples(batch)
    close_recording(rec)
    # Assert
    a, b = _read(one), _read(many)
    assert a == b
    assert all(len(v) == len(rows) for v in a.values())


def test_that_the_pose_rate_recovers_the_mocap_rate(tmp_path: Path) -> None:
    # Fixture: 200 Hz ticks, a pose every other tick = 100 Hz
    rows = _rows(600, pose_every=2)
    path = tmp_path / "rate.rrd"
    # Test
    rec = _recording(path)
    recorder = FlightRecorder(rec)
    for batch in np.array_split(rows, 7):
        recorder.log_samples(batch)
    close_recording(rec)
    # Assert
    rate = [v[0][0] for _, v in _read(path)["/link/pose_rate_hz"]]
    assert rate[-1] == pytest.approx(100.0, abs=1.0)
    assert min(rate[250:]) >= 99.0


def test_that_the_vehicle_pose_is_the_estimate_with_commanded_tilt_and_measured_yaw(tmp_path: Path) -> None:
    # Fixture
    rows = _rows(3)
    path = tmp_path / "pose.rrd"
    # Test
    rec = _recording(path)
    FlightRecorder(rec).log_samples(rows)
    close_recording(rec)
    # Assert
    (_, (quaternion, translation)), *_ = _read(path)["/world/vehicle"]
    x, y, z, w = quaternion[0]
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    assert roll == pytest.approx(0.05, abs=1e-6)
    assert yaw == pytest.approx(0.2, abs=1e-6)
    assert translation[0] == pytest.approx(list(rows[0, [_COL["x_m"], _COL["y_m"], _COL["z_m"]]]))


def test_that_the_drawn_attitude_is_frames_quaternion_from_euler() -> None:
    # Fixture
    rng = np.random.default_rng(6)
    rows = np.zeros((50, len(SAMPLE_COLUMNS)))
    for name, scale in (("roll_cmd_rad", 0.6), ("pitch_cmd_rad", 0.6), ("yaw_rad", 3.1)):
        rows[:, _COL[name]] = rng.uniform(-scale, scale, len(rows))
    # Test
    xyzw = body_quaternions_xyzw(rows)
    # Assert
    for row, q in zip(rows, xyzw):
        w, x, y, z = quaternion_from_euler(row[_COL["roll_cmd_rad"]], row[_COL["pitch_cmd_rad"]], row[_COL["yaw_rad"]])
        assert np.allclose(q, [x, y, z, w], atol=1e-12) or np.allclose(q, [-x, -y, -z, -w], atol=1e-12)


def test_that_the_sink_sends_every_row_and_event_including_those_added_after_the_loop(tmp_path: Path) -> None:
    # Fixture
    mission = load_mission(MISSIONS / "go2waypoint.yaml")
    plan = make_flight_plan(mission)
    rows = _rows(250)
    path = tmp_path / "sink.rrd"
    sink = RerunSink(_recording(path), period_s=0.001, close=True)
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
    data = _read(path)
    assert len(data["/position/x"]) == len(rows)
    assert len(data["/world/flown_path"]) == len(rows)
    events = [(t, sorted(s for column in v for s in column)) for t, v in data["/events"]]
    assert events == [(1_000_000_000, ["INFO", "phase TRACK"]), (1_500_000_000, ["WARN", "pose dropout"]),
                      (2_000_000_000, ["INFO", "link: 3 packets in"])]
    static = {str(c.entity_path) for c in RrdReader(path).stream() if c.is_static}
    assert {"/world/bounds", "/world/path", "/world/waypoints", "/world/trajectory", "/world/vehicle/body"} <= static


def test_that_two_recordings_in_one_process_are_independent_and_global_state_is_untouched(tmp_path: Path) -> None:
    # Fixture / Test
    a = _recording(tmp_path / "a.rrd")
    b = _recording(tmp_path / "b.rrd")
    FlightRecorder(a).log_samples(_rows(5))
    FlightRecorder(b).log_samples(_rows(9))
    close_recording(a)
    close_recording(b)
    # Assert
    assert a.get_recording_id() != b.get_recording_id()
    assert rr.get_global_data_recording() is None
    assert len(_read(tmp_path / "a.rrd")["/position/x"]) == 5
    assert len(_read(tmp_path / "b.rrd")["/position/x"]) == 9


def test_that_the_blueprints_build() -> None:
    # Fixture / Test / Assert
    for blueprint in (flight_blueprint(), plan_blueprint()):
        rec = rr.RecordingStream("blueprint-test", recording_id=uuid.uuid4())
        rec.send_blueprint(blueprint)


def test_that_a_recording_file_carries_the_layout_with_the_time_panel_on_vehicle_time(tmp_path: Path) -> None:
    # Fixture
    path = tmp_path / "layout.rrd"
    # Test
    close_recording(_recording(path))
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


class _FakeViewer:
    """Stands in for ``rerun.Viewer``: records ``set_time`` calls, raises ``error``, or waits for ``answer``."""

    def __init__(self, calls: list[tuple[object, ...]], url: str, error: Exception | None = None,
                 answer: threading.Event | None = None) -> None:
        self._calls, self._url, self._error, self._answer = calls, url, error, answer

    def set_time(self, timeline: str, *, play_state: str, recording: str) -> None:
        if self._answer is not None:
            self._answer.wait()
        if self._error is not None:
            raise self._error
        self._calls.append((self._url, timeline, play_state, recording))


def test_that_every_live_viewer_is_told_to_follow_the_newest_tick_of_this_recording(tmp_path: Path) -> None:
    # Fixture
    calls: list[tuple[object, ...]] = []
    rec = _recording(tmp_path / "follow.rrd")
    urls = ["rerun+http://127.0.0.1:1/proxy", "rerun+http://127.0.0.1:2/proxy"]
    # Test
    ok = follow_newest(rec, urls, connect_viewer=lambda url: _FakeViewer(calls, url))
    close_recording(rec)
    # Assert
    store_id = f"Recording:flight-stack:{rec.get_recording_id()}"
    assert ok
    assert calls == [(url, TIMELINE, "following", store_id) for url in urls]


def test_that_a_viewer_refusing_the_play_state_is_logged_and_does_not_stop_the_flight(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    # Fixture
    rec = _recording(tmp_path / "refused.rrd")
    refusal = ConnectionError("unknown service rerun.viewer_control (Unimplemented)")
    # Test
    ok = follow_newest(rec, ["rerun+http://127.0.0.1:1/proxy"],
                       connect_viewer=lambda url: _FakeViewer([], url, refusal))
    close_recording(rec)
    # Assert
    assert not ok
    assert "did not take the play state 'following'" in caplog.text and "Unimplemented" in caplog.text


def test_that_a_viewer_that_never_answers_does_not_hold_up_the_flight(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    # Fixture: a listener that accepts and never answers (the call would block indefinitely)
    rec = _recording(tmp_path / "silent.rrd")
    answer = threading.Event()
    # Test
    ok = follow_newest(rec, ["rerun+http://127.0.0.1:1/proxy"], answer_timeout_s=0.0,
                       connect_viewer=lambda url: _FakeViewer([], url, answer=answer))
    answer.set()
    close_recording(rec)
    # Assert
    assert not ok
    assert "no answer within 0 s" in caplog.text


def test_that_a_recording_to_a_file_only_asks_no_viewer_anything(tmp_path: Path) -> None:
    # Fixture
    calls: list[tuple[object, ...]] = []
    # Test
    rec = open_recording("file only", RerunTargets(save_path=tmp_path / "f.rrd"), flight_blueprint(),
                         connect_viewer=lambda url: _FakeViewer(calls, url))
    close_recording(rec)
    # Assert
    assert calls == []


def test_that_the_spawned_viewer_runs_with_analytics_off_and_is_the_binary_itself() -> None:
    # Fixture
    base = {"PATH": "/usr/bin"}
    # Test
    env = viewer_environment(base)
    # Assert
    assert env["CI"] and base == {"PATH": "/usr/bin"}
    assert viewer_executable().name in ("rerun", "rerun.exe")
    assert viewer_executable().parent.name == "rerun_cli"


def test_that_a_connect_address_must_be_a_rerun_grpc_url_with_something_listening() -> None:
    # Fixture: a loopback listener stands in for a viewer
    with socket.create_server(("127.0.0.1", 0)) as listener:
        port = listener.getsockname()[1]
        args = argparse.Namespace(viewer=False, rerun_connect=f"127.0.0.1:{port}", rerun_save=None)
        # Test / Assert
        with pytest.raises(ConfigError, match="rerun\\+http"):
            targets_from_args(args)
        args.rerun_connect = f"rerun+http://127.0.0.1:{port}/proxy"
        assert targets_from_args(args).enabled
    with pytest.raises(ConfigError, match="nothing accepts connections"):
        targets_from_args(args)
