"""Graph search on an occupancy grid: Dijkstra and A*, from an exact start point to an exact goal point.

:func:`plan_route` goes from a world to flyable waypoints; :func:`check_waypoints_free`
(defined in :mod:`flight.planning.simplify`) is re-exported here beside it.

Frame and units: ENU world frame, z up, metres.

The graph is the grid's free voxels, each joined to its 26 neighbours (or 6)
with Euclidean edge costs (1, sqrt 2, sqrt 3 voxels), plus the two end legs:
the real start point joins the voxel that contains it and the voxel that
contains the goal joins the real goal point, each by a straight segment.  A
path is therefore ``[start, voxel centres..., goal]`` and its cost includes
both end legs (when both points lie in one voxel, it is just ``[start, goal]``).

A*'s heuristic is the exact obstacle-free distance on the lattice: the 3-D
octile distance ``a + (sqrt2 - 1) b + (sqrt3 - sqrt2) c`` for sorted offsets
``a >= b >= c`` (Manhattan for 6-connected).  It is a metric of the lattice, so
it is consistent, and it is exact in open space, which is what keeps A* from
expanding the whole box of equally short lattice paths.  Ties between equal
``f = g + h`` go to the node nearer the goal by ranking on ``g + (1 + 1e-10) h``
(without it A* expands every node of that box).  The scale makes the returned
cost at most ``1 + 1e-10`` times the optimum, below the round-off of summing
the edge costs, so A* and Dijkstra return the same cost to float precision.
Dijkstra is the same search with ``h = 0``; both return the same optimal cost.

The search itself is a numba kernel (:mod:`flight.planning.kernels`): pure Python cannot
meet the planning benchmark's targets; the first call in a process compiles or loads the
cached kernel, see :func:`~flight.planning.kernels.compile_kernels`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flight.errors import PlanningError
from flight.planning.kernels import (
    PLANNERS,
    compile_kernels,
    lattice_offsets,
    no_clock,
    search_voxels,
)
from flight.planning.occupancy import OccupancyGrid
from flight.planning.simplify import check_waypoints_free, simplify_path
from flight.planning.world import World

__all__ = ["PlanResult", "RouteResult", "astar", "check_waypoints_free", "dijkstra", "plan", "plan_route"]


@dataclass(frozen=True, slots=True, eq=False)
class PlanResult:
    """A planned path.

    Attributes
    ----------
    path_m:
        ``(N, 3)`` ENU points, m: the exact start, the centres of the voxels
        passed through, the exact goal (repeated points dropped).
    cost_m:
        Length of ``path_m``, m, end legs included.
    voxel_path:
        ``(N_v, 3)`` voxel indices from the start's voxel to the goal's.
    voxel_cost_m:
        Length between the start and goal voxel centres along ``voxel_path``, m.
    nodes_expanded:
        Voxels taken off the open set.
    planning_time_s:
        Wall time of the search and path extraction, s (no compilation, no grid build).
    planner:
        ``"astar"`` or ``"dijkstra"``.
    connectivity:
        26 or 6.
    """

    path_m: NDArray[np.float64]
    cost_m: float
    voxel_path: NDArray[np.int64]
    voxel_cost_m: float
    nodes_expanded: int
    planning_time_s: float
    planner: str
    connectivity: int


def _fmt(p: NDArray[np.float64]) -> str:
    return "(" + ", ".join(f"{v:.3f}" for v in p) + ") m"


def _endpoint_voxel(grid: OccupancyGrid, point: NDArray[np.float64], which: str) -> NDArray[np.intp]:
    """The voxel a start/goal point joins; raises PlanningError saying which point and where."""
    lo = grid.origin_m
    hi = np.array(grid.bounds_m[1::2])
    if point.shape != (3,) or not np.all(np.isfinite(point)):
        raise PlanningError(f"{which} must be three finite numbers (x, y, z in m), got {point!r}")
    if np.any(point < lo) or np.any(point > hi):
        axis = int(np.argmax(np.maximum(lo - point, point - hi)))
        name = "xyz"[axis]
        raise PlanningError(
            f"{which} {_fmt(point)} is outside the world bounds: {name} must be within "
            f"[{lo[axis]:.3f}, {hi[axis]:.3f}] m"
        )
    margin = grid.margin_m
    wall = float(grid.wall_clearance_m(point))
    if wall < margin:
        axis = int(np.argmin(np.minimum(point - lo, hi - point)))
        raise PlanningError(
            f"{which} {_fmt(point)} is {wall:.3f} m from the world's {'xyz'[axis]} bound, inside the "
            f"{margin:.3f} m safety margin; move it at least {margin:.3f} m inside the bounds"
        )
    block, dist = grid.nearest_block(point)
    if dist < margin:
        extents = ", ".join(f"{v:g}" for v in grid.blocks_m[block])
        raise PlanningError(
            f"{which} {_fmt(point)} is inside the {margin:.3f} m safety margin of block {block} "
            f"[{extents}] ({dist:.3f} m from it); move it at least {margin - dist:.3f} m further away"
        )
    index = grid.index_of(point)
    if grid.is_occupied_index(index):
        raise PlanningError(
            f"{which} {_fmt(point)} keeps the {margin:.3f} m margin, but its voxel {tuple(int(v) for v in index)} "
            f"(centre {_fmt(grid.center_of(index))}) does not at {grid.resolution_m:.3f} m resolution; "
            "move the point a voxel away from the nearest obstacle or use a finer resolution"
        )
    return index


def plan(grid: OccupancyGrid, start_m: ArrayLike, goal_m: ArrayLike, *,
         planner: str = "astar", connectivity: int = 26, clock: Callable[[], float] = no_clock) -> PlanResult:
    """Shortest collision-free path on ``grid`` from the exact ``start_m`` to the exact ``goal_m`` (``(3,)``, m).

    ``clock`` (seconds, e.g. ``time.perf_counter``) times the search for
    ``planning_time_s``; without one that is 0.

    Raises
    ------
    PlanningError
        The start or goal is outside the bounds, inside an inflated obstacle (or
        its voxel is), or the goal cannot be reached; the message says which point
        and where.
    ValueError
        Unknown planner or connectivity.
    """
    if planner not in PLANNERS:
        raise ValueError(f"planner must be one of {', '.join(PLANNERS)}, got {planner!r}")
    lattice_offsets(connectivity)  # validates
    start = np.asarray(start_m, dtype=float).reshape(-1)
    goal = np.asarray(goal_m, dtype=float).reshape(-1)
    s_idx = _endpoint_voxel(grid, start, "start")
    g_idx = _endpoint_voxel(grid, goal, "goal")
    compile_kernels()
    res = grid.resolution_m
    t0 = clock()
    if np.array_equal(s_idx, g_idx):
        # One free voxel holds both: the straight segment is shortest, and as safe as any move
        # (both ends keep the margin and it is shorter than the voxel's diagonal).
        path = np.vstack([start, goal])[: 1 if np.array_equal(start, goal) else 2]
        return PlanResult(path, float(np.linalg.norm(goal - start)), s_idx[None].astype(np.int64), 0.0, 0,
                          clock() - t0, planner, connectivity)
    start_leg = float(np.linalg.norm(grid.center_of(s_idx) - start)) / res
    voxels, cost_voxels, expanded = search_voxels(
        grid.occupied, s_idx, g_idx, planner=planner, connectivity=connectivity, start_cost_voxels=start_leg
    )
    if voxels is None:
        elapsed = clock() - t0
        raise PlanningError(
            f"no collision-free path from start {_fmt(start)} to goal {_fmt(goal)} at {res:.3f} m resolution and "
            f"{grid.margin_m:.3f} m margin ({connectivity}-connected): the goal's voxel {tuple(int(v) for v in g_idx)} "
            f"is not connected to the start's; all {expanded} free voxels reachable from the start were searched"
            f"{f' in {elapsed:.3f} s' if elapsed > 0 else ''}. Move the goal or lower the margin"
        )
    points = np.vstack([start, grid.center_of(voxels), goal])
    keep = np.ones(len(points), dtype=bool)
    keep[1:] = np.linalg.norm(np.diff(points, axis=0), axis=1) > 1e-12
    path = points[keep]
    elapsed = clock() - t0
    cost = float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1)))
    return PlanResult(
        path_m=path, cost_m=cost, voxel_path=voxels, voxel_cost_m=(cost_voxels - start_leg) * res,
        nodes_expanded=expanded, planning_time_s=elapsed, planner=planner, connectivity=connectivity,
    )


def astar(grid: OccupancyGrid, start_m: ArrayLike, goal_m: ArrayLike, *, connectivity: int = 26,
          clock: Callable[[], float] = no_clock) -> PlanResult:
    """A* search; see :func:`plan`."""
    return plan(grid, start_m, goal_m, planner="astar", connectivity=connectivity, clock=clock)


def dijkstra(grid: OccupancyGrid, start_m: ArrayLike, goal_m: ArrayLike, *, connectivity: int = 26,
             clock: Callable[[], float] = no_clock) -> PlanResult:
    """Dijkstra search (A* with a zero heuristic); see :func:`plan`."""
    return plan(grid, start_m, goal_m, planner="dijkstra", connectivity=connectivity, clock=clock)


@dataclass(frozen=True, slots=True, eq=False)
class RouteResult:
    """A planned route: the grid it was planned on, the raw plan and flyable waypoints.

    Attributes
    ----------
    grid:
        The occupancy grid built from the world.
    plan:
        The optimal grid path.
    waypoints_m:
        ``(W, 3)`` line-of-sight simplified waypoints, m, from the exact start to
        the exact goal; every straight segment between consecutive waypoints keeps
        ``margin - grid.move_tolerance_m(connectivity)`` from every block and wall.
    grid_build_time_s:
        Time spent building the grid, s.
    """

    grid: OccupancyGrid
    plan: PlanResult
    waypoints_m: NDArray[np.float64]
    grid_build_time_s: float

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready mapping (plain lists and numbers): ``cost_m``, ``path`` and ``waypoints``
        (lists of ``[x, y, z]`` in m), ``nodes_expanded``, ``planning_time_s``, and the planning settings.

        The CLI adds ``trajectory_duration_s`` once a trajectory exists, then ``json.dumps`` it.
        """
        return {
            "cost_m": self.plan.cost_m,
            "path": self.plan.path_m.tolist(),
            "waypoints": self.waypoints_m.tolist(),
            "nodes_expanded": self.plan.nodes_expanded,
            "planning_time_s": self.plan.planning_time_s,
            "grid_build_time_s": self.grid_build_time_s,
            "planner": self.plan.planner,
            "connectivity": self.plan.connectivity,
            "resolution_m": self.grid.resolution_m,
            "margin_m": self.grid.margin_m,
            "grid_shape": list(self.grid.shape),
        }


def plan_route(world: World, start_m: ArrayLike, goal_m: ArrayLike, *, planner: str = "astar",
               resolution_m: float = 0.1, margin_m: float = 0.2, connectivity: int = 26,
               clock: Callable[[], float] = no_clock) -> RouteResult:
    """Grid, optimal path and simplified waypoints from ``start_m`` to ``goal_m`` (``(3,)`` ENU, m) in ``world``.

    ``clock`` times the grid build and the search (see :func:`plan`).

    Raises
    ------
    PlanningError
        As :func:`plan`.
    """
    t0 = clock()
    grid = OccupancyGrid.from_world(world, resolution_m, margin_m)
    built = clock() - t0
    result = plan(grid, start_m, goal_m, planner=planner, connectivity=connectivity, clock=clock)
    waypoints = simplify_path(grid, result.path_m, tolerance_m=grid.move_tolerance_m(connectivity))
    return RouteResult(grid=grid, plan=result, waypoints_m=waypoints, grid_build_time_s=built)
