"""The run log: rows written as they come (at least every 0.5 s of flight time, and at every
event), the finished file the same bytes as the whole table written at once, and a summary rebuilt
from what a killed process left."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from flight.errors import ConfigError
from flight.offboard.result import SAMPLE_COLUMNS, FlightResult, Phase
from flight.runlog import FLUSH_PERIOD_S, INCOMPLETE_MESSAGE, RunLog, read_samples, read_summary

_WIDTH = len(SAMPLE_COLUMNS)


def _rows(n: int, rate_hz: float = 200.0, seed: int = 7) -> list[tuple[float, ...]]:
    """``n`` rows at ``rate_hz``, TRACK, with values of every magnitude and sign %.9g meets."""
    rng = np.random.default_rng(seed)
    values = rng.normal(0.0, 1.0, (n, _WIDTH)) * 10.0 ** rng.integers(-12, 6, (n, _WIDTH))
    values[:, 0] = np.arange(n) / rate_hz
    values[:, 1] = float(Phase.TRACK)
    values[:, -1] = 0.0
    values[0, 5] = -0.0
    return [tuple(float(v) for v in row) for row in values]


def _written_rows(path: Path) -> int:
    return path.read_text(encoding="utf-8").count("\n") - 1


def test_that_rows_wait_in_memory_at_most_half_a_second_of_flight(tmp_path: Path) -> None:
    # Fixture
    log = RunLog(tmp_path)
    log.start(None, None)  # type: ignore[arg-type]  # a run log needs neither
    rows = _rows(1000)
    # Test / Assert: after every tick, what is on file is at most 0.5 s behind it.
    lags = []
    for i, row in enumerate(rows):
        log.sample(row)
        written = _written_rows(tmp_path / "samples.csv")
        assert written >= 1
        lags.append(row[0] - rows[written - 1][0])
    assert max(lags) == pytest.approx(FLUSH_PERIOD_S - 1 / 200.0)
    assert min(lags) == 0.0
    log.close()


def test_that_an_event_writes_the_rows_before_it_at_once(tmp_path: Path) -> None:
    # Fixture
    log = RunLog(tmp_path)
    log.start(None, None)  # type: ignore[arg-type]
    rows = _rows(30)
    for row in rows[:30]:
        log.sample(row)
    before = _written_rows(tmp_path / "samples.csv")
    # Test
    log.event(0.145, "pose dropout: coasting on prediction")
    # Assert
    assert before < 30 and _written_rows(tmp_path / "samples.csv") == 30
    assert json.loads((tmp_path / "events.jsonl").read_text()) == {"t_s": 0.145, "event": "pose dropout: coasting on prediction"}
    log.close()


def test_that_the_finished_file_is_the_table_written_at_once(tmp_path: Path) -> None:
    # Fixture
    rows = _rows(777)
    log = RunLog(tmp_path / "log")
    (tmp_path / "log").mkdir()
    log.start(None, None)  # type: ignore[arg-type]
    # Test
    for i, row in enumerate(rows):
        log.sample(row)
        if i % 97 == 0:
            log.event(row[0], f"event {i}")
    log.finish(FlightResult(events=[(row[0], f"event {i}") for i, row in enumerate(rows) if i % 97 == 0]
                            + [(9.0, "link: counters")]))
    np.savetxt(tmp_path / "whole.csv", np.asarray(rows), delimiter=",", header=",".join(SAMPLE_COLUMNS), comments="", fmt="%.9g")
    # Assert
    assert (tmp_path / "log" / "samples.csv").read_bytes() == (tmp_path / "whole.csv").read_bytes()
    events = [json.loads(line) for line in (tmp_path / "log" / "events.jsonl").read_text().splitlines()]
    assert len(events) == 10 and events[-1] == {"t_s": 9.0, "event": "link: counters"}


def _killed_run(tmp_path: Path, rows: list[tuple[float, ...]], cut: bytes = b"") -> Path:
    log = RunLog(tmp_path)
    log.start(None, None)  # type: ignore[arg-type]
    log.event(0.0, "phase TRACK")
    for row in rows:
        log.sample(row)
    log.close()
    with open(tmp_path / "samples.csv", "ab") as f:
        f.write(cut)
    (tmp_path / "plan.json").write_text(json.dumps({"mission": "m", "trajectory_kind": "quintic", "trajectory_duration_s": 5.0}))
    (tmp_path / "mission.yaml").write_text("mission: {name: m}\nvehicle_profile: {name: nano}\n")
    return tmp_path


def test_that_a_run_without_summary_is_rebuilt_incomplete_up_to_its_last_tick(tmp_path: Path) -> None:
    # Fixture: a row cut short by the crash at the end.
    rows = _rows(301)
    run_dir = _killed_run(tmp_path, rows, cut=b"1.505,6,0.3,1e-0")
    # Test
    summary: dict[str, Any] = read_summary(run_dir)
    # Assert
    assert summary["complete"] is False and summary["outcome"] == "INCOMPLETE"
    assert summary["outcome_message"] == INCOMPLETE_MESSAGE
    assert summary["last_tick_s"] == rows[-1][0] == 1.5 and summary["samples"] == 301 == summary["tracked_samples"]
    assert summary["mission"] == "m" and summary["vehicle"] == "nano" and summary["trajectory_kind"] == "quintic"
    assert summary["events"] == [{"t_s": 0.0, "event": "phase TRACK"}]
    table = np.asarray(rows)
    expected = np.abs(table[:, 6:9] - table[:, 3:6]).mean(axis=0)
    assert summary["position_error"]["average"] == pytest.approx(expected, rel=1e-6)


def test_that_a_written_summary_is_read_as_complete(tmp_path: Path) -> None:
    (tmp_path / "summary.json").write_text(json.dumps({"mission": "m", "outcome": "COMPLETED"}))
    assert read_summary(tmp_path) == {"mission": "m", "outcome": "COMPLETED", "complete": True}


@pytest.mark.parametrize(("content", "field"), [
    ("x,y\n1,2\n", "header"),
    (",".join(SAMPLE_COLUMNS) + "\n1,2,3\n" + ",".join(["0"] * _WIDTH) + "\n", "line 2"),
    (",".join(SAMPLE_COLUMNS) + "\n" + ",".join(["0"] * _WIDTH) + "\n" + ",".join(["zero"] * _WIDTH) + "\n", "line 3"),
])
def test_that_a_damaged_samples_file_is_an_error_naming_file_and_line(tmp_path: Path, content: str, field: str) -> None:
    path = tmp_path / "samples.csv"
    path.write_text(content)
    with pytest.raises(ConfigError, match=field) as info:
        read_samples(path)
    assert str(path) in str(info.value) and "Fix:" in str(info.value)


def test_that_a_folder_without_samples_or_summary_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no summary.json either"):
        read_summary(tmp_path)
