"""Bad input, generated: every broken mission, vehicle profile, world file and command-line value
is refused with one clear error (file or option, field, fix) and exit status 2 before anything arms.

Hypothesis starts from the bundled files (``missions/*.yaml``, ``missions/worlds/*``,
``flight/vehicles/*.yaml``) and breaks one thing at a time: a deleted key, an unknown key at
any nesting level, a value of the wrong type, a non-finite, negative, zero, tiny or huge number,
a waypoint out of the flight volume or inside an obstacle, a sealed-in goal, a trajectory beyond
the vehicle's thrust or tilt, broken YAML or JSON syntax, a missing file.  The fields and options
are walked from the files and from the argparse parsers as they are when the test runs, so a new
field or option is covered without touching this file.

A mutation that can be legitimate (deleting an optional key, a negative yaw) may be accepted;
one that cannot (an unknown key, a wrong type, NaN) must be refused.  Whatever happens, the only
exceptions allowed are ConfigError, PlanningError and InfeasibleTrajectory, and their messages must
name the file, the field (its dotted path) and the fix.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import dataclasses
import io
import json
import math
import os
import re
import signal
import subprocess
import sys
import textwrap
import uuid
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flight import cli as flight_cli
from flight import faults as flight_faults
from flight.errors import ConfigError, InfeasibleTrajectory, PlanningError
from flight.files import load_vehicle, load_world
from flight.flightplan import make_flight_plan
from flight.mission import EmulatorSpec, load_mission
from flight.planning.world import World
from sim_vehicle import cli as sim_cli
from sim_vehicle import mocap_bridge

ROOT = Path(__file__).resolve().parents[2]
MISSIONS = sorted((ROOT / "missions").glob("*.yaml"))
WORLDS = sorted((ROOT / "missions" / "worlds").glob("*.yaml"))
VEHICLES = sorted((ROOT / "flight" / "vehicles").glob("*.yaml"))
HOVER = ROOT / "missions" / "hover.yaml"
FULL = Path("full.yaml")  # stands for full_mission_doc()

UNKNOWN_KEY = "unexpected_key"
WRONG_VALUES: tuple[Any, ...] = ("abc", [1, 2], {"a": 1}, None, True)
NON_FINITE: tuple[float, ...] = (math.nan, math.inf, -math.inf)
ODD_NUMBERS: tuple[float, ...] = (-1.0, 0.0, 1e-9, 1e12)
# A fix is said as "Fix: ..." (ConfigError) or, in planning and feasibility messages, as an
# instruction after the problem.
FIX_PHRASES = ("Fix:", "; move", "; slow it down", "; try", "move the")
SETTINGS = settings(max_examples=250, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow])

Key = str | int


# --- the document tree: paths, reading and writing --------------------------------------------

def _paths(node: Any, prefix: tuple[Key, ...] = ()) -> Iterator[tuple[tuple[Key, ...], Any]]:
    """Every node of a parsed YAML/JSON document with its path, the root first."""
    yield prefix, node
    if isinstance(node, dict):
        for key, value in node.items():
            yield from _paths(value, (*prefix, key))
    elif isinstance(node, list):
        for i, value in enumerate(node):
            yield from _paths(value, (*prefix, i))


def _dotted(path: Sequence[Key]) -> str:
    """``("route", "waypoints", 1, 2)`` -> ``route.waypoints[1][2]``, the form errors use."""
    out = ""
    for key in path:
        out += f"[{key}]" if isinstance(key, int) else (f".{key}" if out else str(key))
    return out


def _replaced(doc: Any, path: Sequence[Key], value: Any) -> Any:
    new = copy.deepcopy(doc)
    if not path:
        return value
    parent = new
    for key in path[:-1]:
        parent = parent[key]
    parent[path[-1]] = value
    return new


def _deleted(doc: Any, path: Sequence[Key]) -> Any:
    new = copy.deepcopy(doc)
    parent = new
    for key in path[:-1]:
        parent = parent[key]
    del parent[path[-1]]
    return new


def _kind(value: Any) -> str:
    if isinstance(value, bool):
        return "bool"
    if isinstance(value, (int, float)):
        return "number"
    return {str: "text", list: "list", dict: "mapping", type(None): "null"}[type(value)]


@dataclass(frozen=True)
class Mutation:
    """One broken field: what was done where, and whether it must be refused."""

    kind: str
    path: tuple[Key, ...]
    doc: Any
    must_reject: bool

    @property
    def field(self) -> str:
        return _dotted(self.path)

    def __str__(self) -> str:
        return f"{self.kind} at {self.field or '<root>'}"


@st.composite
def mutations(draw: st.DrawFn, doc: Any, *, lenient_root: bool = False) -> Mutation:
    """One mutation of ``doc``.  ``lenient_root``: unknown top-level keys are ignored by design
    (the RotorPy JSON form carries other tools' keys)."""
    nodes = list(_paths(doc))
    mappings = [p for p, v in nodes if isinstance(v, dict)]
    keyed = [p for p, _ in nodes if p and isinstance(p[-1], str)]
    numbers = [p for p, v in nodes if _kind(v) == "number"]
    kind = draw(st.sampled_from(["unknown_key", "delete", "wrong_type", "non_finite", "odd_number"]))
    if kind == "unknown_key":
        path = draw(st.sampled_from(mappings))
        target = dict(copy.deepcopy(_get(doc, path)))
        target[UNKNOWN_KEY] = 1
        return Mutation(kind, (*path, UNKNOWN_KEY), _replaced(doc, path, target), not (lenient_root and not path))
    if kind == "delete":
        path = draw(st.sampled_from(keyed))
        return Mutation(kind, path, _deleted(doc, path), False)
    if kind == "wrong_type":
        path = draw(st.sampled_from([p for p, _ in nodes if p]))
        value = draw(st.sampled_from(WRONG_VALUES))
        same = _kind(value) == _kind(_get(doc, path)) or value is None
        return Mutation(f"wrong_type {value!r}", path, _replaced(doc, path, value), not same)
    path = draw(st.sampled_from(numbers))
    if kind == "non_finite":
        value = draw(st.sampled_from(NON_FINITE))
        return Mutation(f"{value!r}", path, _replaced(doc, path, value), True)
    value = draw(st.sampled_from(ODD_NUMBERS))
    return Mutation(f"{value!r}", path, _replaced(doc, path, value), False)


def _get(doc: Any, path: Sequence[Key]) -> Any:
    for key in path:
        doc = doc[key]
    return doc


def _documented_faults() -> dict[str, Any]:
    """The ``emulator: faults:`` example of :mod:`flight.faults`' docstring: every fault key it knows."""
    block = (flight_faults.__doc__ or "").split("::", 1)[1]
    faults: dict[str, Any] = yaml.safe_load(textwrap.dedent(block))["emulator"]["faults"]
    return faults


def _plain(value: Any) -> Any:
    """A dataclass default as YAML would hold it: mappings and lists, ``None`` left out."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)
                if getattr(value, f.name) is not None and _plain(getattr(value, f.name)) not in ({}, [])}
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    return value


def full_mission_doc() -> dict[str, Any]:
    """A mission with every section written out: the geometric controller with integral action,
    every emulator and mocap field at its default (as the dataclasses hold them now), and
    the documented fault section, so that fields no bundled mission uses are mutated too."""
    doc = _mission_doc(HOVER)
    doc["name"] = "full"
    doc["controller"] = {"kind": "geometric", "gains": {"kp": [11, 11, 11], "kd": [6, 6, 6]},
                         "integral": {"ki": [0, 0, 4], "limit_m_s2": 2.0}, "bias_compensation": True}
    doc["filter"] = {"method": "chord", "tolerance_m": 0.02}
    doc["trajectory"] = {**doc["trajectory"], "yaw_rad": 0.1, "time_scaling": "auto"}
    emulator = _plain(EmulatorSpec())
    emulator["mocap"]["scheduled_dropouts"] = [[28.0, 0.4]]
    emulator.update({"true_mass_kg": 0.21, "start_m": [0.0, 0.0, 0.0], "faults": _documented_faults()})
    doc.update({"takeoff_speed_m_s": 0.5, "land_speed_m_s": 0.3, "pose_timeout_s": 0.5, "emulator": emulator})
    return doc


def _mission_doc(path: Path) -> dict[str, Any]:
    """A bundled mission with its world path made absolute, so a copy elsewhere still finds it."""
    doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    route = doc.get("route", {})
    if "world" in route:
        route["world"] = str((path.parent / route["world"]).resolve())
    return dict(doc)


# --- what a good refusal looks like ------------------------------------------------------------

def _related(reported: str, mutated: str) -> bool:
    """The error names the mutated field, a part of it, or the section that holds it."""
    if not reported or not mutated:
        return True
    if reported == mutated:
        return True
    longer, shorter = (reported, mutated) if len(reported) > len(mutated) else (mutated, reported)
    return longer.startswith(shorter) and longer[len(shorter)] in ".["


def _assert_clear(exc: Exception, source: Path | tuple[Path, ...], mutation: Mutation | None) -> None:
    """One line naming the file (one of ``source``), a fix and, for a refusal that must happen,
    the mutated field."""
    text = str(exc)
    sources = source if isinstance(source, tuple) else (source,)
    assert "\n" not in text, f"a multi-line error: {text!r}"
    assert any(str(s) in text for s in sources), f"the error names none of {sources}: {text}"
    assert any(p in text for p in FIX_PHRASES), f"the error says no fix: {text}"
    if isinstance(exc, ConfigError) and mutation is not None and mutation.must_reject:
        assert _related(exc.field, mutation.field), f"{mutation}: the error names field {exc.field!r}: {text}"


def _refused_cleanly(check: Callable[[], object], source: Path | tuple[Path, ...], mutation: Mutation | None,
                     must_reject: bool) -> Exception | None:
    """Run ``check``; a refusal must be one of ours and clear, an acceptance must be allowed."""
    try:
        check()
    except (ConfigError, PlanningError, InfeasibleTrajectory) as exc:
        _assert_clear(exc, source, mutation)
        return exc
    assert not must_reject, f"{mutation or 'the input'} in {source} was accepted"
    return None


def _plan_file(path: Path) -> None:
    make_flight_plan(load_mission(path))


# --- mission, vehicle and world files ----------------------------------------------------------

def test_that_the_full_mission_is_valid_as_written(tmp_path: Path) -> None:
    # Fixture: every section written out (the starting point of its mutations).
    path = tmp_path / "full.yaml"
    path.write_text(yaml.safe_dump(full_mission_doc()), encoding="utf-8")
    # Test
    mission = load_mission(path)
    make_flight_plan(mission)
    # Assert: the sections were read, not skipped.
    assert mission.controller.kind == "geometric" and mission.emulator.true_mass_kg == 0.21
    assert mission.emulator.faults.link.loss == _documented_faults()["link"]["loss"]
    assert mission.emulator.faults.vehicle.weak_motor is not None


@SETTINGS
@given(data=st.data())
def test_that_every_broken_mission_field_is_refused_naming_file_field_and_fix(
        data: st.DataObject, tmp_path_factory: pytest.TempPathFactory) -> None:
    # Fixture: one bundled mission, one field broken.
    # Half the draws mutate the full mission: it has the fields the bundled ones leave out.
    source = data.draw(st.sampled_from(MISSIONS) | st.just(FULL), label="mission")
    mutation = data.draw(mutations(full_mission_doc() if source == FULL else _mission_doc(source)), label="mutation")
    path = tmp_path_factory.mktemp("mission") / source.name
    path.write_text(yaml.safe_dump(mutation.doc), encoding="utf-8")
    # Test / Assert
    _refused_cleanly(lambda: _plan_file(path), path, mutation, mutation.must_reject)


@SETTINGS
@given(data=st.data())
def test_that_every_broken_vehicle_field_is_refused_naming_file_field_and_fix(
        data: st.DataObject, tmp_path_factory: pytest.TempPathFactory) -> None:
    # Fixture: one bundled profile, one field broken, loaded alone and flown by a mission.
    source = data.draw(st.sampled_from(VEHICLES), label="vehicle")
    mutation = data.draw(mutations(yaml.safe_load(source.read_text(encoding="utf-8"))), label="mutation")
    folder = tmp_path_factory.mktemp("vehicle")
    path = folder / source.name
    path.write_text(yaml.safe_dump(mutation.doc), encoding="utf-8")
    mission = folder / "mission.yaml"
    mission.write_text(yaml.safe_dump({"vehicle": str(path), "controller": "vehicle",
                                       "route": {"waypoints": [[0, 0, 1], [0.5, 0, 1]]}}), encoding="utf-8")
    # Test / Assert: the profile alone (its controller is read where a mission resolves it),
    # then in a mission: the error names the profile's file and its field either way.
    _refused_cleanly(lambda: load_vehicle(path), path, mutation,
                     mutation.must_reject and mutation.path[:1] != ("controller",))
    # A legitimate change (a smaller flight volume) may make the mission's own points wrong.
    sources = (path,) if mutation.must_reject else (path, mission)
    exc = _refused_cleanly(lambda: _plan_file(mission), sources, None, mutation.must_reject)
    if exc is not None and mutation.must_reject:
        assert any(_related(f, mutation.field) for f in _fields_in(str(exc))), f"{mutation}: {exc}"


def _fields_in(text: str) -> list[str]:
    """The ``FIELD`` parts of a ``SOURCE: FIELD: ...`` message, however deeply nested."""
    return [part.strip() for part in text.split(": ")]


@SETTINGS
@given(data=st.data())
def test_that_every_broken_world_field_is_refused_in_both_forms(
        data: st.DataObject, tmp_path_factory: pytest.TempPathFactory) -> None:
    # Fixture: one bundled world in our YAML form or the RotorPy JSON form, one field broken.
    source = data.draw(st.sampled_from(WORLDS), label="world")
    as_json = data.draw(st.booleans(), label="json")
    doc = load_world(source).to_rotorpy_dict() if as_json else yaml.safe_load(source.read_text(encoding="utf-8"))
    mutation = data.draw(mutations(doc, lenient_root=as_json), label="mutation")
    path = tmp_path_factory.mktemp("world") / (source.stem + (".json" if as_json else ".yaml"))
    path.write_text(json.dumps(mutation.doc) if as_json else yaml.safe_dump(mutation.doc), encoding="utf-8")
    # Test / Assert
    _refused_cleanly(lambda: load_world(path), path, mutation, mutation.must_reject)


def _break_syntax(text: str, how: str, as_json: bool) -> str:
    if how == "truncate":
        return text[: max(1, len(text) // 2)] + ("{" if as_json else "\n  - [unclosed\n")
    if how == "tab":
        return text + ("\n\t,,," if as_json else "\nroute:\n\t- bad\n")
    return ("{'a': 1,}" if as_json else "key: [1, 2\nother: value\n") + text


@SETTINGS
@given(data=st.data())
def test_that_broken_syntax_and_missing_files_are_refused_naming_the_file(
        data: st.DataObject, tmp_path_factory: pytest.TempPathFactory) -> None:
    # Fixture: a bundled file of each kind with its syntax broken, or a path with nothing there.
    kind = data.draw(st.sampled_from(["mission", "vehicle", "world_yaml", "world_json"]), label="kind")
    how = data.draw(st.sampled_from(["truncate", "tab", "prefix", "missing"]), label="how")
    folder = tmp_path_factory.mktemp("syntax")
    if kind == "world_json":
        original = json.dumps(load_world(data.draw(st.sampled_from(WORLDS))).to_rotorpy_dict(), indent=1)
    else:
        original = data.draw(st.sampled_from({"mission": MISSIONS, "vehicle": VEHICLES, "world_yaml": WORLDS}[kind])).read_text()
    path = folder / ("broken.json" if kind == "world_json" else "broken.yaml")
    if how != "missing":
        path.write_text(_break_syntax(original, how, kind == "world_json"), encoding="utf-8")
    loader: Callable[[], object] = {"mission": lambda: _plan_file(path), "vehicle": lambda: load_vehicle(path)}.get(
        kind, lambda: load_world(path))
    # Test / Assert: refused (half a file can still parse, but never into a valid one).
    exc = _refused_cleanly(loader, path, None, True)
    assert exc is not None


# --- meaning, not form: the geometry and the physics -------------------------------------------

WAYPOINT_MISSIONS = [p for p in MISSIONS if "waypoints" in _mission_doc(p)["route"]]
PLANNED_MISSIONS = [p for p in MISSIONS if "world" in _mission_doc(p)["route"]]


@SETTINGS
@given(data=st.data())
def test_that_waypoints_out_of_the_flight_volume_are_refused_by_index(
        data: st.DataObject, tmp_path_factory: pytest.TempPathFactory) -> None:
    # Fixture: push one coordinate of one waypoint past the vehicle's flight volume (nano: ±3, 0..3 m).
    source = data.draw(st.sampled_from(WAYPOINT_MISSIONS))
    doc = _mission_doc(source)
    i = data.draw(st.integers(0, len(doc["route"]["waypoints"]) - 1))
    axis = data.draw(st.integers(0, 2))
    value = data.draw(st.sampled_from([-3.5, 3.5, 50.0] if axis < 2 else [-0.5, 3.5, 50.0]))
    doc = _replaced(doc, ("route", "waypoints", i, axis), value)
    path = tmp_path_factory.mktemp("volume") / source.name
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    # Test
    with pytest.raises(ConfigError) as info:
        _plan_file(path)
    # Assert
    assert info.value.field == f"route.waypoints[{i}]" and "flight volume" in str(info.value)
    _assert_clear(info.value, path, None)


def _block_centre(world: World, index: int) -> list[float]:
    e = world.blocks[index].extents_m
    lo, hi = world.bounds_m[0::2], world.bounds_m[1::2]
    return [min(max((e[2 * k] + e[2 * k + 1]) / 2, lo[k] + 0.3), hi[k] - 0.3) for k in range(3)]


@SETTINGS
@given(data=st.data())
def test_that_a_start_goal_or_waypoint_inside_an_obstacle_is_refused_naming_it(
        data: st.DataObject, tmp_path_factory: pytest.TempPathFactory) -> None:
    # Fixture: a planned mission with its start or goal moved into a block, or flown as
    # explicit waypoints with one of them inside a block.
    source = data.draw(st.sampled_from(PLANNED_MISSIONS))
    doc = _mission_doc(source)
    world = load_world(doc["route"]["world"])
    block = data.draw(st.integers(0, len(world.blocks) - 1))
    which = data.draw(st.sampled_from(["start", "goal", "waypoints"]))
    inside = _block_centre(world, block)
    if which == "waypoints":
        route = doc["route"]
        doc["route"] = {"world": route["world"], "waypoints": [route["start"], inside, route["goal"]]}
        field = "route.waypoints[1]"
    else:
        doc["route"][which] = inside
        field = f"route.{which}"
    path = tmp_path_factory.mktemp("obstacle") / source.name
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    # Test
    with pytest.raises(PlanningError) as info:
        _plan_file(path)
    # Assert
    assert f"{path}: {field}: " in str(info.value), str(info.value)
    _assert_clear(info.value, path, None)


@SETTINGS
@given(data=st.data())
def test_that_a_sealed_in_goal_is_refused_as_unreachable(
        data: st.DataObject, tmp_path_factory: pytest.TempPathFactory) -> None:
    # Fixture: six thin walls round the goal of a planned mission, added to its world file.
    source = data.draw(st.sampled_from(PLANNED_MISSIONS))
    doc = _mission_doc(source)
    world = yaml.safe_load(Path(doc["route"]["world"]).read_text(encoding="utf-8"))
    half = data.draw(st.sampled_from([0.5, 0.6]))
    gx, gy, gz = doc["route"]["goal"]
    t = 0.05
    box = [gx - half, gx + half, gy - half, gy + half, max(gz - half, 0.0), gz + half]
    for axis in range(3):
        for side in range(2):
            wall = list(box)
            edge = box[2 * axis + side]
            wall[2 * axis], wall[2 * axis + 1] = edge - t, edge + t
            world.setdefault("blocks", []).append({"extents_m": wall})
    folder = tmp_path_factory.mktemp("sealed")
    (folder / "world.yaml").write_text(yaml.safe_dump(world), encoding="utf-8")
    doc["route"]["world"] = str(folder / "world.yaml")
    path = folder / source.name
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    # Test
    with pytest.raises(PlanningError) as info:
        _plan_file(path)
    # Assert
    assert f"{path}: route.goal: " in str(info.value), str(info.value)
    _assert_clear(info.value, path, None)


@SETTINGS
@given(data=st.data())
def test_that_a_trajectory_beyond_thrust_or_tilt_is_refused_before_arming(
        data: st.DataObject, tmp_path_factory: pytest.TempPathFactory) -> None:
    # Fixture: a waypoint mission squeezed into too little time, or flown on a profile that may
    # hardly tilt or has little thrust to spare, with time scaling off.
    source = data.draw(st.sampled_from([p for p in WAYPOINT_MISSIONS if len(_mission_doc(p)["route"]["waypoints"]) < 20]))
    doc = _mission_doc(source)
    folder = tmp_path_factory.mktemp("infeasible")
    moving = any(abs(a - b) > 0.1 for p, q in zip(doc["route"]["waypoints"], doc["route"]["waypoints"][1:])
                 for a, b in zip(p[:2], q[:2]))
    how = data.draw(st.sampled_from(["fast", "tilt", "thrust"] if moving else ["fast", "thrust"]))
    trajectory = {k: v for k, v in doc.get("trajectory", {}).items() if k in ("kind", "yaw_rad")}
    if how == "fast":
        trajectory["segment_time_s"] = data.draw(st.sampled_from([0.05, 0.1, 0.2]))
    else:
        vehicle = yaml.safe_load((ROOT / "flight" / "vehicles" / "nano.yaml").read_text(encoding="utf-8"))
        if how == "tilt":
            vehicle["limits"]["max_tilt_deg"] = 0.5
            trajectory["segment_time_s"] = 1.5
        else:
            vehicle["limits"]["thrust_margin"] = 0.405  # 1.98 N of 4.9: barely above the 1.96 N of weight
            trajectory["segment_time_s"] = 0.8
        (folder / "weak.yaml").write_text(yaml.safe_dump(vehicle), encoding="utf-8")
        doc["vehicle"] = str(folder / "weak.yaml")
    doc["trajectory"] = {**trajectory, "time_scaling": "off"}
    doc.get("emulator", {}).pop("start_m", None)
    path = folder / source.name
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    # Test
    with pytest.raises(InfeasibleTrajectory) as info:
        _plan_file(path)
    # Assert
    assert f"{path}: trajectory" in str(info.value) and "time_scaling: auto" in str(info.value)
    _assert_clear(info.value, path, None)


# Well-formed numbers that would still hang, exhaust memory or fly blind: refused, by field.
EXTREMES = [
    (("route", "resolution_m"), 1e-4, "route.resolution_m"),       # a grid of 1e13 cells
    (("trajectory", "speed_m_s"), 1e-9, "trajectory.speed_m_s"),   # a trajectory of 1e10 s
    (("trajectory", "segment_time_s"), 1e7, "trajectory.segment_time_s"),
    (("pose_timeout_s",), 1e6, "pose_timeout_s"),                  # coasting blind for days
    (("emulator", "physics_rate_hz"), 1e12, "emulator.physics_rate_hz"),  # hours per tick
]


@SETTINGS
@given(data=st.data())
def test_that_well_formed_but_extreme_numbers_are_refused_by_field(
        data: st.DataObject, tmp_path_factory: pytest.TempPathFactory) -> None:
    # Fixture: a planned or explicit mission with one extreme value.
    key, value, field = data.draw(st.sampled_from(EXTREMES))
    pool = PLANNED_MISSIONS if key == ("route", "resolution_m") else [p for p in MISSIONS if p not in PLANNED_MISSIONS]
    doc = _mission_doc(data.draw(st.sampled_from(pool)))
    if key[0] == "trajectory":
        doc["trajectory"] = {k: v for k, v in doc["trajectory"].items() if k not in ("speed_m_s", "segment_time_s", "segment_times_s")}
    if len(key) > 1:
        doc.setdefault(key[0], {})
    doc = _replaced(doc, key, value)
    path = tmp_path_factory.mktemp("extreme") / "mission.yaml"
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    # Test
    with pytest.raises(ConfigError) as info:
        _plan_file(path)
    # Assert
    assert info.value.field == field, str(info.value)
    _assert_clear(info.value, path, None)


# --- end to end: `flight fly BAD.yaml` --------------------------------------------------------

def _processes_with(marker: str) -> list[int]:
    """Processes (other than this one) whose environment carries ``marker``."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            if marker.encode() in (entry / "environ").read_bytes():
                found.append(int(entry.name))
        except OSError:
            continue
    return found


@settings(max_examples=5, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_that_flight_fly_on_a_bad_mission_exits_2_with_one_line_and_nothing_flown(
        data: st.DataObject, tmp_path_factory: pytest.TempPathFactory) -> None:
    # Fixture: a mission broken so that it must be refused; a marker in the environment finds
    # every process the command starts (the emulator would inherit it).
    source = data.draw(st.sampled_from([p for p in MISSIONS if "helix" not in p.name]))
    mutation = data.draw(mutations(_mission_doc(source)).filter(lambda m: m.must_reject))
    folder = tmp_path_factory.mktemp("fly")
    path = folder / source.name
    path.write_text(yaml.safe_dump(mutation.doc), encoding="utf-8")
    run_dir = folder / "run"
    marker = f"FLIGHT_BAD_INPUT_TEST={uuid.uuid4().hex}"
    env = {**os.environ, marker.split("=")[0]: marker.split("=")[1]}
    # Test
    result = subprocess.run([sys.executable, "-m", "flight", "fly", str(path), "--speed", "max", "--run-dir", str(run_dir)],
                            check=False, capture_output=True, text=True, timeout=120, cwd=ROOT, env=env)
    # Assert
    assert result.returncode == 2, (str(mutation), result.stderr)
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("flight: error: ") and str(path) in lines[0], result.stderr
    assert "Fix:" in lines[0] and mutation.field.split("[")[0].split(".")[0] in lines[0], lines[0]
    assert not (run_dir / "samples.csv").exists()
    assert _processes_with(marker) == []


# --- command-line options ----------------------------------------------------------------------

# Options whose value may be negative (a yaw, a coordinate).
NEGATIVE_OK = {("sim-vehicle", "--start-yaw")}
# Options that take any text (a reason shown to the user).
FREE_TEXT = {("sim-vehicle", "--deny-arming"), ("sim-vehicle", "--deny-mode")}
# Output paths: bad when they cannot be created, not when they do not exist yet.
OUTPUT_PATHS = {"run_dir", "rerun_save"}
POINT_VALUES = ("abc", "1,2", "nan,0,1", "0,inf,1")
WINDOW_VALUES = ("abc", "1", "nan:1", "1:nan", "-1:1", "1:0", "inf:1")


def _parsers() -> dict[str, argparse.ArgumentParser]:
    flight = flight_cli.build_parser()
    subs = next(a for a in flight._actions if isinstance(a, argparse._SubParsersAction))
    return {"flight fly": subs.choices["fly"], "flight plan": subs.choices["plan"],
            "flight report": subs.choices["report"], "sim-vehicle": sim_cli.build_parser(),
            "sim-mocap-bridge": mocap_bridge.build_parser()}


def _bad_values(prog: str, action: argparse.Action, scratch: Path) -> list[str]:
    """The values of ``action`` that must be refused."""
    name = action.option_strings[0] if action.option_strings else action.dest
    metavar = str(action.metavar or "")
    if action.choices is not None:
        return ["wrong_word"]
    if action.type is float or metavar.startswith("FACTOR"):
        values = ["abc", "nan", "inf", "-inf", "1e999"]
        return values if (prog, name) in NEGATIVE_OK else [*values, "-1"]
    if action.type is int:
        return ["abc", "1.5", "-1"]
    if metavar in ("X,Y,Z",):
        return list(POINT_VALUES)
    if metavar == "START:DURATION":
        return list(WINDOW_VALUES)
    if callable(action.type) and action.type is not Path:
        return ["abc", *_shaped_non_finite(metavar)]
    if action.dest in OUTPUT_PATHS:
        blocker = scratch / "a_file"
        blocker.write_text("not a folder\n")
        return [str(blocker / "below")]
    if action.type is Path or "FILE" in metavar or action.dest in ("run_dirs",):
        return [str(scratch / "missing" / "nothing.yaml")]
    if (prog, name) in FREE_TEXT:
        return []
    return ["abc"]


def _shaped_non_finite(metavar: str) -> list[str]:
    """Values of a structured option's shape (``T:DX,DY,DZ``) with one part NaN or infinite."""
    parts = re.split(r"([:,])", metavar)
    slots = [i for i, part in enumerate(parts) if part not in (":", ",")]
    if len(slots) < 2:
        return ["nan", "inf"]
    values = []
    for slot in slots:
        for bad in ("nan", "inf"):
            values.append("".join(bad if i == slot else ("1" if i in slots else p) for i, p in enumerate(parts)))
    return values


def _option_cases() -> list[tuple[str, str]]:
    cases = []
    for prog, parser in _parsers().items():
        for action in parser._actions:
            if action.nargs == 0 or action.dest == "help":
                continue
            cases.append((prog, action.option_strings[0] if action.option_strings else action.dest))
    return cases


class _Hung(Exception):
    pass


@contextlib.contextmanager
def _time_limit(seconds: float) -> Iterator[None]:
    def alarm(signum: int, frame: FrameType | None) -> None:
        raise _Hung(f"still running after {seconds} s: a bad value was accepted")

    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGALRM)}
    signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        for s, handler in handlers.items():
            signal.signal(s, handler)


