"""The compiled search on a voxel grid: the A*/Dijkstra kernel and its heap, path tracing, the lattice.

Numba (``@njit(cache=True)``) over flat C-order voxel indices with an indexed binary heap
(decrease-key, so the heap never holds stale entries), float64 g-costs, an int32 heap position
per voxel and a uint8 parent direction: 13 bytes per voxel (14 with the grid) plus the open set.
:mod:`flight.planning.search` is the planner built on it (exact end points, errors, routes).
"""

from __future__ import annotations

import math
import mmap
from collections.abc import Callable
from typing import Any

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["PLANNERS", "compile_kernels", "lattice_offsets", "no_clock", "search_voxels"]


PLANNERS = ("astar", "dijkstra")
"""Planner names accepted by :func:`flight.planning.search.plan` and :func:`~flight.planning.search.plan_route`."""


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
