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

The search runs in a numba kernel (``@njit(cache=True)``) over flat C-order
voxel indices with an indexed binary heap (decrease-key, so the heap never holds
stale entries), float64 g-costs, an int32 heap position per voxel and a uint8
parent direction: 13 bytes per voxel (14 with the grid) plus the open set.  Pure Python cannot
meet the issue's targets; the first call in a process compiles or loads the
cached kernel, see :func:`compile_kernels`.
"""

from __future__ import annotations

import math
import mmap
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from flight.errors import PlanningError
from flight.planning.occupancy import OccupancyGrid
from flight.planning.simplify import check_waypoints_free, simplify_path
from flight.planning.world import World

__all__ = [
    "PLANNERS",
    "PlanResult",
    "RouteResult",
    "astar",
    "check_waypoints_free",
    "compile_kernels",
    "dijkstra",
    "lattice_offsets",
    "no_clock",
    "plan",
    "plan_route",
    "search_voxels",
]

PLANNERS = ("astar", "dijkstra")
"""Planner names accepted by :func:`plan` and :func:`plan_route`."""

_TIE_BREAK = 1.0 + 1e-10  # heuristic scale: among equal f, the node nearer the goal pops first
_HEURISTIC = {("dijkstra", 26): 0, ("dijkstra", 6): 0, ("astar", 26): 1, ("astar", 6): 2}


def lattice_offsets(connectivity: int) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Neighbour offsets ``(D, 3)`` (voxels) and their Euclidean lengths ``(D,)`` (voxels), D = 26 or 6."""
    if connectivity == 26:
        steps = np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1) if (i, j, k) != (0, 0, 0)])
    elif connectivity == 6:
        steps = np.array([(-1, 0, 0), (1, 0, 0), (0, -1, 0), (0, 1, 0), (0, 0, -1), (0, 0, 1)])
    else:
        raise ValueError(f"connectivity must be 26 or 6, got {connectivity}")
    return steps.astype(np.int64), np.sqrt(np.sum(steps * steps, axis=1)).astype(np.float64)


@numba.njit(cache=True, inline="always")
def _heuristic(i: int, j: int, k: int, gi: int, gj: int, gk: int, kind: int) -> float:
    if kind == 0:
        return 0.0
    a = abs(i - gi)
    b = abs(j - gj)
    c = abs(k - gk)
    if kind == 2:
        return float(a + b + c)
    if a < b:
        a, b = b, a
    if b < c:
        b, c = c, b
    if a < b:
        a, b = b, a
    return a + 0.41421356237309515 * b + 0.31783724519578205 * c


@numba.njit(cache=True, inline="always")
def _sift_up(nodes: Any, keys: Any, pos: Any, i: int) -> None:
    node = nodes[i]
    key = keys[i]
    while i > 0:
        parent = (i - 1) >> 1
        if keys[parent] <= key:
            break
        nodes[i] = nodes[parent]
        keys[i] = keys[parent]
        pos[nodes[i]] = i + 1
        i = parent
    nodes[i] = node
    keys[i] = key
    pos[node] = i + 1


@numba.njit(cache=True, inline="always")
def _sift_down(nodes: Any, keys: Any, pos: Any, size: int) -> None:
    i = 0
    node = nodes[0]
    key = keys[0]
    while True:
        child = 2 * i + 1
        if child >= size:
            break
        if child + 1 < size and keys[child + 1] < keys[child]:
            child += 1
        if keys[child] >= key:
            break
        nodes[i] = nodes[child]
        keys[i] = keys[child]
        pos[nodes[i]] = i + 1
        i = child
    nodes[i] = node
    keys[i] = key
    pos[node] = i + 1