def _run_cli(main: Callable[[Sequence[str]], int], argv: list[str]) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()), _time_limit(30.0):
        try:
            status = main(argv)
        except SystemExit as exc:
            status = int(exc.code) if isinstance(exc.code, int) else 2
    return status, err.getvalue()


@pytest.fixture(scope="module")
def report_run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A run directory as ``flight fly`` writes it, for the report's options."""
    run_dir = tmp_path_factory.mktemp("report") / "run"
    status, err = _run_cli(flight_cli.main, ["fly", str(ROOT / "missions" / "go2waypoint.yaml"), "--speed", "max",
                                             "--run-dir", str(run_dir)])
    assert status == 0, err
    return run_dir


def _argv(prog: str, option: str, value: str, scratch: Path, report_dir: Callable[[], Path]) -> list[str]:
    """A valid command line for ``prog`` with ``option`` set to ``value``."""
    if prog == "flight fly":
        base = {"mission": str(HOVER), "--speed": "max", "--run-dir": str(scratch / "run")}
        if option == "--connect":
            base["--lockstep"] = ""
        head = ["fly"]
    elif prog == "flight plan":
        if option in ("--world", "--start", "--goal", "--resolution", "--margin", "--kind"):
            base = {"--world": str(ROOT / "missions" / "worlds" / "window.yaml"), "--start": "-2,-1.5,1",
                    "--goal": "2,1.5,1.6"}
        else:
            base = {"mission": str(ROOT / "missions" / "go2waypoint.yaml")}
        if option == "--samples":
            base["--json"] = ""
        head = ["plan"]
    elif prog == "flight report":
        base = {"run_dirs": str(report_dir())}
        head = ["report"]
    elif prog == "sim-vehicle":
        base = {"--listen": "127.0.0.1:0", "--duration": "0.05"}
        head = []
    else:
        base = {"--autopilot": "px4", "--from": "udpin:127.0.0.1:0", "--timeout": "0.5", "--duration": "0.1"}
        head = []
    base[option] = value
    argv = list(head)
    for key, val in base.items():
        if not key.startswith("-"):
            argv.append(val)
        elif val == "":
            argv.append(key)
        else:
            argv.append(f"{key}={val}")
    return argv


