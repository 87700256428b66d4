"""End-to-end: a lockstep flight recorded with ``--rerun-save``, read back with Rerun's own reader.

The flight goes through the CLI (``flight fly ... --speed max --rerun-save``)
against the emulator process over loopback UDP; the recording goes to a file,
never to a socket.  The replay (``flight report RUN_DIR --rerun-save``) must
give the same data as the live recording.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rerun.chunk import RrdReader

from flight.cli import main
from flight.offboard import SAMPLE_COLUMNS
from flight.viewer import TIMELINE

TEMPORAL = [f"/{kind}/{axis}" for kind in ("position", "velocity") for axis in "xyz"] + [
    "/position_error", "/command/thrust_n", "/command/thrust_norm", "/command/attitude_rad",
    "/link/pose_rate_hz", "/link/pose_age_s", "/link/flags", "/world/flown_path", "/world/vehicle",
]
STATIC = ["/world/bounds", "/world/obstacles", "/world/path", "/world/waypoints", "/world/trajectory",
          "/world/vehicle/body"]  # the body last: a plan has none

# A few seconds of flight through the window map: obstacles, a planned path, 200 Hz.
SHORT_WINDOW_MISSION: dict[str, Any] = {
    "name": "rerun_window",
    "vehicle": "nano",
    "route": {"world": str(Path(__file__).resolve().parents[2] / "missions" / "worlds" / "window.yaml"),
              "start": [-1.0, -1.0, 1.5], "goal": [1.0, 0.0, 1.5], "resolution_m": 0.1, "margin_m": 0.2},
    "filter": {"method": "line_of_sight"},
    "trajectory": {"kind": "quintic", "allocation": "limits", "time_scaling": "auto"},
    "hold_s": 0.5,
    "emulator": {"mocap": {"rate_hz": 200.0}},
}


def _entities(path: Path) -> dict[str, dict[str, Any]]:
    """Per entity: static flag, rows, and the temporal data sorted by time as numpy arrays."""
    out: dict[str, dict[str, Any]] = {}
    for chunk in RrdReader(path).stream():
        entry = out.setdefault(str(chunk.entity_path), {"static": False, "rows": 0, "columns": {}})
        if chunk.is_static:
            entry["static"] = True
            continue
        batch = chunk.to_record_batch()
        entry["rows"] += batch.num_rows
        entry["columns"].setdefault("time", []).extend(batch.column(TIMELINE).cast("int64").to_pylist())
        for name in batch.schema.names:
            if ":" in name:
                entry["columns"].setdefault(name, []).extend(batch.column(name).to_pylist())
    for entry in out.values():
        cols = entry["columns"]
        if cols:
            order = np.argsort(cols["time"], kind="stable")
            entry["columns"] = {k: [v[i] for i in order] for k, v in cols.items()}
    return out


@pytest.mark.slow
def test_that_a_lockstep_flight_records_every_row_and_its_replay_matches(
        tmp_path: Path, write_mission: Callable[[dict[str, Any], str], Path]) -> None:
    # Fixture
    mission = write_mission(SHORT_WINDOW_MISSION, "rerun_window")
    run_dir, live, replay = tmp_path / "run", tmp_path / "live.rrd", tmp_path / "replay.rrd"
    # Test
    status = main(["fly", str(mission), "--speed", "max", "--run-dir", str(run_dir), "--rerun-save", str(live)])
    replay_status = main(["report", str(run_dir), "--rerun-save", str(replay)])
    # Assert
    assert status == 0 and replay_status == 0
    samples = np.loadtxt(run_dir / "samples.csv", delimiter=",", skiprows=1)
    assert samples.shape[1] == len(SAMPLE_COLUMNS)
    recorded = _entities(live)
    for entity in TEMPORAL:
        assert recorded[entity]["rows"] == len(samples), entity
    assert recorded["/events"]["rows"] >= 10
    for entity in STATIC:
        assert recorded[entity]["static"], entity
    times = np.array(recorded["/position/x"]["columns"]["time"]) * 1e-9
    np.testing.assert_allclose(times, samples[:, 0], atol=1e-6)

    replayed = _entities(replay)
    assert replayed.keys() == recorded.keys()
    for entity, entry in recorded.items():
        other = replayed[entity]
        assert other["rows"] == entry["rows"] and other["static"] == entry["static"], entity
        for name, values in entry["columns"].items():
            if name == "time":
                np.testing.assert_allclose(other["columns"][name], values, atol=1_000, err_msg=entity)
            elif name.startswith("TextLog"):
                assert other["columns"][name] == values, entity
            else:
                # samples.csv keeps 9 significant digits
                np.testing.assert_allclose(np.asarray(other["columns"][name], dtype=float),
                                           np.asarray(values, dtype=float), rtol=1e-6, atol=1e-7, err_msg=f"{entity} {name}")


def test_that_flight_plan_records_the_world_path_waypoints_and_trajectory(tmp_path: Path,
                                                                           write_mission: Callable[[dict[str, Any], str], Path]) -> None:
    # Fixture
    mission = write_mission(SHORT_WINDOW_MISSION, "rerun_window")
    out = tmp_path / "plan.rrd"
    # Test
    status = main(["plan", str(mission), "--rerun-save", str(out)])
    # Assert
    assert status == 0
    recorded = _entities(out)
    for entity in STATIC[:-1]:
        assert recorded[entity]["static"], entity
    assert "/world/vehicle/body" not in recorded  # no flight, no vehicle
    assert not any(entry["rows"] for entry in recorded.values())
