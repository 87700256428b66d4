"""End-to-end: a lockstep flight recorded with ``--rerun-save``, read back with Rerun's own reader.

The flight goes through the CLI (``flight fly ... --speed max --rerun-save``)
against the emulator process over loopback UDP; the recording goes to a file.
The replay (``flight report RUN_DIR --rerun-save``) must give the same data as
the live recording, and both files carry the documented layout (their
blueprint store, read back here as the viewer reads it).

One test streams a flight into a real viewer (``rerun --headless``, the binary
of the installed rerun-sdk) and asks it, through its control API, what it
shows; it is skipped where the viewer cannot start (no graphics adapter: it
needs a GPU or a software Vulkan such as Mesa's lavapipe), except under
``CI=true``, where that fails (``.ci/run`` installs lavapipe where it is missing).
"""

from __future__ import annotations

import os
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rerun as rr
import rerun.blueprint as rrb
from rerun.chunk import RrdReader

from flight.cli import main
from flight.errors import ConfigError
from flight.offboard.result import SAMPLE_COLUMNS
from flight.viewer.process import ViewerProcess
from flight.viewer.schema import TIMELINE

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



def _series(name: str, origin: str) -> tuple[Any, ...]:
    return ("TimeSeries", name, origin)


# The layout the README documents (docs/rerun-viewer.png): the 3-D scene over the events and
# link tabs on the left (2/5 of the width), the plots on the right: (kind, shares, children) for
# a container, (class, name, origin) for a view.
FLIGHT_LAYOUT = ("Horizontal", [2.0, 3.0], [
    ("Vertical", [3.0, 1.0], [
        ("3D", "scene", "world"),
        ("Tabs", None, [("TextLog", "events", "events"), _series("pose rate (Hz)", "link/pose_rate_hz"),
                        _series("pose age (s)", "link/pose_age_s"), _series("flags", "link/flags")]),
    ]),
    ("Vertical", None, [
        ("Horizontal", None, [_series(f"{a} position (m)", f"position/{a}") for a in "xyz"]),
        ("Horizontal", None, [_series(f"{a} velocity (m/s)", f"velocity/{a}") for a in "xyz"]),
        ("Horizontal", None, [_series("position error (m)", "position_error"), _series("thrust (N)", "command/thrust_n"),
                              _series("thrust (normalized)", "command/thrust_norm"),
                              _series("attitude (rad)", "command/attitude_rad")]),
    ]),
])
PANELS = {"/blueprint_panel": "Collapsed", "/selection_panel": "Collapsed", "/time_panel": "Collapsed"}


def _layout(blueprint: dict[str, dict[str, dict[str, Any]]]) -> tuple[Any, ...]:
    """The container tree of a blueprint as the viewer reports it (``rerun.Viewer.get_blueprint``).

    Equal shares count as no shares: the viewer fills in ``[1.0, 1.0, ...]`` where the blueprint gave none.
    """
    def node(path: str) -> tuple[Any, ...]:
        if path.startswith("/view/"):
            view = blueprint[path]["ViewBlueprint"]
            return (view["class_identifier"], view["display_name"], view["space_origin"])
        box = blueprint[path]["ContainerBlueprint"]
        shares = box.get("col_shares") or box.get("row_shares")
        if shares is not None and len(set(shares)) == 1:
            shares = None
        return (box["container_kind"], shares, [node(child) for child in box["contents"]])

    return node(f"/container/{blueprint['/viewport']['ViewportBlueprint']['root_container']}")


def _file_blueprint(path: Path) -> dict[str, dict[str, dict[str, Any]]]:
    """The blueprint store of an ``.rrd`` file, in the shape ``rerun.Viewer.get_blueprint`` gives."""
    reader = RrdReader(path)
    (store,) = reader.blueprints()
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for chunk in reader.stream(store=store):
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if ":" not in name:
                continue
            archetype, field = name.split(":", 1)
            value = batch.column(name).to_pylist()[-1]  # the component batch of the last row
            if field not in ("col_shares", "row_shares", "contents", "ranges"):
                (value,) = value
            if field == "container_kind":
                value = rrb.components.ContainerKind(value).name
            elif field == "state":
                value = rrb.components.PanelState(value).name
            elif field == "contents":
                value = [f"/{child}" for child in value]
            elif field == "root_container":
                value = str(uuid.UUID(bytes=bytes(value)))
            out.setdefault(str(chunk.entity_path), {}).setdefault(archetype, {})[field] = value
    return out


