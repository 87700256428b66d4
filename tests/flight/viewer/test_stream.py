"""Unit tests of :mod:`flight.viewer.stream`: independent recordings and the follow request.

Every recording goes to a file in the test's folder; the live viewers are
stand-ins for ``rerun.Viewer``, so nothing here opens a socket.
"""

from __future__ import annotations

import threading
from pathlib import Path

import pytest
import rerun as rr

from flight.viewer.layout import flight_blueprint
from flight.viewer.recorder import FlightRecorder
from flight.viewer.schema import TIMELINE
from flight.viewer.stream import RerunTargets, close_recording, follow_newest, open_recording
from tests.flight.viewer.recordings import file_recording, read_temporal, sample_rows


def test_that_two_recordings_in_one_process_are_independent_and_global_state_is_untouched(tmp_path: Path) -> None:
    # Fixture / Test
    a = file_recording(tmp_path / "a.rrd")
    b = file_recording(tmp_path / "b.rrd")
    FlightRecorder(a).log_samples(sample_rows(5))
    FlightRecorder(b).log_samples(sample_rows(9))
    close_recording(a)
    close_recording(b)
    # Assert
    assert a.get_recording_id() != b.get_recording_id()
    assert rr.get_global_data_recording() is None
    assert len(read_temporal(tmp_path / "a.rrd")["/position/x"]) == 5
    assert len(read_temporal(tmp_path / "b.rrd")["/position/x"]) == 9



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
    rec = file_recording(tmp_path / "follow.rrd")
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
    rec = file_recording(tmp_path / "refused.rrd")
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
    rec = file_recording(tmp_path / "silent.rrd")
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

