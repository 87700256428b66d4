"""Planning benchmark: our numba Dijkstra and A* against scikit-image MCP_Geometric and textbook heapq A*.

Run ``python benchmarks/bench_planning.py`` (not part of the tests; about a minute
on two cores).  Every world is a box ``nx * ny * nz`` voxels at 0.1 m filled
with random blocks until about 15 % of the voxels are occupied after inflating
them by a 0.2 m margin (bounds are not inflated here, so the corners are
reachable).  Each query runs from the free voxel nearest one corner to the free
voxel nearest the opposite corner, 26-connected, and every planner searches
the same boolean grid.  All figures come from this run; ratios are
``reference time / our time``.

The textbook heapq A* (tuple nodes, dict g-costs, Euclidean heuristic) and
heapq Dijkstra run only on the small worlds: extrapolated, they would take
minutes on the larger ones.  MCP is timed from construction through
``find_costs`` and ``traceback`` (it searches outward until the goal is settled).
"""

from __future__ import annotations

import heapq
import itertools
import json
import math
import os
import subprocess
import sys
import tempfile
import time

import numpy as np
from skimage.graph import MCP_Geometric

from flight.planning.kernels import compile_kernels, search_voxels
from flight.planning.occupancy import OccupancyGrid
from flight.planning.search import plan
from flight.planning.world import Block, World

RESOLUTION_M = 0.1
MARGIN_M = 0.2
OCCUPIED_FRACTION = 0.15
SIZES = [(50, 50, 25), (100, 100, 50), (200, 200, 100), (320, 320, 100)]
HEAPQ_ASTAR_MAX_VOXELS = 600_000
HEAPQ_DIJKSTRA_MAX_VOXELS = 600_000


def random_world(shape: tuple[int, int, int], rng: np.random.Generator) -> World:
    """Random blocks, as many as make about OCCUPIED_FRACTION of the inflated grid occupied."""
    size_m = np.array(shape) * RESOLUTION_M
    sides_lo, sides_hi = 0.2, 1.0
    mean_side = 0.5 * (sides_lo + sides_hi)
    r = MARGIN_M
    # Mean volume of a box inflated by a ball (Steiner formula), then Poisson overlap.
    inflated = mean_side**3 + 6 * r * mean_side**2 + 3 * math.pi * r * r * mean_side + 4 / 3 * math.pi * r**3
    count = int(-math.log(1 - OCCUPIED_FRACTION) * float(np.prod(size_m)) / inflated)
    centre = rng.uniform(0.0, size_m, (count, 3))
    half = rng.uniform(sides_lo, sides_hi, (count, 3)) / 2
    lo, hi = centre - half, centre + half
    blocks = tuple(Block((a[0], b[0], a[1], b[1], a[2], b[2])) for a, b in zip(lo, hi, strict=True))
    return World((0.0, size_m[0], 0.0, size_m[1], 0.0, size_m[2]), blocks, name=f"random {shape}")


def corner_voxels(occ: np.ndarray) -> tuple[tuple[int, int, int], tuple[int, int, int]]:
    """The free voxels nearest the (0, 0, 0) and the opposite corner."""
    n = np.array(occ.shape)
    sub = 12
    free = np.argwhere(~occ[:sub, :sub, :sub])
    start = free[np.argmin(free.sum(axis=1))]
    free = np.argwhere(~occ[-sub:, -sub:, -sub:])
    goal = free[np.argmax(free.sum(axis=1))] + n - sub
    return tuple(int(v) for v in start), tuple(int(v) for v in goal)  # type: ignore[return-value]


def octile(a: tuple[int, int, int], b: tuple[int, int, int]) -> float:
    """Our heuristic, in Python: the obstacle-free 26-lattice distance."""
    x, y, z = sorted((abs(a[0] - b[0]), abs(a[1] - b[1]), abs(a[2] - b[2])), reverse=True)
    return x + (math.sqrt(2) - 1) * y + (math.sqrt(3) - math.sqrt(2)) * z