@numba.njit(cache=True, nogil=True)
def _search_kernel(occupied: Any, nx: int, ny: int, nz: int, start: int, goal: int, start_g: float,
                   steps: Any, step_cost: Any, kind: int, g: Any, parent: Any, pos: Any) -> tuple[int, bool]:
    """Best-first search; fills ``g`` (voxels), ``parent`` (direction) and ``pos``.

    ``pos`` must arrive zeroed: 0 unseen, -1 closed, ``k + 1`` at heap slot ``k``.
    """
    nyz = ny * nz
    n_dir = steps.shape[0]
    offset = np.empty(n_dir, dtype=np.int64)
    for d in range(n_dir):
        offset[d] = (steps[d, 0] * ny + steps[d, 1]) * nz + steps[d, 2]
    gi = goal // nyz
    gj = (goal // nz) % ny
    gk = goal % nz
    capacity = 4096
    nodes = np.empty(capacity, dtype=np.int32)
    keys = np.empty(capacity, dtype=np.float64)
    si = start // nyz
    g[start] = start_g
    parent[start] = 255
    nodes[0] = start
    keys[0] = start_g + _TIE_BREAK * _heuristic(si, (start // nz) % ny, start % nz, gi, gj, gk, kind)
    pos[start] = 1
    size = 1
    expanded = 0
    while size > 0:
        n = nodes[0]
        size -= 1
        if size > 0:
            nodes[0] = nodes[size]
            keys[0] = keys[size]
            _sift_down(nodes, keys, pos, size)
        pos[n] = -1
        expanded += 1
        if n == goal:
            return expanded, True
        i = n // nyz
        j = (n // nz) % ny
        k = n % nz
        gn = g[n]
        for d in range(n_dir):
            ii = i + steps[d, 0]
            jj = j + steps[d, 1]
            kk = k + steps[d, 2]
            if ii < 0 or ii >= nx or jj < 0 or jj >= ny or kk < 0 or kk >= nz:
                continue
            m = n + offset[d]
            if occupied[m]:
                continue
            p = pos[m]
            if p == -1:
                continue
            ng = gn + step_cost[d]
            if p == 0:
                if size == capacity:
                    capacity *= 2
                    grown_nodes = np.empty(capacity, dtype=np.int32)
                    grown_keys = np.empty(capacity, dtype=np.float64)
                    grown_nodes[:size] = nodes[:size]
                    grown_keys[:size] = keys[:size]
                    nodes = grown_nodes
                    keys = grown_keys
                g[m] = ng
                parent[m] = d
                nodes[size] = m
                keys[size] = ng + _TIE_BREAK * _heuristic(ii, jj, kk, gi, gj, gk, kind)
                size += 1
                _sift_up(nodes, keys, pos, size - 1)
            elif ng < g[m]:
                g[m] = ng
                parent[m] = d
                keys[p - 1] = ng + _TIE_BREAK * _heuristic(ii, jj, kk, gi, gj, gk, kind)
                _sift_up(nodes, keys, pos, p - 1)
    return expanded, False


@numba.njit(cache=True)
def _trace_kernel(parent: Any, goal: int, ny: int, nz: int, steps: Any) -> Any:
    """Flat voxel indices from the start to ``goal`` by following parent directions."""
    n_dir = steps.shape[0]
    offset = np.empty(n_dir, dtype=np.int64)
    for d in range(n_dir):
        offset[d] = (steps[d, 0] * ny + steps[d, 1]) * nz + steps[d, 2]
    count = 1
    n = goal
    while parent[n] != 255:
        n -= offset[parent[n]]
        count += 1
    out = np.empty(count, dtype=np.int64)
    n = goal
    for c in range(count - 1, -1, -1):
        out[c] = n
        if c:
            n -= offset[parent[n]]
    return out


def no_clock() -> float:
    """The clock of a search nobody times: always 0 (the core reads no clock of its own)."""
    return 0.0


def compile_kernels(clock: Callable[[], float] = no_clock) -> float:
    """Compile (or load from numba's on-disk cache) the search kernels; returns the seconds it took on ``clock``.

    :func:`plan` calls it before starting its clock, so ``planning_time_s``
    never includes compilation.
    """
    t0 = clock()
    if not _search_kernel.signatures or not _trace_kernel.signatures:
        steps, cost = lattice_offsets(6)
        occ = np.zeros(2, dtype=np.bool_)
        occ.flags.writeable = False  # search_voxels always passes a read-only view
        g = np.empty(2)
        parent = np.empty(2, dtype=np.uint8)
        pos = np.zeros(2, dtype=np.int32)
        _search_kernel(occ, 1, 1, 2, 0, 1, 0.0, steps, cost, 1, g, parent, pos)
        _trace_kernel(parent, 1, 1, 2, steps)
    return clock() - t0


def _lazy_zeros(n: int, dtype: type[np.generic]) -> NDArray[Any]:
    """A zeroed array of ``n`` items whose pages the OS supplies only when touched.

    Why not ``np.empty``/``np.zeros``: numpy asks Linux for transparent huge pages
    on large arrays, and a search touches a thin tube of a big grid, so the OS
    zeroes (and may compact memory for) 2 MB pages for every few voxels visited,
    which measured 0.3 s on the first 10-million-voxel search in a process against
    0.01 s with ordinary pages.  An anonymous mmap is zeroed, lazy and not
    advised for huge pages.
    """
    nbytes = max(1, n * np.dtype(dtype).itemsize)
    return np.frombuffer(mmap.mmap(-1, nbytes), dtype=dtype, count=n)


def search_voxels(occupied: NDArray[np.bool_], start_index: ArrayLike, goal_index: ArrayLike, *,
                  planner: str = "astar", connectivity: int = 26,
                  start_cost_voxels: float = 0.0) -> tuple[NDArray[np.int64] | None, float, int]:
    """Search a bare ``(nx, ny, nz)`` bool grid from one free voxel index to another.

    Returns ``(path, cost_voxels, nodes_expanded)``: ``path`` is ``(N, 3)`` voxel
    indices from start to goal (``None`` when unreachable) and ``cost_voxels`` the
    path length in voxel edges plus ``start_cost_voxels`` (``inf`` when unreachable).
    """
    if (planner, connectivity) not in _HEURISTIC:
        raise ValueError(f"planner must be one of {PLANNERS} and connectivity 26 or 6, got {planner!r}, {connectivity}")
    occ = np.ascontiguousarray(occupied, dtype=np.bool_)
    nx, ny, nz = occ.shape
    start = int(np.ravel_multi_index(tuple(np.asarray(start_index, dtype=np.intp)), occ.shape))
    goal = int(np.ravel_multi_index(tuple(np.asarray(goal_index, dtype=np.intp)), occ.shape))
    steps, cost = lattice_offsets(connectivity)
    # Only ``pos`` needs initialising (to zero): g and parent are read only where pos says seen.
    g = _lazy_zeros(occ.size, np.float64)
    parent = _lazy_zeros(occ.size, np.uint8)
    pos = _lazy_zeros(occ.size, np.int32)
    flat_occ = occ.reshape(-1).view()
    # One numba signature for every caller: grids are read-only, so make every view read-only.
    flat_occ.flags.writeable = False
    expanded, found = _search_kernel(flat_occ, nx, ny, nz, start, goal, float(start_cost_voxels),
                                     steps, cost, _HEURISTIC[(planner, connectivity)], g, parent, pos)
    if not found:
        return None, math.inf, int(expanded)
    flat = _trace_kernel(parent, goal, ny, nz, steps)
    return np.stack(np.unravel_index(flat, occ.shape), axis=-1).astype(np.int64), float(g[goal]), int(expanded)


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
