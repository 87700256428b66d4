"""Occupancy grids: a world's configuration space for a spherical vehicle, voxelised.

Frame and units: ENU world frame, z up, metres.  Voxel ``(i, j, k)`` covers
``origin + [i, i+1) * resolution`` (likewise for j, k) and is represented by its
centre ``origin + (i + 0.5) * resolution``; ``origin`` is the minimum corner of
the world bounds.

A voxel is *occupied* when its centre lies closer than ``margin_m`` to any block
(a spherical safety margin, the configuration space of a ball of radius
``margin_m``), or, with ``inflate_bounds`` (the default), closer than
``margin_m`` to a face of the world bounds; centres outside the bounds are always
occupied.  The grid is built with array operations per block, and is exact with
respect to the boxes rather than dilated voxel by voxel.

Why segment checks are exact geometry rather than voxel lookups: a straight
move between two free voxel centres a distance ``L`` apart can come no closer
to a block than ``sqrt(margin^2 - (L/2)^2)`` (both ends are at least ``margin``
from every point of the block, so the segment's nearest point to it is at least
that far).  For 26-connected moves ``L = sqrt(3) * resolution``; the gap to
``margin`` is :meth:`OccupancyGrid.move_tolerance_m`.  Checking segments and
trajectory samples against the boxes with that same tolerance accepts every
move the planner can make and nothing that comes closer, whatever the
resolution, which a sampled voxel lookup cannot promise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flight.planning.world import Extents, World

__all__ = ["OccupancyGrid", "segment_box_distance_m"]

_SLACK_M = 1e-9  # floating-point allowance on clearance comparisons, m


@dataclass(frozen=True, slots=True, eq=False)
class OccupancyGrid:
    """A boolean voxel grid of the inflated world, with exact geometric queries.

    Build one with :meth:`from_world`.

    Attributes
    ----------
    occupied:
        ``(nx, ny, nz)`` read-only C-ordered bool array; True where a vehicle
        centre may not be.
    origin_m:
        ``(3,)`` minimum corner of the bounds (corner of voxel ``(0, 0, 0)``), m.
    resolution_m:
        Voxel edge, m (cubic voxels).
    margin_m:
        Safety margin (vehicle radius plus allowance), m.
    bounds_m:
        The world bounds, m.
    blocks_m:
        ``(K, 6)`` un-inflated block extents, m, kept for exact checks.
    inflate_bounds:
        Whether the bounds' faces are walls inflated by the margin too.
    """

    occupied: NDArray[np.bool_]
    origin_m: NDArray[np.float64]
    resolution_m: float
    margin_m: float
    bounds_m: Extents
    blocks_m: NDArray[np.float64]
    inflate_bounds: bool = True

    @classmethod
    def from_world(
        cls, world: World, resolution_m: float = 0.1, margin_m: float = 0.2, *, inflate_bounds: bool = True
    ) -> OccupancyGrid:
        """Voxelise ``world`` at ``resolution_m`` with obstacles inflated by ``margin_m`` (both m).

        Memory is one byte per voxel; time is one small array operation per block
        (proportional to the voxels within ``margin_m`` of it), plus the walls.
        """
        if not (math.isfinite(resolution_m) and resolution_m > 0):
            raise ValueError(f"resolution_m must be a positive number of metres, got {resolution_m}")
        if not (math.isfinite(margin_m) and margin_m >= 0):
            raise ValueError(f"margin_m must be a non-negative number of metres, got {margin_m}")
        lo = np.array(world.bounds_m[0::2], dtype=float)
        hi = np.array(world.bounds_m[1::2], dtype=float)
        # A tiny allowance so that 6.0 m / 0.1 m gives 60 voxels, not 61.
        shape = tuple(max(1, math.ceil((h - low) / resolution_m - 1e-9)) for low, h in zip(lo, hi))
        centres = [lo[a] + (np.arange(shape[a]) + 0.5) * resolution_m for a in range(3)]
        occupied = np.zeros(shape, dtype=bool)
        inset = margin_m if inflate_bounds else 0.0
        for axis in range(3):
            c = centres[axis]
            outside = (c < lo[axis] + inset) | (c > hi[axis] - inset)
            index: list[slice | NDArray[np.bool_]] = [slice(None)] * 3
            index[axis] = outside
            occupied[tuple(index)] = True
        blocks = world.blocks_array()
        m2 = margin_m * margin_m
        for box in blocks:
            slices = []
            gaps = []
            for axis in range(3):
                c = centres[axis]
                b0, b1 = box[2 * axis], box[2 * axis + 1]
                first = int(np.searchsorted(c, b0 - margin_m, side="left"))
                last = int(np.searchsorted(c, b1 + margin_m, side="right"))
                slices.append(slice(first, last))
                seg = c[first:last]
                gaps.append(np.maximum(np.maximum(b0 - seg, 0.0), seg - b1))
            if any(g.size == 0 for g in gaps):
                continue
            d2 = gaps[0][:, None, None] ** 2 + gaps[1][None, :, None] ** 2 + gaps[2][None, None, :] ** 2
            # Occupied when strictly closer than the margin; with no margin, when inside the box.
            occupied[tuple(slices)] |= (d2 < m2) | (d2 == 0.0)
        occupied.flags.writeable = False
        blocks.flags.writeable = False
        lo.flags.writeable = False
        return cls(occupied, lo, float(resolution_m), float(margin_m), world.bounds_m, blocks, inflate_bounds)

    @property
    def shape(self) -> tuple[int, int, int]:
        """Voxel counts ``(nx, ny, nz)``."""
        nx, ny, nz = self.occupied.shape
        return (nx, ny, nz)

    @property
    def size(self) -> int:
        """Number of voxels."""
        return int(self.occupied.size)

    def index_of(self, points_m: ArrayLike) -> NDArray[np.intp]:
        """Voxel index ``(i, j, k)`` containing each point; ``(..., 3)`` in, ``(..., 3)`` out.

        Points on the upper bound face map into the last voxel; points outside the
        bounds give indices outside ``[0, shape)`` (see :meth:`contains_index`).
        """
        p = np.asarray(points_m, dtype=float)
        idx = np.floor((p - self.origin_m) / self.resolution_m).astype(np.intp)
        hi = np.array(self.bounds_m[1::2])
        last = np.array(self.shape) - 1
        # Division can round a point at (or an ulp below) the upper face up to ``shape``.
        return np.where((p <= hi) & (idx > last), last, idx)

    def center_of(self, index: ArrayLike) -> NDArray[np.float64]:
        """World position (m) of the centre of each voxel index; ``(..., 3)`` in and out."""
        return self.origin_m + (np.asarray(index, dtype=float) + 0.5) * self.resolution_m

    def contains_index(self, index: ArrayLike) -> NDArray[np.bool_]:
        """Whether each ``(..., 3)`` index lies inside the grid; shape ``(...)``."""
        idx = np.asarray(index)
        inside: NDArray[np.bool_] = np.all((idx >= 0) & (idx < np.array(self.shape)), axis=-1)
        return inside

    def is_occupied_index(self, index: ArrayLike) -> NDArray[np.bool_]:
        """Occupancy of each ``(..., 3)`` index; indices outside the grid count as occupied."""
        idx = np.asarray(index, dtype=np.intp)
        inside = self.contains_index(idx)
        safe = np.where(inside[..., None], idx, 0)
        return np.where(inside, self.occupied[safe[..., 0], safe[..., 1], safe[..., 2]], True)

    def flat_index(self, index: ArrayLike) -> NDArray[np.intp]:
        """C-order flat index of each ``(..., 3)`` voxel index."""
        idx = np.asarray(index, dtype=np.intp)
        _, ny, nz = self.shape
        return (idx[..., 0] * ny + idx[..., 1]) * nz + idx[..., 2]

    def unflatten(self, flat: ArrayLike) -> NDArray[np.intp]:
        """Voxel indices ``(..., 3)`` of C-order flat indices ``(...)``."""
        return np.stack(np.unravel_index(np.asarray(flat, dtype=np.intp), self.shape), axis=-1)

    def move_tolerance_m(self, connectivity: int = 26) -> float:
        """How much closer than the margin a planner move may come to a block, m.

        ``margin - sqrt(margin^2 - (L/2)^2)`` for the longest move ``L`` of the
        connectivity (``sqrt(3)`` voxels for 26, one voxel for 6); 0.0197 m at
        0.1 m resolution and 0.2 m margin, 26-connected.  When the margin is
        smaller than ``L/2`` the bound is the whole margin.
        """
        longest = {6: 1.0, 26: math.sqrt(3.0)}[connectivity] * self.resolution_m
        m = self.margin_m
        return m - math.sqrt(max(m * m - 0.25 * longest * longest, 0.0))

    def wall_clearance_m(self, points_m: ArrayLike) -> NDArray[np.float64]:
        """Distance (m) from each point to the nearest bounds face, negative outside the bounds.

        Without ``inflate_bounds`` the walls only matter outside, so inside points give ``inf``.
        """
        p = np.asarray(points_m, dtype=float)
        lo = self.origin_m
        hi = np.array(self.bounds_m[1::2])
        inner: NDArray[np.float64] = np.min(np.minimum(p - lo, hi - p), axis=-1)
        if self.inflate_bounds:
            return inner
        result: NDArray[np.float64] = np.where(inner < 0.0, inner, np.inf).astype(np.float64)
        return result

    def block_distances_m(self, points_m: ArrayLike) -> NDArray[np.float64]:
        """``(M, K)`` distance (m) from each of ``(M, 3)`` points to each block (0 inside)."""
        p = np.atleast_2d(np.asarray(points_m, dtype=float))
        b = self.blocks_m
        gap = np.maximum(np.maximum(b[None, :, 0::2] - p[:, None, :], 0.0), p[:, None, :] - b[None, :, 1::2])
        result: NDArray[np.float64] = np.sqrt(np.sum(gap * gap, axis=-1)).astype(np.float64)
        return result

    def clearance_m(self, points_m: ArrayLike) -> NDArray[np.float64]:
        """Exact distance (m) from each of ``(M, 3)`` points to the nearest block or wall; ``(M,)``.

        Compare with ``margin_m``: a vehicle centre is safe where this is at least
        the margin.  Work is chunked so memory stays near 64k point-block pairs.
        """
        p = np.atleast_2d(np.asarray(points_m, dtype=float))
        out = self.wall_clearance_m(p).astype(float)
        k = self.blocks_m.shape[0]
        if k:
            chunk = max(1, 65536 // k)
            for start in range(0, p.shape[0], chunk):
                d = self.block_distances_m(p[start : start + chunk]).min(axis=1)
                out[start : start + chunk] = np.minimum(out[start : start + chunk], d)
        return out

    def segment_clearance_m(self, a_m: ArrayLike, b_m: ArrayLike, *, horizon_m: float = math.inf) -> float:
        """Exact smallest distance (m) from the segment ``a``-``b`` (each ``(3,)``, m) to any block or wall.

        Blocks whose inflated-by-``horizon_m`` box misses the segment's bounding box
        are skipped, so the answer is exact when it is below ``horizon_m`` and
        otherwise only known to be at least that.
        """
        a = np.asarray(a_m, dtype=float)
        b = np.asarray(b_m, dtype=float)
        walls = float(np.min(self.wall_clearance_m(np.stack([a, b]))))
        boxes = self.blocks_m
        if boxes.shape[0] and math.isfinite(horizon_m):
            lo = np.minimum(a, b) - horizon_m
            hi = np.maximum(a, b) + horizon_m
            near = np.all((boxes[:, 0::2] <= hi) & (boxes[:, 1::2] >= lo), axis=1)
            boxes = boxes[near]
        if boxes.shape[0] == 0:
            return min(walls, horizon_m)
        return min(walls, float(np.min(segment_box_distance_m(a, b, boxes))))

    def segment_is_free(self, a_m: ArrayLike, b_m: ArrayLike, *, tolerance_m: float | None = None) -> bool:
        """Whether the straight segment ``a``-``b`` (m) keeps the margin, less ``tolerance_m``, from every obstacle.

        ``tolerance_m`` defaults to :meth:`move_tolerance_m` for 26-connected
        moves, the closest approach any planner move between free voxel centres may
        make, so that every planned move is accepted and nothing closer is.
        """
        tol = self.move_tolerance_m(26) if tolerance_m is None else tolerance_m
        need = self.margin_m - tol - _SLACK_M
        return self.segment_clearance_m(a_m, b_m, horizon_m=max(need, 0.0) + self.resolution_m) >= need

    def points_are_free(self, points_m: ArrayLike, *, tolerance_m: float = 0.0) -> NDArray[np.bool_]:
        """Whether each of ``(M, 3)`` points keeps ``margin_m - tolerance_m`` from every obstacle; ``(M,)``."""
        return self.clearance_m(points_m) >= self.margin_m - tolerance_m - _SLACK_M

    def nearest_block(self, point_m: ArrayLike) -> tuple[int, float]:
        """Index into ``blocks_m`` of the block nearest a ``(3,)`` point and its distance (m); ``(-1, inf)`` if none."""
        if self.blocks_m.shape[0] == 0:
            return -1, math.inf
        d = self.block_distances_m(point_m)[0]
        i = int(np.argmin(d))
        return i, float(d[i])


def segment_box_distance_m(a_m: ArrayLike, b_m: ArrayLike, boxes_m: ArrayLike) -> NDArray[np.float64]:
    """Exact distance (m) from the segment ``a``-``b`` (``(3,)`` each) to each of ``(K, 6)`` boxes; ``(K,)``.

    The squared distance from ``a + t (b - a)`` to a box is convex and piecewise
    quadratic in ``t``, with pieces joined where a coordinate crosses a face
    plane.  Its minimum is at a piece end or at a piece's stationary point, so
    evaluating those (at most 15 per box) is exact, and vectorises over boxes.
    """
    a = np.asarray(a_m, dtype=float)
    d = np.asarray(b_m, dtype=float) - a
    boxes = np.atleast_2d(np.asarray(boxes_m, dtype=float))
    lo = boxes[:, 0::2]
    hi = boxes[:, 1::2]
    k = boxes.shape[0]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        t_planes = np.concatenate([(lo - a) / d, (hi - a) / d], axis=1)
    t_planes = np.clip(np.nan_to_num(t_planes, nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0)
    ends = np.sort(np.concatenate([np.zeros((k, 1)), np.ones((k, 1)), t_planes], axis=1), axis=1)
    mids = 0.5 * (ends[:, :-1] + ends[:, 1:])
    p = a + mids[..., None] * d
    below = p < lo[:, None, :]
    above = p > hi[:, None, :]
    active = below | above
    target = np.where(below, lo[:, None, :], hi[:, None, :])
    num = np.sum(np.where(active, d * (target - a), 0.0), axis=-1)
    den = np.sum(np.where(active, d * d, 0.0), axis=-1)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        t_star = np.where(den > 0.0, num / den, mids)
    t_star = np.clip(t_star, ends[:, :-1], ends[:, 1:])
    t_all = np.concatenate([ends, t_star], axis=1)
    q = a + t_all[..., None] * d
    gap = np.maximum(np.maximum(lo[:, None, :] - q, 0.0), q - hi[:, None, :])
    result: NDArray[np.float64] = np.sqrt(np.min(np.sum(gap * gap, axis=-1), axis=1)).astype(np.float64)
    return result