def textbook_search(grid: list, start: tuple[int, int, int], goal: tuple[int, int, int],
                    use_heuristic: bool, heuristic=math.dist) -> tuple[float, int]:  # type: ignore[no-untyped-def]
    """A* (or Dijkstra) as in a textbook on a nested-list grid: heapq of (f, tie, node), dict g-costs,
    Euclidean heuristic.  Converting the grid to lists is not timed.

    With ``heuristic=octile`` (scaled by 1 + 1e-10 to break ties, as ours) it is our algorithm in pure
    Python, which separates what the heuristic buys from what compilation buys.
    """
    nx, ny, nz = len(grid), len(grid[0]), len(grid[0][0])
    moves = [(d, math.sqrt(d[0] ** 2 + d[1] ** 2 + d[2] ** 2))
             for d in itertools.product((-1, 0, 1), repeat=3) if d != (0, 0, 0)]
    g = {start: 0.0}
    closed = set()
    tie = itertools.count()
    scale = 1.0 + 1e-10 if heuristic is octile else 1.0
    heap = [(scale * heuristic(start, goal) if use_heuristic else 0.0, next(tie), start)]
    expanded = 0
    while heap:
        _, _, node = heapq.heappop(heap)
        if node in closed:
            continue
        closed.add(node)
        expanded += 1
        if node == goal:
            return g[node], expanded
        i, j, k = node
        for (di, dj, dk), cost in moves:
            a, b, c = i + di, j + dj, k + dk
            if not (0 <= a < nx and 0 <= b < ny and 0 <= c < nz) or grid[a][b][c]:
                continue
            nb = (a, b, c)
            new_g = g[node] + cost
            if nb not in closed and new_g < g.get(nb, math.inf):
                g[nb] = new_g
                h = scale * heuristic(nb, goal) if use_heuristic else 0.0
                heapq.heappush(heap, (new_g + h, next(tie), nb))
    return math.inf, expanded


def mcp_search(occ: np.ndarray, start: tuple[int, int, int], goal: tuple[int, int, int]) -> float:
    mcp = MCP_Geometric(np.where(occ, np.inf, 1.0), fully_connected=True)
    cumulative, _ = mcp.find_costs([start], [goal])
    mcp.traceback(goal)
    return float(cumulative[goal])


def timed(fn, repeats: int):  # type: ignore[no-untyped-def]
    best = math.inf
    result = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = fn()
        best = min(best, time.perf_counter() - t0)
    return best, result


def measure_jit() -> tuple[float, float]:
    """Cold compile time (empty numba cache) and cached load time, each in a fresh interpreter."""
    code = "import time; t=time.perf_counter(); from flight.planning.search import compile_kernels; print(compile_kernels())"
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        cold = float(subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                                    check=True).stdout)
        warm = float(subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                                    check=True).stdout)
    return cold, warm


def _status_kib(field: str) -> int:
    with open("/proc/self/status", encoding="ascii") as status:
        for line in status:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    raise RuntimeError(f"no {field} in /proc/self/status")


def _reset_peak_rss() -> int:
    """Reset the kernel's peak-RSS mark (Linux clear_refs 5) and return the current RSS, KiB."""
    with open("/proc/self/clear_refs", "w", encoding="ascii") as refs:
        refs.write("5")
    return _status_kib("VmRSS")


def end_to_end(shape: tuple[int, int, int], planner: str, walled: bool = False) -> dict[str, float]:
    """In this (fresh) process: grid build + search on a random world, with peak-memory growth per voxel.

    ``walled`` adds a full wall across the middle of x with one 1 m window in the far (+y, +z) corner,
    so the straight line is blocked and the heuristic misleads A* as much as a plausible map can.
    """
    world = random_world(shape, np.random.default_rng(2026))
    if walled:
        x, y, z = (np.array(shape) * RESOLUTION_M).tolist()
        wall = [(0.5 * x - 0.1, 0.5 * x + 0.1, 0.0, y, 0.0, z - 1.5), (0.5 * x - 0.1, 0.5 * x + 0.1, 0.0, y - 1.5, 0.0, z),
                (0.5 * x - 0.1, 0.5 * x + 0.1, 0.0, y, z - 0.5, z), (0.5 * x - 0.1, 0.5 * x + 0.1, y - 0.5, y, 0.0, z)]
        world = World(world.bounds_m, world.blocks + tuple(Block(w) for w in wall), name="walled")
    compile_kernels()
    base_kib = _reset_peak_rss()
    t0 = time.perf_counter()
    grid = OccupancyGrid.from_world(world, RESOLUTION_M, MARGIN_M, inflate_bounds=False)
    built = time.perf_counter() - t0
    start, goal = corner_voxels(grid.occupied)
    result = plan(grid, grid.center_of(start), grid.center_of(goal), planner=planner, clock=time.perf_counter)
    total = time.perf_counter() - t0
    peak_kib = _status_kib("VmHWM")
    return {"voxels": grid.size, "build_s": built, "search_s": result.planning_time_s, "total_s": total,
            "expanded": result.nodes_expanded, "bytes_per_voxel": (peak_kib - base_kib) * 1024 / grid.size,
            "occupied": float(grid.occupied.mean())}


