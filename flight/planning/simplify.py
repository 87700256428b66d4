"""From a grid path to flyable waypoints; checks for waypoint lists and for the trajectory flown through them.

Frame and units: ENU world frame, z up, metres; times in seconds.

Both checks are exact geometry against the grid's blocks and walls (see
:mod:`flight.planning.occupancy` for why): a segment or a sample is *free* when it keeps
``margin - tolerance`` from every block and wall.  The default tolerance is
:meth:`~flight.planning.occupancy.OccupancyGrid.move_tolerance_m`, the closest any
26-connected planner move can come, so the planner's own moves always pass and
the simplified path is held to the same standard as the path it replaces.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flight.errors import PlanningError
from flight.planning.occupancy import OccupancyGrid, segment_box_distance_m
from flight.planning.world import World

__all__ = ["TrajectoryCollision", "check_waypoints_free", "first_collision", "simplify_path"]


def simplify_path(grid: OccupancyGrid, path_m: ArrayLike, *, tolerance_m: float | None = None) -> NDArray[np.float64]:
    """Line-of-sight simplification: keep only the points needed for every straight segment to stay free.

    From each kept point, walk forward along ``path_m`` (``(N, 3)``, m) while the
    straight segment to the next point is free, keep the last point it reached,
    and repeat.  The first and last points are always kept; the result is
    ``(W, 3)`` with ``2 <= W <= N`` (or the single point of a one-point path).

    If some segment of ``path_m`` itself is not free, it is kept as it is: this
    function never makes a path worse than its input, and cannot make it better.
    """
    path = np.asarray(path_m, dtype=float)
    if path.ndim != 2 or path.shape[1] != 3:
        raise ValueError(f"path_m must be (N, 3), got shape {path.shape}")
    n = len(path)
    if n <= 2:
        return path.copy()
    tol = grid.move_tolerance_m(26) if tolerance_m is None else tolerance_m
    kept = [0]
    anchor = 0
    while anchor < n - 1:
        reach = anchor + 1
        while reach + 1 < n and grid.segment_is_free(path[anchor], path[reach + 1], tolerance_m=tol):
            reach += 1
        kept.append(reach)
        anchor = reach
    return path[kept]


@dataclass(frozen=True, slots=True)
class TrajectoryCollision:
    """The first trajectory sample that comes too close to an obstacle.

    Attributes
    ----------
    time_s:
        Time of the sample, s.
    position_m:
        ``(3,)`` ENU position of the sample, m.
    clearance_m:
        Its distance to the nearest block or wall, m (below the margin).
    sample_index:
        Index into the sampled arrays.
    """

    time_s: float
    position_m: tuple[float, float, float]
    clearance_m: float
    sample_index: int

    def describe(self, margin_m: float) -> str:
        """A one-line human description, naming the time, the point and the shortfall."""
        x, y, z = self.position_m
        return (
            f"at t = {self.time_s:.3f} s the trajectory passes ({x:.3f}, {y:.3f}, {z:.3f}) m, "
            f"{self.clearance_m:.3f} m from an obstacle, inside the {margin_m:.3f} m safety margin"
        )


def first_collision(grid: OccupancyGrid, times_s: ArrayLike, positions_m: ArrayLike, *,
                    tolerance_m: float | None = None) -> TrajectoryCollision | None:
    """The earliest sample closer than ``margin - tolerance_m`` to a block or wall, or ``None``.

    ``times_s`` is ``(M,)`` and ``positions_m`` is ``(M, 3)``, for example
    ``trajectory.evaluate(times_s, 0)``.  Only the samples are checked: with a
    spacing of ``s`` metres between samples, the curve between two of them can
    come up to ``s / 2`` closer than the samples show, so sample at least as finely
    as the tolerance you are willing to lose (1 cm at 3 m/s is a 300 Hz sampling).
    """
    t = np.asarray(times_s, dtype=float).reshape(-1)
    p = np.asarray(positions_m, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] != t.shape[0]:
        raise ValueError(f"positions_m must be (M, 3) with M = len(times_s) = {t.shape[0]}, got {p.shape}")
    if t.shape[0] == 0:
        return None
    tol = grid.move_tolerance_m(26) if tolerance_m is None else tolerance_m
    clearance = grid.clearance_m(p)
    bad = np.flatnonzero(clearance < grid.margin_m - tol - 1e-9)
    if bad.size == 0:
        return None
    i = int(bad[0])
    return TrajectoryCollision(float(t[i]), (float(p[i, 0]), float(p[i, 1]), float(p[i, 2])), float(clearance[i]), i)


def _fmt(p: NDArray[np.float64]) -> str:
    return "(" + ", ".join(f"{v:.3f}" for v in p) + ") m"


def check_waypoints_free(world: World, waypoints_m: ArrayLike, margin_m: float, *,
                         check_segments: bool = False, tolerance_m: float = 0.0) -> None:
    """Refuse a waypoint list that puts the vehicle out of bounds or inside an inflated block.

    ``waypoints_m`` is ``(W, 3)`` ENU, m.  Each waypoint must lie within the world
    bounds and at least ``margin_m`` (m) from every block.  With
    ``check_segments``, every straight segment between consecutive waypoints must
    also keep ``margin_m - tolerance_m`` from every block (``tolerance_m`` =
    ``grid.move_tolerance_m()`` accepts a :func:`plan_route` result).

    Raises
    ------
    PlanningError
        Naming the first offending waypoint (or segment) by index and position.
    """
    points = np.atleast_2d(np.asarray(waypoints_m, dtype=float))
    if points.ndim != 2 or points.shape[1] != 3 or not np.all(np.isfinite(points)):
        raise PlanningError(f"waypoints must be an (N, 3) array of finite x, y, z in m, got shape {points.shape}")
    inside = world.contains(points)
    boxes = world.blocks_array()
    for i, p in enumerate(points):
        if not inside[i]:
            raise PlanningError(f"waypoint {i} {_fmt(p)} is outside the bounds of world '{world.name}' {list(world.bounds_m)}")
        if boxes.shape[0]:
            dist = np.sqrt(np.sum(np.maximum(np.maximum(boxes[:, 0::2] - p, 0.0), p - boxes[:, 1::2]) ** 2, axis=1))
            block = int(np.argmin(dist))
            if dist[block] < margin_m:
                raise PlanningError(
                    f"waypoint {i} {_fmt(p)} is inside the {margin_m:.3f} m safety margin of block {block} "
                    f"{list(world.blocks[block].extents_m)} ({dist[block]:.3f} m from it)"
                )
    if check_segments and boxes.shape[0]:
        for i in range(len(points) - 1):
            dist = segment_box_distance_m(points[i], points[i + 1], boxes)
            block = int(np.argmin(dist))
            if dist[block] < margin_m - tolerance_m - 1e-9:
                raise PlanningError(
                    f"the segment from waypoint {i} {_fmt(points[i])} to waypoint {i + 1} {_fmt(points[i + 1])} "
                    f"passes {dist[block]:.3f} m from block {block} {list(world.blocks[block].extents_m)}, "
                    f"inside the {margin_m:.3f} m safety margin"
                )
