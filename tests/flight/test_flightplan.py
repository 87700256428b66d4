"""The mission -> trajectory pipeline (flight/flightplan.py): routes, filters, timing, limits, clearance.

Clearances are checked against the world's boxes directly (an independent
point-to-box distance), not through the occupancy grid the planner used.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from flight.errors import InfeasibleTrajectory, PlanningError
from flight.files import load_world
from flight.flightplan import make_flight_plan
from flight.mission import FilterSpec, load_mission
from flight.trajectory.timing import check_feasibility
from tests.box_geometry import point_box_distances

MISSIONS = Path(__file__).resolve().parents[2] / "missions"
PLANNED = ["maze_astar", "forest_astar", "window_astar", "over_under_astar", "under_astar"]


@pytest.fixture
def write_mission(tmp_path: Path) -> Callable[[dict[str, Any]], Path]:
    def write(data: dict[str, Any]) -> Path:
        path = tmp_path / "m.yaml"
        path.write_text(yaml.safe_dump(data), encoding="utf-8")
        return path

    return write


@pytest.mark.parametrize("name", PLANNED)
def test_that_planned_trajectories_keep_the_margin_from_every_box(name: str) -> None:
    # Fixture
    mission = load_mission(MISSIONS / f"{name}.yaml")
    world = load_world(mission.route.world)  # type: ignore[arg-type]
    # Test
    plan = make_flight_plan(mission)
    t = np.linspace(0.0, plan.trajectory.duration_s, 4000)
    positions = plan.trajectory.evaluate(t, 0)
    # Assert: the grid path's resolution costs at most half a voxel diagonal of the margin.
    tolerance = 0.5 * np.sqrt(3) * mission.route.resolution_m
    assert point_box_distances(positions, world.blocks_array()).min() >= mission.route.margin_m - tolerance
    assert np.all(world.contains(positions))
    assert np.allclose(plan.waypoints_m[0], mission.route.start_m)
    assert np.allclose(plan.waypoints_m[-1], mission.route.goal_m)
    assert check_feasibility(plan.trajectory, mission.vehicle).feasible


def test_that_a_corner_cutting_curve_is_repaired_with_extra_waypoints(write_mission: Callable[..., Path]) -> None:
    # Fixture: min-snap through the window world's S-bend cuts its corners unless repaired.
    path = write_mission({
        "route": {"world": str(MISSIONS / "worlds" / "window.yaml"), "start": [-2.0, -1.5, 1.0], "goal": [2.0, 1.5, 1.6]},
        "filter": {"method": "line_of_sight"},
        "trajectory": {"kind": "minsnap", "speed_m_s": 0.6},
    })
    mission = load_mission(path)
    # Test
    plan = make_flight_plan(mission)
    # Assert
    assert plan.repairs > 0
    assert plan.route is not None
    assert len(plan.waypoints_m) == len(plan.route.waypoints_m) + plan.repairs
    t = np.linspace(0.0, plan.trajectory.duration_s, 4000)
    world = load_world(MISSIONS / "worlds" / "window.yaml")
    assert point_box_distances(plan.trajectory.evaluate(t, 0), world.blocks_array()).min() >= 0.2 - 0.09


def test_that_a_start_inside_an_obstacle_is_refused_naming_the_start(write_mission: Callable[..., Path]) -> None:
    # Fixture: a point inside the maze's first wall.
    path = write_mission({"route": {"world": str(MISSIONS / "worlds" / "maze.yaml"), "start": [-1.5, 0.0, 1.0], "goal": [2.4, -2.4, 1.0]}})
    # Test / Assert
    with pytest.raises(PlanningError, match="start"):
        make_flight_plan(load_mission(path))


def test_that_an_explicit_waypoint_inside_an_obstacle_is_refused_naming_its_index(write_mission: Callable[..., Path]) -> None:
    # Fixture
    path = write_mission({"route": {"world": str(MISSIONS / "worlds" / "maze.yaml"), "waypoints": [[-2.4, -2.4, 1.0], [-1.5, -1.0, 1.0]]}})
    # Test / Assert
    with pytest.raises(PlanningError, match="waypoint 1"):
        make_flight_plan(load_mission(path))


def test_that_a_blocked_take_off_column_is_refused(write_mission: Callable[..., Path], tmp_path: Path) -> None:
    # Fixture: a shelf over the start, 0.3 m above the floor.
    world = tmp_path / "shelf.yaml"
    world.write_text(yaml.safe_dump({"bounds_m": [-3, 3, -3, 3, 0, 3], "blocks": [{"extents_m": [-2.0, -1.0, -0.5, 0.5, 0.3, 0.4]}]}))
    path = write_mission({"route": {"world": str(world), "start": [-1.5, 0.0, 1.0], "goal": [1.5, 0.0, 1.0]}})
    # Test / Assert
    with pytest.raises(PlanningError, match="take-off column"):
        make_flight_plan(load_mission(path))


def test_that_a_too_fast_trajectory_is_refused_with_the_limit_time_and_excess(write_mission: Callable[..., Path]) -> None:
    # Fixture: 2 m in 0.5 s needs far more than the nano's 35 degree tilt.
    path = write_mission({"route": {"waypoints": [[0, 0, 1], [2, 0, 1]]}, "trajectory": {"segment_time_s": 0.5}})
    # Test / Assert
    with pytest.raises(InfeasibleTrajectory, match=r"(tilt|thrust|speed).*t = ") as info:
        make_flight_plan(load_mission(path))
    assert str(path) in str(info.value)


def test_that_auto_time_scaling_stretches_the_same_trajectory_until_feasible(write_mission: Callable[..., Path]) -> None:
    # Fixture
    path = write_mission({"route": {"waypoints": [[0, 0, 1], [2, 0, 1]]}, "trajectory": {"segment_time_s": 0.5, "time_scaling": "auto"}})
    # Test
    plan = make_flight_plan(load_mission(path))
    # Assert
    assert plan.trajectory.duration_s > 1.0
    report = check_feasibility(plan.trajectory, load_mission(path).vehicle)
    assert report.feasible
    assert report.peak_tilt_deg > 30.0 or report.peak_thrust_ratio > 0.9 or report.peak_speed_m_s > 2.9  # stretched just enough


def test_that_seed_filtered_segments_keep_the_sum_of_their_times(write_mission: Callable[..., Path]) -> None:
    # Fixture: a straight line in three 1 s segments; the seed filter keeps only its ends.
    path = write_mission({
        "route": {"waypoints": [[0, 0, 1], [0.5, 0, 1], [1.0, 0, 1], [1.5, 0, 1]]},
        "filter": {"method": "seed", "epsilon": 0.01},
        "trajectory": {"segment_times_s": [1.0, 1.0, 1.0]},
    })
    # Test
    plan = make_flight_plan(load_mission(path))
    # Assert
    assert len(plan.waypoints_m) == 2
    assert plan.trajectory.duration_s == pytest.approx(3.0)


def test_that_the_chord_filter_keeps_the_helix_and_the_seed_filter_collapses_it() -> None:
    # Fixture: the seed's trajectory 3 as written (400 dense points).
    mission = load_mission(MISSIONS / "trajectory3_helix_slow.yaml")
    seed_mission = dataclasses.replace(mission, filter=FilterSpec(method="seed", epsilon=0.01))
    # Test
    kept = make_flight_plan(mission).waypoints_m
    # Assert: the seed's filter reduces the helix to its two ends (the report's experience) ...
    collapsed = make_flight_plan(seed_mission).waypoints_m
    assert len(collapsed) == 2
    assert np.allclose(collapsed, [[1.0, 0.0, 0.6], [1.0, 0.0, 1.8]])
    # ... while the default keeps it a helix: points all around the circle, on radius 1.
    radius = np.hypot(kept[:, 0], kept[:, 1])
    assert len(kept) > 30
    assert np.allclose(radius, 1.0, atol=1e-3)
    angles = np.unwrap(np.arctan2(kept[:, 1], kept[:, 0]))
    assert angles[-1] - angles[0] == pytest.approx(4 * np.pi, abs=1e-3)
