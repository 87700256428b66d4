"""From a mission to a flyable trajectory: route, waypoints, timing, limits, clearance.

:func:`make_flight_plan` is the whole pipeline of the design sketch::

    world + start + goal --A*/Dijkstra--> path --line of sight--> waypoints
    explicit waypoints  --filter (chord | seed | none)----------> waypoints
    waypoints --timing (speed | fixed | vehicle limits)--> generator (quintic | cubic | minsnap)
      --feasibility (thrust, tilt, speed; stretch or refuse)--> sampled against the grid
      --corner cut into an obstacle? insert the path's points there, rebuild; else refuse

It is pure (files are read by the caller's loaders), so ``flight plan`` and
``flight fly`` build exactly the same plan.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flight.errors import ConfigError, InfeasibleTrajectory, PlanningError
from flight.files import load_world
from flight.mission import Mission
from flight.planning.occupancy import OccupancyGrid
from flight.planning.search import RouteResult, check_waypoints_free, plan_route
from flight.planning.simplify import first_collision
from flight.planning.waypoints import chord_filter_indices, remove_duplicates, seed_filter_indices
from flight.planning.world import World
from flight.trajectory.piecewise import Trajectory
from flight.trajectory.polynomials import segment_times_from_speed
from flight.trajectory.timing import fit_to_vehicle, segment_times_for_vehicle, trajectory_summary

__all__ = ["FlightPlan", "make_flight_plan"]

_REPAIR_ROUNDS = 12
_CHECK_STEP_S = 0.005


@dataclass(frozen=True, slots=True, eq=False)
class FlightPlan:
    """Everything decided before the vehicle arms.

    Attributes
    ----------
    trajectory:
        The trajectory to fly (ENU), feasible for the vehicle and clear of the world.
    waypoints_m:
        ``(W, 3)`` waypoints the trajectory passes through, m.
    world:
        The map, when the mission names one.
    route:
        The planner's result, when the mission planned from start to goal.
    grid:
        The inflated occupancy grid the trajectory was checked against.
    repairs:
        Waypoints inserted to keep a smooth curve off an obstacle.
    build_time_s:
        Wall time of the whole pipeline, s.
    """

    trajectory: Trajectory
    waypoints_m: NDArray[np.float64]
    world: World | None
    route: RouteResult | None
    grid: OccupancyGrid | None
    repairs: int
    build_time_s: float

    def path_check(self) -> Callable[[NDArray[np.float64]], str | None] | None:
        """The map's word on a path flown outside the trajectory (the take-off from where the
        vehicle rests): why a polyline of ``(N, 3)`` corners, ENU m, would come closer to an
        obstacle than the route's margin, or None; ``None`` when the mission has no map.

        The first corner may rest on the floor, which the grid takes as a wall: the check of
        the first leg starts where the margin above the floor ends, as the plan's own
        take-off column does (``_check_vertical_legs``)."""
        grid = self.grid
        if grid is None:
            return None
        tolerance = grid.move_tolerance_m(26)
        floor = grid.origin_m[2] + grid.margin_m + tolerance

        def check(corners_m: NDArray[np.float64]) -> str | None:
            points = np.array(corners_m, dtype=float)
            points[0, 2] = max(points[0, 2], min(floor, points[1, 2]))
            for a, b in itertools.pairwise(points):
                if not grid.segment_is_free(a, b, tolerance_m=tolerance):
                    gap = grid.segment_clearance_m(a, b, horizon_m=grid.margin_m)
                    return (f"passes {gap:.2f} m from an obstacle between ({a[0]:.3f}, {a[1]:.3f}, {a[2]:.3f}) and "
                            f"({b[0]:.3f}, {b[1]:.3f}, {b[2]:.3f}) m (the route's margin is {grid.margin_m:g} m)")
            return None

        return check

    def to_json(self, mission: Mission, samples: int | None = None) -> dict[str, Any]:
        """The ``flight plan --json`` document."""
        doc: dict[str, Any] = {"mission": mission.name}
        if self.route is not None:
            doc.update(self.route.to_json())
        else:
            doc.update({"cost_m": float(np.sum(np.linalg.norm(np.diff(self.waypoints_m, axis=0), axis=1))),
                        "path": self.waypoints_m.tolist(), "nodes_expanded": 0, "planning_time_s": 0.0})
        doc["waypoints"] = self.waypoints_m.tolist()
        doc["trajectory_kind"] = self.trajectory.kind
        doc["repairs"] = self.repairs
        doc.update(trajectory_summary(self.trajectory, mission.vehicle, samples))
        return doc


def make_flight_plan(mission: Mission, *, planner: str | None = None) -> FlightPlan:
    """Build the mission's trajectory (see the module docstring).

    Raises
    ------
    ConfigError
        The mission's route or timing is unusable as written.
    PlanningError
        No collision-free path, or a waypoint inside an obstacle, or a curve that
        cannot be kept off an obstacle.
    InfeasibleTrajectory
        Beyond the vehicle's thrust, tilt or speed limits (and ``time_scaling: off``).
    """
    started = time.perf_counter()
    src = str(mission.source)
    route_spec = mission.route
    world = load_world(route_spec.world) if route_spec.world is not None else None
    route: RouteResult | None = None
    grid: OccupancyGrid | None = None
    times: NDArray[np.float64] | None = None
    if world is not None:
        _check_grid_size(src, world, route_spec.resolution_m)
    if route_spec.waypoints_m is None:
        assert world is not None and route_spec.start_m is not None and route_spec.goal_m is not None
        try:
            route = plan_route(world, route_spec.start_m, route_spec.goal_m, planner=planner or route_spec.planner,
                               resolution_m=route_spec.resolution_m, margin_m=route_spec.margin_m, clock=time.perf_counter)
        except PlanningError as exc:
            raise _located(src, exc) from exc
        grid = route.grid
        path = route.plan.path_m
        waypoints = route.waypoints_m if mission.filter.method in ("line_of_sight", "chord") else _filtered_with_times(mission, path)[0]
    else:
        raw = np.asarray(route_spec.waypoints_m, dtype=float)
        path = raw
        if world is not None:
            try:
                check_waypoints_free(world, raw, route_spec.margin_m)
            except PlanningError as exc:
                raise _located(src, exc) from exc
            grid = OccupancyGrid.from_world(world, route_spec.resolution_m, route_spec.margin_m)
        waypoints, times = _filtered_with_times(mission, raw)
    if len(waypoints) < 2 or np.allclose(waypoints[0], waypoints[-1]) and len(waypoints) == 2 and times is None:
        raise ConfigError(src, "route", "the route has no length after filtering", "give at least two distinct waypoints, or fixed segment times for a hover")
    trajectory, waypoints, repairs = _fit(mission, waypoints, times, grid, path)
    if grid is not None:
        _check_vertical_legs(src, grid, waypoints, planned=route is not None)
    _check_excitation(mission, trajectory)
    return FlightPlan(trajectory, waypoints, world, route, grid, repairs, time.perf_counter() - started)


def _check_excitation(mission: Mission, trajectory: Trajectory) -> None:
    """An identification step must be over before the vehicle lands, and a climb step stay in the volume."""
    excitation = mission.excitation
    if excitation is None:
        return
    duration_s = trajectory.duration_s
    end = duration_s + mission.hold_s
    if excitation.kind == "climb_step":
        # The lifted (or lowered) reference must stay inside the flight volume and 0.2 m off its floor.
        z_low, z_high = mission.vehicle.flight_volume_m[4], mission.vehicle.flight_volume_m[5]
        for t in np.linspace(excitation.start_s, min(excitation.end_s, end), 20):
            z = trajectory.sample(min(t, duration_s)).position_m[2]
            if not z_low + 0.2 <= z + excitation.amplitude <= z_high:
                raise ConfigError(str(mission.source), "excitation.amplitude_m",
                                  f"lifts the reference to z = {z + excitation.amplitude:.2f} m at {t:.1f} s, outside "
                                  f"{z_low + 0.2:g}..{z_high:g} m (the flight volume, 0.2 m off its floor)",
                                  "use a smaller step, or step where the mission flies higher")
    if excitation.end_s > end:
        raise ConfigError(str(mission.source), "excitation.start_s",
                          f"the step ends at {excitation.end_s:g} s of the mission, after it lands at {end:g} s "
                          f"(trajectory {duration_s:g} s + hold_s {mission.hold_s:g} s)",
                          f"start it by {end - (excitation.end_s - excitation.start_s):g} s or raise hold_s")


# A finer grid than this takes more memory and time than a flight is worth (about 0.3 GB to search).
_MAX_GRID_CELLS = 10_000_000


def _check_grid_size(src: str, world: World, resolution_m: float) -> None:
    """Refuse a resolution that would build an occupancy grid too large to search."""
    extents = np.array(world.bounds_m[1::2]) - np.array(world.bounds_m[0::2])
    cells = float(np.prod(np.ceil(extents / resolution_m)))
    if cells > _MAX_GRID_CELLS:
        finest = float((np.prod(extents) / _MAX_GRID_CELLS) ** (1.0 / 3.0))
        raise ConfigError(src, "route.resolution_m",
                          f"{resolution_m:g} m makes a grid of {cells:.3g} cells over world '{world.name}' "
                          f"(at most {_MAX_GRID_CELLS:.0e})", f"use a resolution of at least {finest:.3f} m")


# Longer than this is no flight to plan in one go; checking it against the grid every 5 ms
# would also take more memory than the machine has.
_MAX_DURATION_S = 3600.0


def _check_duration(mission: Mission, duration_s: float) -> None:
    """Refuse timing that makes the trajectory last longer than :data:`_MAX_DURATION_S`."""
    if duration_s <= _MAX_DURATION_S:
        return
    spec = mission.trajectory
    field = ("trajectory.segment_times_s" if spec.segment_times_s is not None else
             "trajectory.segment_time_s" if spec.segment_time_s is not None else
             "trajectory.allocation" if spec.allocation == "limits" else "trajectory.speed_m_s")
    fix = ("raise the vehicle's limits.max_speed_m_s" if field == "trajectory.allocation"
           else "fly faster or split the route into several missions")
    raise ConfigError(str(mission.source), field, f"the trajectory would last {duration_s:.3g} s "
                      f"(at most {_MAX_DURATION_S:g} s)", fix)


def _located(src: str, exc: PlanningError) -> PlanningError:
    """A planner's refusal with the mission file and the route field it concerns, and a fix."""
    text = str(exc)
    if text.startswith("waypoint "):
        field = f"route.waypoints[{text.split()[1]}]"
    elif text.startswith("the segment from waypoint "):
        field = f"route.waypoints[{text.split()[4]}]"
    elif text.startswith("start"):
        field = "route.start"
    else:
        field = "route.goal"
    if "; move" not in text and "; try" not in text:
        text += ("; move the point, lower route.margin_m or use a finer route.resolution_m"
                 if field != "route.goal" or text.startswith("goal") else
                 "; move the goal or the start, or lower route.margin_m")
    return PlanningError(f"{src}: {field}: {text}")