def _panels(blueprint: dict[str, dict[str, dict[str, Any]]]) -> dict[str, str]:
    return {path: next(iter(blueprint[path].values()))["state"] for path in PANELS}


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
def test_that_a_lockstep_flight_records_every_row_on_the_flight_layout_and_its_replay_matches(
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

    for path in (live, replay):
        blueprint = _file_blueprint(path)
        assert _layout(blueprint) == FLIGHT_LAYOUT, path.name
        assert _panels(blueprint) == PANELS, path.name
        assert blueprint["/time_panel"]["TimePanelBlueprint"]["timeline"] == TIMELINE, path.name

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



@pytest.mark.slow
def test_that_a_run_without_its_summary_replays_up_to_its_last_whole_row(
        tmp_path: Path, write_mission: Callable[[dict[str, Any], str], Path]) -> None:
    # Fixture: a flown run made to look like one whose process was killed mid-write:
    # no summary.json, and the last samples line cut short.
    mission = write_mission(SHORT_WINDOW_MISSION, "rerun_window")
    run_dir, replay = tmp_path / "run", tmp_path / "replay.rrd"
    assert main(["fly", str(mission), "--speed", "max", "--run-dir", str(run_dir)]) == 0
    (run_dir / "summary.json").unlink()
    text = (run_dir / "samples.csv").read_text(encoding="utf-8")
    whole = text.count("\n") - 1  # rows, without the header
    (run_dir / "samples.csv").write_text(text[: text.rindex("\n", 0, len(text) - 1) + 20], encoding="utf-8")
    # Test
    status = main(["report", str(run_dir), "--rerun-save", str(replay)])
    # Assert: the replay holds every whole row and the events of the run log.
    assert status == 0
    replayed = _entities(replay)
    for entity in TEMPORAL:
        assert replayed[entity]["rows"] == whole - 1, entity
    assert replayed["/events"]["rows"] >= 10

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


@pytest.mark.slow
def test_that_a_live_viewer_opens_on_the_layout_and_follows_the_newest_tick(
        tmp_path: Path, write_mission: Callable[[dict[str, Any], str], Path]) -> None:
    # Fixture: a headless viewer from the installed wheel, on a free loopback port
    mission = write_mission(SHORT_WINDOW_MISSION, "rerun_window")
    run_dir = tmp_path / "run"
    try:
        viewer = ViewerProcess.start(extra_args=["--headless", "--hide-welcome-screen"])
    except ConfigError as exc:
        if os.environ.get("CI", "") == "true":
            pytest.fail(f"the viewer test cannot run in CI: {exc}", pytrace=False)
        pytest.skip(f"no viewer here: {exc}")
    try:
        # Test
        status = main(["fly", str(mission), "--speed", "max", "--run-dir", str(run_dir),
                       "--rerun-connect", viewer.url])
        # Assert
        assert status == 0
        last_tick_ns = round(float(np.loadtxt(run_dir / "samples.csv", delimiter=",", skiprows=1)[-1, 0]) * 1e9)
        control = rr.Viewer.connect(viewer.url)
        deadline = time.monotonic() + 10.0
        while True:  # the viewer ingests on its own thread: ask until it has caught up
            state = control.get_state()
            flights = [r for r in state.recordings if r.store_id.startswith("Recording:flight-stack:")]
            if flights and flights[0].current_time is not None and flights[0].current_time >= last_tick_ns - 10_000_000:
                break
            assert time.monotonic() < deadline, f"the viewer did not follow to the last tick: {flights}"
        (flight,) = flights
        assert flight.current_timeline == TIMELINE
        blueprint = control.get_blueprint(store_id=flight.store_id).blueprint
        assert _layout(blueprint) == FLIGHT_LAYOUT
        assert _panels(blueprint) == PANELS
    finally:
        viewer.terminate()