_MAINS: dict[str, Callable[[Sequence[str]], int]] = {
    "flight fly": flight_cli.main, "flight plan": flight_cli.main, "flight report": flight_cli.main,
    "sim-vehicle": sim_cli.main, "sim-mocap-bridge": mocap_bridge.main,
}


@pytest.mark.parametrize(("prog", "option"), _option_cases())
def test_that_every_bad_option_value_exits_2_naming_the_option(
        prog: str, option: str, tmp_path: Path, request: pytest.FixtureRequest) -> None:
    # Fixture: the option's action, as the parser declares it now.
    action = next(a for a in _parsers()[prog]._actions
                  if (a.option_strings[:1] or [a.dest])[0] == option)
    values = _bad_values(prog, action, tmp_path)
    # Test / Assert: each bad value exits 2 before anything starts, naming the option.
    for value in values:
        argv = _argv(prog, option, value, tmp_path, lambda: request.getfixturevalue("report_run_dir"))
        status, err = _run_cli(_MAINS[prog], argv)
        named = option if option.startswith("-") else value
        assert status == 2, f"{prog} {option}={value!r}: exit {status}: {err}"
        assert named in err, f"{prog} {option}={value!r}: the error does not name {named}: {err}"
        assert "Traceback" not in err
        assert not (tmp_path / "run" / "samples.csv").exists()
