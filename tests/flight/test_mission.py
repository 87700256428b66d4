"""Mission files: every bundled one loads; every bad one names its file and field."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest
import yaml

from flight.control.controllers import SEED_HARDWARE_GAINS, SEED_SIMULATION_GAINS, Gains
from flight.errors import ConfigError
from flight.mission import load_mission

MISSIONS = sorted((Path(__file__).resolve().parents[2] / "missions").glob("*.yaml"))

MINIMAL: dict[str, Any] = {"route": {"waypoints": [[0.0, 0.0, 1.0], [1.0, 0.5, 1.5]]}}


def write(tmp_path: Path, data: dict[str, Any] | str, name: str = "mission.yaml") -> Path:
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else yaml.safe_dump(data), encoding="utf-8")
    return path


def merged(**sections: Any) -> dict[str, Any]:
    """MINIMAL with top-level keys replaced or added."""
    data = {k: (dict(v) if isinstance(v, dict) else v) for k, v in MINIMAL.items()}
    data.update(sections)
    return data


def expect_error(path: Path, field: str, match: str = "") -> ConfigError:
    with pytest.raises(ConfigError) as info:
        load_mission(path)
    err = info.value
    assert err.source == str(path)
    assert err.field == field
    assert str(path) in str(err) and (field in str(err))
    if match:
        assert match in str(err), str(err)
    return err


# --- good files -------------------------------------------------------------------------


def test_that_there_are_bundled_missions() -> None:
    # Fixture / Test / Assert: the glob below must not silently test nothing
    assert any(p.name == "hover.yaml" for p in MISSIONS)


@pytest.mark.parametrize("path", MISSIONS, ids=lambda p: p.name)
def test_that_every_bundled_mission_loads(path: Path) -> None:
    # Fixture: a file in missions/

    # Test
    mission = load_mission(path)

    # Assert: it validated, kept its source, and flies a bundled vehicle inside its volume
    assert mission.source == path
    assert mission.name
    route = mission.route
    points = list(route.waypoints_m or ()) + [p for p in (route.start_m, route.goal_m) if p is not None]
    assert len(points) >= 2
    assert all(mission.vehicle.contains(p) for p in points)


def test_that_the_hover_mission_reads_as_written() -> None:
    # Fixture
    path = next(p for p in MISSIONS if p.name == "hover.yaml")

    # Test
    mission = load_mission(path)

    # Assert: values of missions/hover.yaml
    assert mission.name == "hover"
    assert mission.vehicle.name == "nano"
    assert mission.controller.gains == SEED_HARDWARE_GAINS
    assert mission.route.waypoints_m == ((0.0, 0.0, 0.0), (0.0, 0.0, 1.9))
    assert mission.trajectory.kind == "quintic"
    assert mission.trajectory.segment_time_s == 5.0
    assert mission.trajectory.speed_m_s is None
    assert mission.hold_s == 30.0


def test_that_a_minimal_mission_gets_the_documented_defaults(tmp_path: Path) -> None:
    # Fixture
    path = write(tmp_path, MINIMAL, "short_hop.yaml")

    # Test
    m = load_mission(path)

    # Assert: the defaults of the module docstring
    assert m.name == "short_hop"
    assert m.vehicle_ref == "nano"
    assert m.controller.kind == "pd" and m.controller.gains == SEED_HARDWARE_GAINS
    assert (m.filter.method, m.filter.tolerance_m, m.filter.epsilon) == ("chord", 0.02, 0.01)
    assert (m.trajectory.kind, m.trajectory.speed_m_s, m.trajectory.yaw_rad) == ("quintic", 0.5, None)
    assert (m.trajectory.allocation, m.trajectory.time_scaling) == ("speed", "off")
    assert m.route.world is None
    assert (m.takeoff_speed_m_s, m.hold_s, m.land_speed_m_s, m.pose_timeout_s) == (0.5, 2.0, 0.3, 0.5)
    assert m.emulator.seed == 0 and m.emulator.mocap.rate_hz == 100.0


def test_that_explicit_gains_and_the_simulation_preset_are_read(tmp_path: Path) -> None:
    # Fixture
    custom = write(tmp_path, merged(controller={"gains": {"kp": [1, 2, 3], "kd": [0.5, 0.5, 1]}}), "a.yaml")
    preset = write(tmp_path, merged(controller={"kind": "pd", "gains": "seed_simulation"}), "b.yaml")

    # Test
    a, b = load_mission(custom), load_mission(preset)

    # Assert
    assert a.controller.gains == Gains(kp=(1.0, 2.0, 3.0), kd=(0.5, 0.5, 1.0))
    assert b.controller.gains == SEED_SIMULATION_GAINS


def test_that_a_vehicle_file_is_found_next_to_the_mission(tmp_path: Path) -> None:
    # Fixture: a heavier copy of the nano profile beside the mission
    profile = yaml.safe_load((Path(__file__).resolve().parents[2] / "flight" / "vehicles" / "nano.yaml").read_text())
    profile.update(name="heavy_nano", mass_kg=0.3)
    write(tmp_path, profile, "heavy_nano.yaml")
    path = write(tmp_path, merged(vehicle="heavy_nano.yaml"))

    # Test
    mission = load_mission(path)

    # Assert
    assert mission.vehicle.name == "heavy_nano"
    assert mission.vehicle.mass_kg == 0.3


def test_that_points_on_the_flight_volume_boundary_are_inside(tmp_path: Path) -> None:
    # Fixture: nano's volume is x, y in [-3, 3], z in [0, 3]
    path = write(tmp_path, {"route": {"waypoints": [[-3, -3, 0], [3, 3, 3]]}})

    # Test
    mission = load_mission(path)

    # Assert
    assert mission.route.waypoints_m == ((-3.0, -3.0, 0.0), (3.0, 3.0, 3.0))


def test_that_a_world_route_with_start_and_goal_loads(tmp_path: Path) -> None:
    # Fixture: the loader only needs the world file to exist (it is parsed later)
    (tmp_path / "worlds").mkdir()
    (tmp_path / "worlds" / "empty.yaml").write_text("{}\n")
    path = write(tmp_path, {"route": {"world": "worlds/empty.yaml", "start": [0, 0, 1], "goal": [2, 2, 1], "planner": "dijkstra"}})

    # Test
    route = load_mission(path).route

    # Assert
    assert route.waypoints_m is None
    assert route.world == tmp_path / "worlds" / "empty.yaml"
    assert (route.start_m, route.goal_m, route.planner) == ((0.0, 0.0, 1.0), (2.0, 2.0, 1.0), "dijkstra")


# --- bad files --------------------------------------------------------------------------


def test_that_malformed_yaml_gives_the_line_number(tmp_path: Path) -> None:
    # Fixture: a tab cannot start a YAML token; it is on line 4
    path = write(tmp_path, "name: x\nroute:\n  waypoints: [[0, 0, 1], [1, 1, 1]]\n\thold_s: 2\n")

    # Test / Assert
    expect_error(path, "", "line 4")


def test_that_a_missing_file_is_a_config_error(tmp_path: Path) -> None:
    # Fixture
    path = tmp_path / "nope.yaml"

    # Test / Assert
    expect_error(path, "", "cannot read")


@pytest.mark.parametrize("text", ["", "- a\n- b\n", "just text\n"])
def test_that_a_file_that_is_not_a_mapping_is_refused(tmp_path: Path, text: str) -> None:
    # Fixture
    path = write(tmp_path, text)

    # Test / Assert
    expect_error(path, "", "mapping")


@pytest.mark.parametrize(
    ("data", "field"),
    [
        (merged(hold=2.0), "hold"),
        (merged(trajectory={"kind": "quintic", "speed": 0.5}), "trajectory.speed"),
        (merged(route={"waypoints": MINIMAL["route"]["waypoints"], "waypoint": [[0, 0, 1]]}), "route.waypoint"),
        (merged(controller={"kind": "pd", "gain": "seed_hardware"}), "controller.gain"),
        (merged(controller={"gains": {"kp": [1, 1, 1], "kd": [1, 1, 1], "ki": [1, 1, 1]}}), "controller.gains.ki"),
        (merged(filter={"eps": 0.01}), "filter.eps"),
        (merged(emulator={"sead": 1}), "emulator.sead"),
        (merged(emulator={"mocap": {"rate": 100}}), "emulator.mocap.rate"),
    ],
)
def test_that_unknown_keys_are_refused_with_their_dotted_path(tmp_path: Path, data: dict[str, Any], field: str) -> None:
    # Fixture
    path = write(tmp_path, data)

    # Test / Assert
    expect_error(path, field, "unknown key")


@pytest.mark.parametrize(
    ("data", "field", "match"),
    [
        (merged(hold_s="two"), "hold_s", "expected a number"),
        (merged(hold_s=True), "hold_s", "expected a number"),
        (merged(name=7), "name", "expected text"),
        (merged(vehicle=3), "vehicle", "expected text"),
        (merged(trajectory=[1, 2]), "trajectory", "expected a mapping"),
        (merged(trajectory={"kind": "spline"}), "trajectory.kind", "not one of"),
        (merged(filter={"method": "kalman"}), "filter.method", "not one of"),
        (merged(trajectory={"allocation": "fastest"}), "trajectory.allocation", "not one of"),
        (merged(trajectory={"time_scaling": True}), "trajectory.time_scaling", "expected text"),
        ({"route": {"waypoints": "up"}}, "route.waypoints", "expected a list"),
        ({"route": {"waypoints": [[0, 0, 1], [1, 1]]}}, "route.waypoints[1]", "expected [x, y, z]"),
        ({"route": {"waypoints": [["a", 0, 1], [1, 1, 1]]}}, "route.waypoints[0][0]", "expected a number"),
        (merged(emulator={"seed": 1.5}), "emulator.seed", "non-negative integer"),
        (merged(emulator={"seed": -1}), "emulator.seed", "non-negative integer"),
        (merged(emulator={"mocap": {"scheduled_dropouts": [[28.0]]}}), "emulator.mocap.scheduled_dropouts[0]", "start_s"),
        (merged(emulator={"start_m": [0, 0]}), "emulator.start_m", "expected [x, y, z]"),
        (merged(trajectory={"segment_times_s": []}), "trajectory.segment_times_s", "expected a list"),
    ],
)
def test_that_wrong_types_name_the_field(tmp_path: Path, data: dict[str, Any], field: str, match: str) -> None:
    # Fixture
    path = write(tmp_path, data)

    # Test / Assert
    expect_error(path, field, match)


@pytest.mark.parametrize(
    ("yaml_text", "field"),
    [
        ("route: {waypoints: [[0, 0, 1], [1, 1, 1]]}\nhold_s: .nan\n", "hold_s"),
        ("route: {waypoints: [[0, 0, 1], [1, 1, 1]]}\ntrajectory: {speed_m_s: .inf}\n", "trajectory.speed_m_s"),
        ("route: {waypoints: [[0, 0, 1], [1, 1, .nan]]}\n", "route.waypoints[1][2]"),
        ("route: {waypoints: [[0, 0, 1], [-.inf, 1, 1]]}\n", "route.waypoints[1][0]"),
        ("route: {waypoints: [[0, 0, 1], [1, 1, 1]]}\ncontroller: {gains: {kp: [1, .nan, 1], kd: [1, 1, 1]}}\n",
         "controller.gains.kp[1]"),
        ("route: {waypoints: [[0, 0, 1], [1, 1, 1]]}\nemulator: {mocap: {latency_s: .inf}}\n", "emulator.mocap.latency_s"),
    ],
)
def test_that_nan_and_infinity_are_refused(tmp_path: Path, yaml_text: str, field: str) -> None:
    # Fixture
    path = write(tmp_path, yaml_text)

    # Test / Assert
    expect_error(path, field, "not finite")


@pytest.mark.parametrize(
    ("data", "field"),
    [
        (merged(trajectory={"speed_m_s": -0.5}), "trajectory.speed_m_s"),
        (merged(trajectory={"speed_m_s": 0}), "trajectory.speed_m_s"),
        (merged(trajectory={"segment_time_s": -3.0}), "trajectory.segment_time_s"),
        (merged(trajectory={"segment_times_s": [-1.0]}), "trajectory.segment_times_s[0]"),
        (merged(takeoff_speed_m_s=0.0), "takeoff_speed_m_s"),
        (merged(land_speed_m_s=-0.3), "land_speed_m_s"),
        (merged(hold_s=-1.0), "hold_s"),
        (merged(pose_timeout_s=0.0), "pose_timeout_s"),
        (merged(filter={"epsilon": -0.01}), "filter.epsilon"),
        (merged(filter={"tolerance_m": 0.0}), "filter.tolerance_m"),
        (merged(emulator={"setpoint_timeout_s": 0}), "emulator.setpoint_timeout_s"),
        (merged(emulator={"true_mass_kg": -0.2}), "emulator.true_mass_kg"),
        (merged(emulator={"physics_rate_hz": 200}), "emulator.physics_rate_hz"),
        (merged(emulator={"mocap": {"rate_hz": 1000}}), "emulator.mocap.rate_hz"),
        (merged(emulator={"mocap": {"dropout_probability": 1.5}}), "emulator.mocap.dropout_probability"),
        (merged(emulator={"mocap": {"scheduled_dropouts": [[28.0, -0.4]]}}), "emulator.mocap.scheduled_dropouts[0][1]"),
    ],
)
def test_that_out_of_range_speeds_and_times_are_refused(tmp_path: Path, data: dict[str, Any], field: str) -> None:
    # Fixture
    path = write(tmp_path, data)

    # Test / Assert
    expect_error(path, field, "must be")


def test_that_a_zero_hold_is_allowed(tmp_path: Path) -> None:
    # Fixture: hold_s is >= 0, not > 0
    path = write(tmp_path, merged(hold_s=0))

    # Test / Assert
    assert load_mission(path).hold_s == 0.0


@pytest.mark.parametrize("waypoints", [[[0, 0, 1]], []])
def test_that_fewer_than_two_waypoints_are_refused(tmp_path: Path, waypoints: list[list[float]]) -> None:
    # Fixture
    path = write(tmp_path, {"route": {"waypoints": waypoints}})

    # Test / Assert
    expect_error(path, "route.waypoints", f"got {len(waypoints)}")


@pytest.mark.parametrize(
    ("route", "field"),
    [
        ({"waypoints": [[0, 0, 1], [3.5, 0, 1]]}, "route.waypoints[1]"),
        ({"waypoints": [[0, 0, -0.1], [1, 0, 1]]}, "route.waypoints[0]"),
        ({"waypoints": [[0, 0, 1], [1, 1, 1], [0, -3.01, 1]]}, "route.waypoints[2]"),
        ({"waypoints": [[0, 0, 1], [0, 0, 3.2]]}, "route.waypoints[1]"),
    ],
)
def test_that_waypoints_outside_the_flight_volume_are_refused(tmp_path: Path, route: dict[str, Any], field: str) -> None:
    # Fixture: nano's volume is x, y in [-3, 3], z in [0, 3]
    path = write(tmp_path, {"route": route})

    # Test / Assert
    expect_error(path, field, "outside the flight volume of vehicle 'nano'")


def test_that_a_waypoint_fine_for_a_bigger_vehicle_is_still_refused_on_the_nano(tmp_path: Path) -> None:
    # Fixture: 8 m east is inside px4_quad's +-10 m, outside nano's +-3 m
    good = write(tmp_path, {"vehicle": "px4_quad", "route": {"waypoints": [[0, 0, 1], [8, 0, 2]]}}, "big.yaml")
    bad = write(tmp_path, {"vehicle": "nano", "route": {"waypoints": [[0, 0, 1], [8, 0, 2]]}}, "small.yaml")

    # Test
    mission = load_mission(good)

    # Assert
    assert mission.route.waypoints_m == ((0.0, 0.0, 1.0), (8.0, 0.0, 2.0))
    expect_error(bad, "route.waypoints[1]", "outside")


def test_that_waypoints_may_name_a_world_to_be_checked_against(tmp_path: Path) -> None:
    # Fixture
    (tmp_path / "w.yaml").write_text("{}\n")
    path = write(tmp_path, {"route": {"waypoints": [[0, 0, 1], [1, 1, 1]], "world": "w.yaml", "margin_m": 0.3}})

    # Test
    route = load_mission(path).route

    # Assert
    assert route.waypoints_m == ((0.0, 0.0, 1.0), (1.0, 1.0, 1.0))
    assert route.world == tmp_path / "w.yaml"
    assert route.margin_m == 0.3


def test_that_a_world_start_outside_the_volume_is_refused(tmp_path: Path) -> None:
    # Fixture
    (tmp_path / "w.yaml").write_text("{}\n")
    path = write(tmp_path, {"route": {"world": "w.yaml", "start": [0, 0, 5], "goal": [1, 1, 1]}})

    # Test / Assert
    expect_error(path, "route.start", "outside")


@pytest.mark.parametrize(
    ("route", "field", "match"),
    [
        ({"waypoints": [[0, 0, 1], [1, 1, 1]], "goal": [1, 1, 1]}, "route", "not both"),
        ({"waypoints": [[0, 0, 1], [1, 1, 1]], "start": [0, 0, 1]}, "route", "not both"),
        ({}, "route", "neither waypoints nor a world"),
        ({"world": "w.yaml", "goal": [1, 1, 1]}, "route.start", "missing"),
        ({"world": "w.yaml", "start": [1, 1, 1]}, "route.goal", "missing"),
        ({"world": "nowhere.yaml", "start": [0, 0, 1], "goal": [1, 1, 1]}, "route.world", "no world file"),
        ({"world": "w.yaml", "start": [0, 0, 1], "goal": [1, 1, 1], "planner": "rrt"}, "route.planner", "not one of"),
    ],
)
def test_that_an_ambiguous_or_incomplete_route_is_refused(tmp_path: Path, route: dict[str, Any], field: str, match: str) -> None:
    # Fixture
    (tmp_path / "w.yaml").write_text("{}\n")
    path = write(tmp_path, {"route": route})

    # Test / Assert
    expect_error(path, field, match)


@pytest.mark.parametrize(
    ("trajectory", "field"),
    [
        ({"speed_m_s": 0.5, "segment_time_s": 3.0}, "trajectory.segment_time_s"),
        ({"speed_m_s": 0.5, "segment_times_s": [3.0]}, "trajectory.segment_times_s"),
        ({"segment_time_s": 3.0, "segment_times_s": [3.0]}, "trajectory.segment_times_s"),
        ({"allocation": "limits", "speed_m_s": 0.5}, "trajectory.speed_m_s"),
        ({"allocation": "limits", "segment_time_s": 3.0}, "trajectory.segment_time_s"),
    ],
)
def test_that_conflicting_timing_keys_are_refused(tmp_path: Path, trajectory: dict[str, Any], field: str) -> None:
    # Fixture
    path = write(tmp_path, merged(trajectory=trajectory))

    # Test / Assert
    expect_error(path, field, "conflicts with")


@pytest.mark.parametrize(("text", "scaling"), [("off", "off"), ("'off'", "off"), ("auto", "auto")])
def test_that_time_scaling_reads_off_and_auto_as_written(tmp_path: Path, text: str, scaling: str) -> None:
    # Fixture: a bare off is a YAML 1.1 boolean; it must still mean "off"
    path = write(tmp_path, f"route: {{waypoints: [[0, 0, 1], [1, 1, 1]]}}\ntrajectory: {{time_scaling: {text}}}\n")

    # Test / Assert
    assert load_mission(path).trajectory.time_scaling == scaling


def test_that_segment_times_must_match_the_number_of_segments(tmp_path: Path) -> None:
    # Fixture: two waypoints are one segment
    path = write(tmp_path, merged(trajectory={"segment_times_s": [2.0, 2.0]}))

    # Test / Assert
    expect_error(path, "trajectory.segment_times_s", "has 2 times for 1 segments")


def test_that_one_timing_key_replaces_the_default_speed(tmp_path: Path) -> None:
    # Fixture
    path = write(tmp_path, merged(trajectory={"segment_times_s": [4.0]}))

    # Test
    trajectory = load_mission(path).trajectory

    # Assert: no average speed is left over from the default
    assert trajectory.segment_times_s == (4.0,)
    assert trajectory.speed_m_s is None
    assert trajectory.segment_time_s is None


@pytest.mark.parametrize(
    ("controller", "field", "match"),
    [
        ({"gains": "seed_lab"}, "controller.gains", "unknown preset"),
        ({"gains": 11}, "controller.gains", "preset name or a mapping"),
        ({"gains": {"kp": [11, 11], "kd": [6, 6, 6]}}, "controller.gains.kp", "expected [x, y, z]"),
        ({"gains": {"kp": [11, 11, 11]}}, "controller.gains.kd", "missing"),
        ({"gains": {"kp": [11, 11, 11], "kd": [6, -6, 6]}}, "controller.gains.kd[1]", "must be > 0"),
        ({"gains": {"kp": [0, 11, 11], "kd": [6, 6, 6]}}, "controller.gains.kp[0]", "must be > 0"),
        ({"gains": {"kp": [11, 11, "x"], "kd": [6, 6, 6]}}, "controller.gains.kp[2]", "expected a number"),
        ({"kind": "lqr"}, "controller.kind", "not one of"),
    ],
)
def test_that_bad_gains_are_refused(tmp_path: Path, controller: dict[str, Any], field: str, match: str) -> None:
    # Fixture
    path = write(tmp_path, merged(controller=controller))

    # Test / Assert
    expect_error(path, field, match)


@pytest.mark.parametrize("vehicle", ["blimp", "missing_profile.yaml"])
def test_that_an_unknown_vehicle_is_refused(tmp_path: Path, vehicle: str) -> None:
    # Fixture
    path = write(tmp_path, merged(vehicle=vehicle))

    # Test / Assert
    err = expect_error(path, "vehicle", "no such vehicle profile")
    assert "nano" in err.fix and "px4_quad" in err.fix


def test_that_a_broken_vehicle_file_is_reported_against_the_mission(tmp_path: Path) -> None:
    # Fixture: a profile that cannot lift itself
    profile = yaml.safe_load((Path(__file__).resolve().parents[2] / "flight" / "vehicles" / "nano.yaml").read_text())
    profile["max_thrust_n"] = 1.0
    write(tmp_path, profile, "weak.yaml")
    path = write(tmp_path, merged(vehicle="weak.yaml"))

    # Test / Assert: the mission's field, and the profile's file in the text
    err = expect_error(path, "vehicle", "cannot lift")
    assert "weak.yaml" in err.problem


def test_that_yaw_may_be_negative_but_must_be_finite(tmp_path: Path) -> None:
    # Fixture
    good = write(tmp_path, merged(trajectory={"yaw_rad": -1.2}), "a.yaml")
    bad = write(tmp_path, "route: {waypoints: [[0, 0, 1], [1, 1, 1]]}\ntrajectory: {yaw_rad: -.inf}\n", "b.yaml")

    # Test
    yaw = load_mission(good).trajectory.yaw_rad

    # Assert
    assert yaw == -1.2 and math.isfinite(yaw)
    expect_error(bad, "trajectory.yaw_rad", "not finite")


def test_that_controller_vehicle_flies_the_profiles_tuned_controller_and_follows_vehicle_overrides(tmp_path: Path) -> None:
    # Fixture: a mission that names no gains of its own
    from flight.files import load_vehicle
    from flight.mission import vehicle_controller

    path = tmp_path / "m.yaml"
    path.write_text("vehicle: nano\ncontroller: vehicle\nroute:\n  waypoints: [[0, 0, 1], [1, 0, 1]]\n", encoding="utf-8")
    # Test
    mission = load_mission(path)
    on_px4 = mission.with_vehicle(load_vehicle("px4_sih"), "px4_sih")
    # Assert: nano's profile holds the seed's law and hardware gains; px4_sih's its own tuning
    assert mission.controller.kind == "pd" and mission.controller.gains == SEED_HARDWARE_GAINS
    assert not mission.controller.bias_compensation
    px4 = load_vehicle("px4_sih").controller
    assert px4 is not None
    assert on_px4.controller == vehicle_controller(load_vehicle("px4_sih"), "px4_sih")
    assert on_px4.controller.gains.kp == tuple(float(k) for k in px4["gains"]["kp"])
    assert on_px4.controller.bias_compensation is True
    assert on_px4.controller.attitude_offset_compensation is True and not mission.controller.attitude_offset_compensation
    assert on_px4.controller.attitude_lead is True and not mission.controller.attitude_lead


def test_that_attitude_offset_compensation_without_the_learned_bias_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "m.yaml"
    path.write_text("controller: {kind: pd, attitude_offset_compensation: true}\n"
                    "route:\n  waypoints: [[0, 0, 1], [1, 0, 1]]\n", encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_mission(path)
    said = str(info.value)
    assert "controller.attitude_offset_compensation" in said and "add bias_compensation: true" in said


def test_that_an_attitude_lead_on_a_loop_as_fast_as_the_lead_is_refused_there_and_with_another_vehicle(tmp_path: Path) -> None:
    from flight.files import load_vehicle

    # Fixture: a profile whose attitude loop is 0.05 s (nano's is 0.06 s), a mission that leads it
    fast = tmp_path / "fast.yaml"
    fast.write_text((Path(__file__).resolve().parents[2] / "flight" / "vehicles" / "nano.yaml").read_text(encoding="utf-8")
                    .replace("attitude_time_constant_s: 0.06", "attitude_time_constant_s: 0.05"), encoding="utf-8")
    route = "route:\n  waypoints: [[0, 0, 1], [1, 0, 1]]\n"
    (tmp_path / "on_fast.yaml").write_text(f"vehicle: fast.yaml\ncontroller: {{kind: pd, attitude_lead: true}}\n{route}",
                                           encoding="utf-8")
    (tmp_path / "on_nano.yaml").write_text(f"controller: {{kind: pd, attitude_lead: true}}\n{route}", encoding="utf-8")
    # Test / Assert: refused at load, naming the field, the loop and the fix
    with pytest.raises(ConfigError) as info:
        load_mission(tmp_path / "on_fast.yaml")
    said = str(info.value)
    assert "controller.attitude_lead" in said and "(0.05 s) is already as fast" in said and "attitude_lead: false" in said
    # ... and where a mission that leads nano's 0.06 s loop is flown on the fast profile (--vehicle)
    mission = load_mission(tmp_path / "on_nano.yaml")
    assert mission.controller.attitude_lead
    with pytest.raises(ConfigError, match="controller.attitude_lead"):
        mission.with_vehicle(load_vehicle(str(fast)), str(fast))


@pytest.mark.parametrize("key", ["bias_compensation", "drag_compensation", "attitude_offset_compensation", "attitude_lead"])
def test_that_a_controller_switch_that_is_not_true_or_false_names_the_field_and_the_fix(tmp_path: Path, key: str) -> None:
    path = tmp_path / "m.yaml"
    path.write_text(f"controller: {{kind: pd, {key}: 'yes'}}\nroute:\n  waypoints: [[0, 0, 1], [1, 0, 1]]\n",
                    encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_mission(path)
    said = str(info.value)
    assert f"controller.{key}" in said and "expected true or false, got 'yes'" in said and f"write {key}: true" in said


@pytest.mark.parametrize(("extra", "field", "says"), [
    ("", "controller.estimate_bias_noise_m_s2_per_sqrt_s", "bias_compensation is off"),
    ("bias_compensation: true, ", "controller.estimate_bias_noise_m_s2_per_sqrt_s", "20"),
])
def test_that_a_fast_bias_without_the_bias_or_beyond_its_range_is_refused(
        tmp_path: Path, extra: str, field: str, says: str) -> None:
    # Fixture: 50 m/s^2 per sqrt(s) (at most 20), or 5 with nothing to use it
    value = 5 if not extra else 50
    path = tmp_path / "m.yaml"
    path.write_text(f"controller: {{kind: pd, {extra}estimate_bias_noise_m_s2_per_sqrt_s: {value}}}\n"
                    "route:\n  waypoints: [[0, 0, 1], [1, 0, 1]]\n", encoding="utf-8")
    # Test / Assert
    with pytest.raises(ConfigError) as info:
        load_mission(path)
    said = str(info.value)
    assert field in said and says in said, said


def test_that_the_fast_bias_reaches_the_flight_but_not_an_identification_flight(tmp_path: Path) -> None:
    # Fixture: the px4_sih profile learns its bias at 8 on PX4's estimate
    from flight.files import load_vehicle
    from flight.runner import RunOptions, flight_config

    missions = Path(__file__).resolve().parents[2] / "missions"
    helix = load_mission(missions / "trajectory3_helix_slow.yaml").with_vehicle(load_vehicle("px4_sih"), "px4_sih")
    step = load_mission(missions / "identification" / "roll_step.yaml").with_vehicle(load_vehicle("px4_sih"), "px4_sih")
    # Test / Assert
    assert helix.controller.estimate_bias_noise_m_s2_per_sqrt_s == 8.0
    assert flight_config(helix, RunOptions()).estimate_bias_noise_m_s2_per_sqrt_s == 8.0
    assert flight_config(step, RunOptions()).estimate_bias_noise_m_s2_per_sqrt_s is None


def test_that_explicit_gains_stay_when_another_vehicle_is_flown(tmp_path: Path) -> None:
    from flight.files import load_vehicle

    path = tmp_path / "m.yaml"
    path.write_text("controller: {kind: pd, gains: seed_simulation}\nroute:\n  waypoints: [[0, 0, 1], [1, 0, 1]]\n",
                    encoding="utf-8")
    mission = load_mission(path).with_vehicle(load_vehicle("px4_sih"), "px4_sih")
    assert mission.controller.gains == SEED_SIMULATION_GAINS


def test_that_a_bad_controller_in_a_vehicle_profile_names_the_profile_and_the_field(tmp_path: Path) -> None:
    # Fixture: a profile whose tuned controller has a typo
    profile = yaml.safe_load((Path(__file__).resolve().parents[2] / "flight" / "vehicles" / "nano.yaml").read_text())
    profile["controller"] = {"kind": "pd", "gains": "seed_hardware", "bias_compensaton": True}
    vehicle_file = tmp_path / "quad.yaml"
    vehicle_file.write_text(yaml.safe_dump(profile), encoding="utf-8")
    path = tmp_path / "m.yaml"
    path.write_text(f"vehicle: {vehicle_file}\ncontroller: vehicle\nroute:\n  waypoints: [[0, 0, 1], [1, 0, 1]]\n",
                    encoding="utf-8")
    # Test / Assert
    with pytest.raises(ConfigError) as info:
        load_mission(path)
    assert "quad.yaml" in str(info.value) and "controller.bias_compensaton" in str(info.value)


# --- emulator.faults ----------------------------------------------------------------------

EVERY_FAULT: dict[str, Any] = {
    "link": {"loss": 0.1, "burst": [0.01, 5], "delay_s": 0.01, "jitter_s": 0.005, "reorder": 0.02,
             "duplicate": 0.03, "corrupt": 0.001, "direction": "up"},
    "mocap": {"outliers": [0.01, 0.5], "jumps": [[12.0, 0.1, -0.2, 0.0]], "freezes": [[15.0, 0.3]],
              "latency_steps": [[20.0, 0.05]], "rate_steps": [[25.0, 50]], "body_offset_deg": [3.0, -1.5, 0.0]},
    "vehicle": {"payloads": [[5.0, 0.05]], "gusts": [[10.0, 1.0, -0.2, 0.0, 0.1]], "weak_motor": [2, 0.85],
                "attitude_errors": [[3.0, 2.0, -1.5]]},
}


def test_that_every_fault_is_read_and_becomes_the_emulators_options(tmp_path: Path) -> None:
    # Fixture
    from sim_vehicle.cli import build_parser

    path = write(tmp_path, merged(emulator={"faults": EVERY_FAULT}))

    # Test
    faults = load_mission(path).emulator.faults
    options = faults.options()
    args = build_parser().parse_args(options)

    # Assert: the spec as written, and the emulator reads the same numbers back
    assert faults.link.burst == (0.01, 5.0) and faults.link.direction == "up"
    assert faults.mocap.jumps == ((12.0, 0.1, -0.2, 0.0),)
    assert faults.vehicle.weak_motor == (2, 0.85)
    assert (args.link_loss, args.link_delay, args.link_jitter) == (0.1, 0.01, 0.005)
    assert (args.link_reorder, args.link_duplicate, args.link_corrupt, args.link_direction) == (0.02, 0.03, 0.001, "up")
    assert tuple(args.mocap_outliers) == (0.01, 0.5)
    assert [tuple(j) for j in args.mocap_jump] == [(12.0, 0.1, -0.2, 0.0)]
    assert [tuple(f) for f in args.mocap_freeze] == [(15.0, 0.3)]
    assert [tuple(s) for s in args.mocap_latency_step] == [(20.0, 0.05)]
    assert [tuple(s) for s in args.mocap_rate_step] == [(25.0, 50.0)]
    assert [tuple(p) for p in args.payload] == [(5.0, 0.05)]
    assert [tuple(g) for g in args.gust] == [(10.0, 1.0, -0.2, 0.0, 0.1)]
    assert tuple(args.weak_motor) == (2.0, 0.85)
    assert [tuple(e) for e in args.attitude_error] == [(3.0, 2.0, -1.5)]
    assert tuple(args.mocap_body_offset) == (3.0, -1.5, 0.0)


def test_that_a_mission_without_faults_gives_the_emulator_todays_arguments(tmp_path: Path) -> None:
    # Fixture
    from flight.flightplan import make_flight_plan
    from flight.runner import EmulatorProcess

    hover = load_mission(Path(MISSIONS[0]).parent / "hover.yaml")
    empty = load_mission(write(tmp_path, merged(emulator={"faults": {"link": {}, "mocap": {}, "vehicle": {}}})))

    # Test
    args = EmulatorProcess.for_mission(hover, make_flight_plan(hover), lockstep=True, speed=None).args

    # Assert
    assert hover.emulator.faults.options() == [] and empty.emulator.faults.options() == []
    assert args == [
        "--listen", "127.0.0.1:0", "--vehicle", "nano", "--physics-rate", "1000.0", "--mocap-rate", "100.0",
        "--mocap-noise", "0.002", "--mocap-attitude-noise", "0.002", "--mocap-latency", "0.01",
        "--dropout-probability", "0.0", "--dropout-mean", "0.1", "--seed", "0", "--start=0.0,0.0,0.0",
        "--setpoint-timeout", "1.0", "--lockstep", "--speed", "max",
    ]


@pytest.mark.parametrize(
    ("faults", "field", "match"),
    [
        # unknown keys, at every level
        ({"wind": {}}, "emulator.faults.wind", "unknown key"),
        ({"link": {"los": 0.1}}, "emulator.faults.link.los", "unknown key"),
        ({"mocap": {"outlier": [0.1, 1]}}, "emulator.faults.mocap.outlier", "unknown key"),
        ({"vehicle": {"payload": [[1, 1]]}}, "emulator.faults.vehicle.payload", "unknown key"),
        # wrong types
        ({"link": []}, "emulator.faults.link", "expected a mapping"),
        ({"link": {"loss": "high"}}, "emulator.faults.link.loss", "expected a number"),
        ({"link": {"burst": 0.1}}, "emulator.faults.link.burst", "[enter, mean]"),
        ({"link": {"direction": "sideways"}}, "emulator.faults.link.direction", "not one of both, up, down"),
        ({"mocap": {"outliers": 0.1}}, "emulator.faults.mocap.outliers", "[p, size_m]"),
        ({"mocap": {"jumps": [[1.0, 0.1, 0.2]]}}, "emulator.faults.mocap.jumps[0]", "[t, dx, dy, dz]"),
        ({"mocap": {"freezes": {"at": 1}}}, "emulator.faults.mocap.freezes", "a list of"),
        ({"mocap": {"latency_steps": [[1.0, True]]}}, "emulator.faults.mocap.latency_steps[0][1]", "expected a number"),
        ({"vehicle": {"gusts": [[1, 1, 0, 0]]}}, "emulator.faults.vehicle.gusts[0]", "[start, duration, fx, fy, fz]"),
        ({"vehicle": {"weak_motor": 2}}, "emulator.faults.vehicle.weak_motor", "index 0, 1, 2 or 3"),
        ({"vehicle": {"weak_motor": [1.0, 0.8]}}, "emulator.faults.vehicle.weak_motor", "index 0, 1, 2 or 3"),
        ({"mocap": {"body_offset_deg": [1.0, 2.0]}}, "emulator.faults.mocap.body_offset_deg", "[roll_deg, pitch_deg, yaw_deg]"),
        ({"mocap": {"body_offset_deg": [1.0, 2.0, 30.0]}}, "emulator.faults.mocap.body_offset_deg[2]", "degrees in [-20, 20]"),
        ({"vehicle": {"attitude_errors": [[1.0, 2.0]]}}, "emulator.faults.vehicle.attitude_errors[0]",
         "[t, roll_deg, pitch_deg]"),
        ({"vehicle": {"attitude_errors": [[1.0, 25.0, 0.0]]}}, "emulator.faults.vehicle.attitude_errors[0][1]",
         "degrees in [-20, 20]"),
        # out of range
        ({"link": {"loss": 1.5}}, "emulator.faults.link.loss", "probability in [0, 1]"),
        ({"link": {"duplicate": -0.1}}, "emulator.faults.link.duplicate", "probability in [0, 1]"),
        ({"link": {"reorder": 2}}, "emulator.faults.link.reorder", "probability"),
        ({"link": {"corrupt": 1.01}}, "emulator.faults.link.corrupt", "probability"),
        ({"link": {"burst": [0.1, 0.5]}}, "emulator.faults.link.burst[1]", "mean length >= 1"),
        ({"link": {"delay_s": 30}}, "emulator.faults.link.delay_s", "seconds in [0, 10]"),
        ({"link": {"jitter_s": -0.001}}, "emulator.faults.link.jitter_s", "seconds in [0, 10]"),
        ({"mocap": {"outliers": [0.1, 0]}}, "emulator.faults.mocap.outliers[1]", "size in (0, 100] m"),
        ({"mocap": {"jumps": [[-1.0, 0.1, 0.0, 0.0]]}}, "emulator.faults.mocap.jumps[0][0]", "time >= 0"),
        ({"mocap": {"freezes": [[1.0, 0.0]]}}, "emulator.faults.mocap.freezes[0][1]", "duration > 0"),
        ({"mocap": {"latency_steps": [[1.0, 11.0]]}}, "emulator.faults.mocap.latency_steps[0][1]", "seconds in [0, 10]"),
        ({"mocap": {"rate_steps": [[1.0, 200]]}}, "emulator.faults.mocap.rate_steps[0][1]", "emulator.mocap.rate_hz"),
        ({"mocap": {"rate_steps": [[1.0, 0.5]]}}, "emulator.faults.mocap.rate_steps[0][1]", "rate in [1, 100] Hz"),
        ({"vehicle": {"payloads": [[5.0, 0.0]]}}, "emulator.faults.vehicle.payloads[0][1]", "mass > 0 kg"),
        ({"vehicle": {"gusts": [[1.0, -1.0, 0.1, 0.0, 0.0]]}}, "emulator.faults.vehicle.gusts[0][1]", "duration > 0"),
        ({"vehicle": {"weak_motor": [4, 0.8]}}, "emulator.faults.vehicle.weak_motor", "index 0, 1, 2 or 3"),
        ({"vehicle": {"weak_motor": [1, 1.2]}}, "emulator.faults.vehicle.weak_motor[1]", "(0, 1]"),
        ({"vehicle": {"weak_motor": [1, 0.0]}}, "emulator.faults.vehicle.weak_motor[1]", "(0, 1]"),
    ],
)
def test_that_a_bad_fault_names_the_file_the_field_and_the_fix(
    tmp_path: Path, faults: dict[str, Any], field: str, match: str
) -> None:
    # Fixture
    path = write(tmp_path, merged(emulator={"faults": faults}))

    # Test / Assert
    err = expect_error(path, field, match)
    assert err.fix


@pytest.mark.parametrize("text", ["faults: 3", "faults: [link]", "faults: {link: {loss: .nan}}"])
def test_that_a_faults_section_that_is_no_mapping_or_not_finite_is_refused(tmp_path: Path, text: str) -> None:
    # Fixture
    body = yaml.safe_dump(MINIMAL) + "emulator:\n  " + text + "\n"

    # Test / Assert
    with pytest.raises(ConfigError) as info:
        load_mission(write(tmp_path, body))
    assert info.value.field.startswith("emulator.faults") and str(tmp_path) in str(info.value)