def _check_vertical_legs(src: str, grid: OccupancyGrid, waypoints: NDArray[np.float64], *, planned: bool) -> None:
    """The vehicle climbs from the floor to the first waypoint and sinks from the last one:
    those columns must be clear too (from the margin above the floor, which is a wall)."""
    tolerance = grid.move_tolerance_m(26)
    floor = grid.origin_m[2] + grid.margin_m + tolerance
    for which, point in (("take-off", waypoints[0]), ("landing", waypoints[-1])):
        bottom = np.array([point[0], point[1], min(point[2], floor)])
        if not grid.segment_is_free(bottom, point, tolerance_m=tolerance):
            x, y, z = (float(v) for v in point)
            field = ("route.start" if which == "take-off" else "route.goal") if planned else \
                f"route.waypoints[{0 if which == 'take-off' else len(waypoints) - 1}]"
            raise PlanningError(f"{src}: {field}: the {which} column below ({x:.3f}, {y:.3f}, {z:.3f}) m is blocked: "
                                f"the vehicle climbs and lands vertically there; move the "
                                f"{'start' if which == 'take-off' else 'goal'} over free floor")


def _filtered_with_times(mission: Mission, raw: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    spec = mission.trajectory
    times_raw: NDArray[np.float64] | None = None
    if spec.segment_times_s is not None:
        times_raw = np.asarray(spec.segment_times_s, dtype=float)
    elif spec.segment_time_s is not None:
        times_raw = np.full(len(raw) - 1, spec.segment_time_s)
    method = mission.filter.method
    if method == "seed":
        keep = seed_filter_indices(raw, mission.filter.epsilon)
    elif method == "chord":
        keep = chord_filter_indices(raw, mission.filter.tolerance_m)
    else:
        keep = np.arange(len(raw))
    points = raw[keep]
    if times_raw is not None:
        # Times belong to the written segments: merged segments add up theirs.
        cumulative = np.concatenate([[0.0], np.cumsum(times_raw)])
        return points, np.diff(cumulative[keep])
    return remove_duplicates(points), None


def _times(mission: Mission, waypoints: NDArray[np.float64], fixed: NDArray[np.float64] | None) -> NDArray[np.float64]:
    if fixed is not None:
        return fixed
    spec = mission.trajectory
    if spec.allocation == "limits":
        return segment_times_for_vehicle(waypoints, mission.vehicle)
    assert spec.speed_m_s is not None
    # A short floor: a densely sampled curve has many short segments (the seed's helix).
    return segment_times_from_speed(waypoints, spec.speed_m_s, min_segment_s=0.1)


def _fit(mission: Mission, waypoints: NDArray[np.float64], fixed: NDArray[np.float64] | None,
         grid: OccupancyGrid | None, path: NDArray[np.float64]) -> tuple[Trajectory, NDArray[np.float64], int]:
    spec = mission.trajectory
    src = str(mission.source)
    repairs = 0
    for _ in range(_REPAIR_ROUNDS + 1):
        times = _times(mission, waypoints, fixed if repairs == 0 else None)
        _check_duration(mission, float(np.sum(times)))
        try:
            trajectory = fit_to_vehicle(spec.kind, waypoints, times, mission.vehicle, spec.time_scaling,
                                        0.0 if spec.yaw_rad is None else spec.yaw_rad)
        except InfeasibleTrajectory as exc:
            raise InfeasibleTrajectory(f"{src}: trajectory: {exc}") from exc
        except ValueError as exc:
            raise ConfigError(src, "trajectory", str(exc), "check the waypoints and times") from exc
        if grid is None:
            return trajectory, waypoints, repairs
        t = np.arange(0.0, trajectory.duration_s + _CHECK_STEP_S, _CHECK_STEP_S)
        hit = first_collision(grid, t, trajectory.evaluate(t, 0))
        if hit is None:
            return trajectory, waypoints, repairs
        segment = int(np.searchsorted(trajectory.knots_s, hit.time_s, side="right") - 1)
        segment = min(max(segment, 0), len(waypoints) - 2)
        inserted = _path_point_between(path, waypoints[segment], waypoints[segment + 1])
        if inserted is None:
            raise PlanningError(f"{src}: trajectory.kind: the {spec.kind} trajectory cuts into an obstacle and cannot be repaired: "
                                f"{hit.describe(grid.margin_m)}; try kind quintic or more waypoints")
        waypoints = np.insert(waypoints, segment + 1, inserted, axis=0)
        repairs += 1
    raise PlanningError(f"{src}: trajectory.kind: the {spec.kind} trajectory still cuts into an obstacle after {repairs} "
                        "repairs; try kind quintic or more waypoints")


def _path_point_between(path: NDArray[np.float64], a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64] | None:
    """The path point halfway (by arc length) between the path points nearest to ``a`` and ``b``.

    For an explicit route (``path`` = the waypoints themselves), the chord midpoint,
    which pulls a cubic or min-snap curve back towards the straight segment.
    """
    ia = int(np.argmin(np.linalg.norm(path - a, axis=1)))
    ib = int(np.argmin(np.linalg.norm(path - b, axis=1)))
    if ib - ia >= 2:
        seg = np.linalg.norm(np.diff(path[ia : ib + 1], axis=0), axis=1)
        arc = np.concatenate([[0.0], np.cumsum(seg)])
        middle: NDArray[np.float64] = path[ia + int(np.searchsorted(arc, arc[-1] / 2.0))]
        return middle
    if math.dist(a, b) < 1e-6:
        return None
    return (a + b) / 2.0