def run_end_to_end(shape: tuple[int, int, int], planner: str, walled: bool = False) -> dict[str, float]:
    code = (f"import json, sys; sys.path.insert(0, {os.path.dirname(__file__)!r}); import bench_planning as b; "
            f"print(json.dumps(b.end_to_end({shape!r}, {planner!r}, {walled!r})))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])  # type: ignore[no-any-return]


def bench_row(shape: tuple[int, int, int], same_algorithm: list[str]) -> str:
    """One table row: every planner on the same grid and query; appends the pure-Python comparison."""
    world = random_world(shape, np.random.default_rng(2026))
    t_build, grid = timed(lambda w=world: OccupancyGrid.from_world(w, RESOLUTION_M, MARGIN_M,
                                                                     inflate_bounds=False), 1)
    occ = grid.occupied
    start, goal = corner_voxels(occ)
    repeats = 3 if occ.size <= 5_000_000 else 1
    t_a, (_, c_a, n_a) = timed(lambda: search_voxels(occ, start, goal, planner="astar"), repeats)
    t_d, (_, c_d, n_d) = timed(lambda: search_voxels(occ, start, goal, planner="dijkstra"), repeats)
    t_m, c_m = timed(lambda: mcp_search(occ, start, goal), 1)
    costs = [c_a, c_d, c_m]
    nested = occ.tolist() if occ.size <= max(HEAPQ_ASTAR_MAX_VOXELS, HEAPQ_DIJKSTRA_MAX_VOXELS) else []
    if occ.size <= HEAPQ_ASTAR_MAX_VOXELS:
        t_h, (c_h, n_h) = timed(lambda: textbook_search(nested, start, goal, True), 1)
        costs.append(c_h)
        t_ho, (c_ho, n_ho) = timed(lambda: textbook_search(nested, start, goal, True, octile), 1)
        costs.append(c_ho)
        same_algorithm.append(f"  {occ.size:10d} voxels: heapq A* with our heuristic {t_ho:.4f} s, {n_ho} nodes"
                              f" (ours {n_a}): ours is {t_ho / t_a:.0f}x faster")
        heapq_a = f"{t_h:9.3f} {n_h:8d} {t_h / t_a:8.0f}"
    else:
        heapq_a = f"{'skipped':>9} {'':>8} {'':>8}"
    if occ.size <= HEAPQ_DIJKSTRA_MAX_VOXELS:
        t_hd, (c_hd, _) = timed(lambda: textbook_search(nested, start, goal, False), 1)
        costs.append(c_hd)
        heapq_d = f"{t_hd:10.2f} {t_hd / t_d:7.0f}"
    else:
        heapq_d = f"{'skipped':>10} {'':>7}"
    agree = "equal" if np.allclose(costs, c_a, rtol=1e-9, atol=0) else f"DIFFER {costs}"
    return (f"{occ.size:10d} {occ.mean():5.3f} {t_build:8.3f} | {t_a:8.4f} {n_a:9d} | {t_d:7.3f} {n_d:9d} |"
            f" {t_m:7.3f} {t_m / t_a:7.0f} {t_m / t_d:7.2f} | {heapq_a} | {heapq_d} | {agree}"
            f" ({c_a * RESOLUTION_M:.3f} m)")


def main() -> None:
    t_all = time.perf_counter()
    cold, warm = measure_jit()
    print(f"numba JIT: cold compile {cold:.2f} s, load from cache {warm:.3f} s (never inside planning times)\n")
    compile_kernels()
    header = (f"{'voxels':>10} {'occ':>5} {'build s':>8} | {'A* s':>8} {'A* nodes':>9} | {'Dij s':>7} {'Dij nodes':>9} |"
              f" {'MCP s':>7} {'MCP/A*':>7} {'MCP/Dij':>7} | {'heapqA* s':>9} {'nodes':>8} {'hqA*/A*':>8} |"
              f" {'heapqDij s':>10} {'hqD/Dij':>7} | costs")
    print(header)
    print("-" * len(header))
    same_algorithm: list[str] = []
    for shape in SIZES:
        print(bench_row(shape, same_algorithm), flush=True)
    print("\nSame algorithm (lattice heuristic, tie-break), pure Python heapq vs numba:")
    print("\n".join(same_algorithm))
    print("\nEnd to end in a fresh process (grid build + plan(), exact start/goal; memory = peak RSS growth):")
    for planner, walled in (("astar", False), ("dijkstra", False), ("astar", True)):
        r = run_end_to_end(SIZES[-1], planner, walled)
        label = planner + (" walled" if walled else "")
        print(f"  {label:14s} {int(r['voxels']):,} voxels ({r['occupied']:.3f} occupied): build {r['build_s']:.3f} s + "
              f"search {r['search_s']:.3f} s = {r['total_s']:.3f} s, {int(r['expanded']):,} nodes, "
              f"{r['bytes_per_voxel']:.1f} bytes/voxel")
    print(f"\nwhole benchmark: {time.perf_counter() - t_all:.0f} s")


if __name__ == "__main__":
    main()
