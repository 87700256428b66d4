"""Tests for flight.planning.search: optimality against independent references, agreement, safety, errors."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse
import scipy.sparse.csgraph
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from skimage.graph import MCP_Geometric

from flight.errors import PlanningError
from flight.files import load_world
from flight.planning.kernels import lattice_offsets, search_voxels
from flight.planning.occupancy import OccupancyGrid
from flight.planning.search import astar, dijkstra, plan, plan_route
from flight.planning.simplify import check_waypoints_free
from flight.planning.world import Block, World
from tests.box_geometry import min_distance_to_boxes


def random_occupancy(rng: np.random.Generator, shape: tuple[int, int, int], fraction: float) -> np.ndarray:
    """Random boxes of voxels until about ``fraction`` of the grid is occupied; corners kept free."""
    occ = np.zeros(shape, dtype=bool)
    while occ.mean() < fraction:
        lo = rng.integers(0, shape)
        size = rng.integers(1, np.maximum(2, np.array(shape) // 4))
        occ[lo[0] : lo[0] + size[0], lo[1] : lo[1] + size[1], lo[2] : lo[2] + size[2]] = True
    occ[0, 0, 0] = occ[-1, -1, -1] = False
    return occ


def csgraph_distances(occ: np.ndarray, start: tuple[int, ...], connectivity: int) -> np.ndarray:
    """Shortest voxel-to-voxel distances from ``start`` with scipy's Dijkstra on an explicitly built lattice graph."""
    steps, lengths = lattice_offsets(connectivity)
    index = np.arange(occ.size).reshape(occ.shape)
    rows, cols, weights = [], [], []
    for step, length in zip(steps, lengths):
        if tuple(step) <= (0, 0, 0):
            continue
        src = tuple(slice(max(0, -s), n - max(0, s)) for n, s in zip(occ.shape, step))
        dst = tuple(slice(max(0, s), n - max(0, -s)) for n, s in zip(occ.shape, step))
        ok = ~occ[src] & ~occ[dst]
        rows.append(index[src][ok])
        cols.append(index[dst][ok])
        weights.append(np.full(int(ok.sum()), length))
    graph = scipy.sparse.coo_matrix(
        (np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))), shape=(occ.size, occ.size)
    ).tocsr()
    s = int(np.ravel_multi_index(start, occ.shape))
    return scipy.sparse.csgraph.dijkstra(graph, directed=False, indices=s).reshape(occ.shape)


@pytest.mark.parametrize("connectivity", [26, 6])
@pytest.mark.parametrize("planner", ["astar", "dijkstra"])
def test_that_voxel_costs_equal_scipy_csgraph_dijkstra_to_many_goals(planner: str, connectivity: int) -> None:
    # Fixture: 40 random free goals, some walled off, on a grid a third full of random boxes.
    rng = np.random.default_rng(11)
    occ = random_occupancy(rng, (24, 20, 12), 0.33)
    occ[15:20, 10:15, 4:9] = True  # a sealed pocket: its inside is unreachable
    occ[16:19, 11:14, 5:8] = False
    reference = csgraph_distances(occ, (0, 0, 0), connectivity)
    free = np.argwhere(~occ)
    goals = np.vstack([free[rng.choice(len(free), 40, replace=False)], [[17, 12, 6]]])

    # Test
    costs = np.array([search_voxels(occ, (0, 0, 0), g, planner=planner, connectivity=connectivity)[1] for g in goals])

    # Assert
    expected = reference[tuple(goals.T)]
    assert np.isinf(expected).any() and np.isfinite(expected).sum() > 20
    assert np.array_equal(np.isinf(costs), np.isinf(expected))
    finite = np.isfinite(expected)
    np.testing.assert_allclose(costs[finite], expected[finite], rtol=1e-9)
    straight = np.linalg.norm(goals[finite], axis=1)
    assert np.any(expected[finite] > straight * 1.05)  # obstacles do force detours


@pytest.mark.parametrize("connectivity", [26, 6])
def test_that_voxel_costs_equal_scikit_image_mcp_geometric_on_a_15_percent_grid(connectivity: int) -> None:
    # Fixture
    occ = random_occupancy(np.random.default_rng(5), (60, 60, 30), 0.15)
    goal = (59, 59, 29)
    mcp = MCP_Geometric(np.where(occ, np.inf, 1.0), fully_connected=connectivity == 26)
    cumulative, _ = mcp.find_costs([(0, 0, 0)], [goal])

    # Test
    _, a_cost, a_expanded = search_voxels(occ, (0, 0, 0), goal, planner="astar", connectivity=connectivity)
    _, d_cost, d_expanded = search_voxels(occ, (0, 0, 0), goal, planner="dijkstra", connectivity=connectivity)

    # Assert
    assert a_cost == pytest.approx(float(cumulative[goal]), rel=1e-12)
    assert d_cost == pytest.approx(float(cumulative[goal]), rel=1e-12)
    assert a_expanded < d_expanded


def test_that_the_path_is_a_chain_of_lattice_moves_whose_length_is_the_cost() -> None:
    # Fixture
    occ = random_occupancy(np.random.default_rng(2), (30, 30, 15), 0.2)

    # Test
    path, cost, _ = search_voxels(occ, (0, 0, 0), (29, 29, 14))

    # Assert
    assert path is not None
    steps = np.diff(path, axis=0)
    assert np.all(np.abs(steps).max(axis=1) == 1)
    assert not occ[tuple(path.T)].any()
    assert float(np.linalg.norm(steps, axis=1).sum()) == pytest.approx(cost, rel=1e-12)


def test_that_six_connected_paths_move_along_one_axis_at_a_time_and_cost_no_less() -> None:
    # Fixture
    grid = OccupancyGrid.from_world(World.empty((0.0, 2.0, 0.0, 2.0, 0.0, 1.0)), 0.1, 0.2)
    start, goal = [0.35, 0.35, 0.35], [1.65, 1.25, 0.65]

    # Test
    six = plan(grid, start, goal, connectivity=6)
    full = plan(grid, start, goal, connectivity=26)

    # Assert
    assert np.all(np.abs(np.diff(six.voxel_path, axis=0)).sum(axis=1) == 1)
    assert six.voxel_cost_m == pytest.approx(0.1 * (13 + 9 + 3))
    assert full.cost_m < six.cost_m


def test_that_the_path_runs_from_the_exact_start_to_the_exact_goal_and_costs_its_length() -> None:
    # Fixture
    world = World((0.0, 3.0, 0.0, 2.0, 0.0, 1.5), (Block((1.4, 1.6, 0.0, 1.4, 0.0, 1.5)),))
    grid = OccupancyGrid.from_world(world, 0.1, 0.2)
    start, goal = np.array([0.433, 0.517, 0.71]), np.array([2.61, 0.288, 0.902])

    # Test
    result = astar(grid, start, goal, clock=time.perf_counter)

    # Assert
    assert np.array_equal(result.path_m[0], start) and np.array_equal(result.path_m[-1], goal)
    length = float(np.linalg.norm(np.diff(result.path_m, axis=0), axis=1).sum())
    assert result.cost_m == pytest.approx(length, rel=1e-12)
    legs = np.linalg.norm(result.path_m[1] - start) + np.linalg.norm(result.path_m[-2] - goal)
    assert result.cost_m == pytest.approx(result.voxel_cost_m + legs, rel=1e-9)
    assert result.cost_m > 2.6  # it has to go round the wall, not through it
    assert result.planning_time_s > 0 and result.nodes_expanded > 0


@pytest.mark.parametrize("planner", ["astar", "dijkstra"])
def test_that_a_start_and_goal_in_one_voxel_are_joined_directly(planner: str) -> None:
    # Fixture
    grid = OccupancyGrid.from_world(World.empty((0.0, 2.0, 0.0, 2.0, 0.0, 1.0)), 0.1, 0.2)
    start, goal = np.array([1.01, 1.02, 0.51]), np.array([1.08, 1.07, 0.58])

    # Test
    result = plan(grid, start, goal, planner=planner)
    same = plan(grid, start, start, planner=planner)

    # Assert
    assert result.path_m.tolist() == [start.tolist(), goal.tolist()]
    assert result.cost_m == pytest.approx(float(np.linalg.norm(goal - start)))
    assert same.path_m.tolist() == [start.tolist()] and same.cost_m == 0.0


def chord_tolerance_m(resolution_m: float, margin_m: float) -> float:
    """Why this tolerance: both ends of a move are free voxel centres, each at least ``margin`` from every
    point q of a box; on a segment of length L, the nearest point to q is then at least
    ``sqrt(margin^2 - (L/2)^2)`` from it.  The longest 26-move is ``sqrt(3) * resolution``.
    Sampling every 1 mm can only overstate the distance, by at most 0.5 mm.
    """
    return margin_m - math.sqrt(max(margin_m**2 - 0.75 * resolution_m**2, 0.0))


@pytest.mark.parametrize("planner", ["astar", "dijkstra"])
def test_that_paths_keep_the_margin_from_the_boxes_themselves(planner: str) -> None:
    # Fixture
    world = World(
        (0.0, 3.0, 0.0, 3.0, 0.0, 1.5),
        (Block((0.9, 1.1, 0.0, 2.2, 0.0, 1.5)), Block((1.9, 2.1, 0.8, 3.0, 0.0, 1.5)), Block((1.3, 1.6, 1.3, 1.7, 0.3, 0.9))),
    )
    grid = OccupancyGrid.from_world(world, 0.1, 0.2)

    # Test
    result = plan(grid, [0.4, 0.4, 0.7], [2.6, 2.6, 0.7], planner=planner)

    # Assert
    clearance = min_distance_to_boxes(result.path_m, world.blocks_array())
    assert clearance >= 0.2 - chord_tolerance_m(0.1, 0.2) - 1e-9
    assert clearance < 0.2 + 0.1  # the optimal path hugs the inflated corners


def test_that_astar_expands_fewer_nodes_than_dijkstra_for_the_same_cost() -> None:
    # Fixture
    grid = OccupancyGrid.from_world(World.empty((0.0, 4.0, 0.0, 4.0, 0.0, 2.0)), 0.1, 0.2)

    # Test
    a = astar(grid, [0.3, 0.3, 0.3], [3.7, 3.5, 1.7])
    d = dijkstra(grid, [0.3, 0.3, 0.3], [3.7, 3.5, 1.7])

    # Assert: in open space the lattice heuristic is exact, so A* walks straight to the goal.
    assert a.cost_m == pytest.approx(d.cost_m, rel=1e-12)
    assert a.nodes_expanded <= len(a.voxel_path) + 1
    assert d.nodes_expanded > 50 * a.nodes_expanded


@st.composite
def random_worlds(draw: st.DrawFn) -> tuple[World, float, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    blocks = []
    for _ in range(draw(st.integers(0, 10))):
        centre = rng.uniform([0.0, 0.0, 0.0], [2.0, 2.0, 1.0])
        half = rng.uniform(0.03, 0.5, 3)
        lo, up = centre - half, centre + half
        blocks.append(Block((lo[0], up[0], lo[1], up[1], lo[2], up[2])))
    margin = draw(st.sampled_from([0.0, 0.1, 0.15, 0.2]))
    start = rng.uniform([0.0, 0.0, 0.0], [2.0, 2.0, 1.0])
    goal = rng.uniform([0.0, 0.0, 0.0], [2.0, 2.0, 1.0])
    return World((0.0, 2.0, 0.0, 2.0, 0.0, 1.0), tuple(blocks)), margin, start, goal


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(random_worlds(), st.sampled_from([26, 6]))
def test_that_on_random_worlds_both_planners_agree_and_keep_clear(
    case: tuple[World, float, np.ndarray, np.ndarray], connectivity: int
) -> None:
    # Fixture
    world, margin, start, goal = case
    grid = OccupancyGrid.from_world(world, 0.1, margin)
    try:
        a = plan(grid, start, goal, planner="astar", connectivity=connectivity)
    except PlanningError as exc:
        # Only the three documented refusals are acceptable, and Dijkstra must refuse too.
        assert any(w in str(exc) for w in ("outside the world bounds", "safety margin", "margin, but its voxel",
                                           "no collision-free path"))
        with pytest.raises(PlanningError):
            plan(grid, start, goal, planner="dijkstra", connectivity=connectivity)
        assume(False)
        return

    # Test
    d = plan(grid, start, goal, planner="dijkstra", connectivity=connectivity)

    # Assert
    assert a.cost_m == pytest.approx(d.cost_m, rel=1e-9)
    assert a.nodes_expanded <= d.nodes_expanded
    assert np.array_equal(a.path_m[0], start) and np.array_equal(a.path_m[-1], goal)
    assert a.cost_m >= float(np.linalg.norm(goal - start)) - 1e-9
    if world.blocks:
        tol = grid.move_tolerance_m(connectivity)
        assert min_distance_to_boxes(a.path_m, world.blocks_array(), 0.005) >= margin - tol - 1e-9


def test_that_a_start_outside_the_bounds_is_refused_with_its_position() -> None:
    # Fixture
    grid = OccupancyGrid.from_world(World.empty((0.0, 2.0, 0.0, 2.0, 0.0, 1.0)), 0.1, 0.2)

    # Test / Assert
    with pytest.raises(PlanningError, match=r"start \(1\.000, 1\.000, 1\.500\) m is outside the world bounds: z"):
        plan(grid, [1.0, 1.0, 1.5], [1.0, 1.0, 0.5])


def test_that_a_goal_outside_the_bounds_is_refused_with_its_position() -> None:
    # Fixture
    grid = OccupancyGrid.from_world(World.empty((0.0, 2.0, 0.0, 2.0, 0.0, 1.0)), 0.1, 0.2)

    # Test / Assert
    with pytest.raises(PlanningError, match=r"goal \(-0\.500, 1\.000, 0\.500\) m is outside .* x must be within"):
        plan(grid, [1.0, 1.0, 0.5], [-0.5, 1.0, 0.5])


def test_that_a_goal_inside_an_inflated_block_is_refused_naming_the_block() -> None:
    # Fixture
    world = World((0.0, 2.0, 0.0, 2.0, 0.0, 1.0), (Block((0.9, 1.1, 0.0, 2.0, 0.0, 1.0)),))
    grid = OccupancyGrid.from_world(world, 0.1, 0.2)

    # Test / Assert
    with pytest.raises(PlanningError, match=r"goal \(1\.250, 1\.000, 0\.500\) m is inside the 0\.200 m safety "
                                            r"margin of block 0 \[0\.9, 1\.1, 0, 2, 0, 1\] \(0\.150 m from it\)"):
        plan(grid, [0.4, 1.0, 0.5], [1.25, 1.0, 0.5])


def test_that_a_start_inside_a_block_is_refused() -> None:
    # Fixture
    world = World((0.0, 2.0, 0.0, 2.0, 0.0, 1.0), (Block((0.9, 1.1, 0.0, 2.0, 0.0, 1.0)),))
    grid = OccupancyGrid.from_world(world, 0.1, 0.2)

    # Test / Assert
    with pytest.raises(PlanningError, match=r"^start \(1\.000, 1\.000, 0\.500\) m is inside .*block 0"):
        plan(grid, [1.0, 1.0, 0.5], [0.4, 1.0, 0.5])


def test_that_a_start_within_the_margin_of_a_wall_is_refused_naming_the_axis() -> None:
    # Fixture
    grid = OccupancyGrid.from_world(World.empty((0.0, 2.0, 0.0, 2.0, 0.0, 1.0)), 0.1, 0.2)

    # Test / Assert
    with pytest.raises(PlanningError, match=r"start \(1\.000, 1\.000, 0\.100\) m is 0\.100 m from the world's z bound"):
        plan(grid, [1.0, 1.0, 0.1], [1.0, 1.0, 0.5])


def test_that_a_point_clear_of_the_margin_whose_voxel_is_not_is_refused_with_the_fix() -> None:
    # Fixture: the point is 0.21 m from the block, its voxel centre (x = 1.35) only 0.18 m.
    world = World((0.0, 3.0, 0.0, 2.0, 0.0, 1.0), (Block((0.9, 1.17, 0.0, 2.0, 0.0, 1.0)),))
    grid = OccupancyGrid.from_world(world, 0.1, 0.2)

    # Test / Assert
    with pytest.raises(PlanningError, match=r"goal \(1\.380, 1\.050, 0\.450\) m keeps the 0\.200 m margin, but its "
                                            r"voxel \(13, 10, 4\) .* finer resolution"):
        plan(grid, [2.5, 1.0, 0.5], [1.38, 1.05, 0.45])


@pytest.mark.parametrize("planner", ["astar", "dijkstra"])
def test_that_an_unreachable_goal_is_refused_saying_where_both_points_are(planner: str) -> None:
    # Fixture: the goal sits in a closed box-shaped cage.
    cage = (
        Block((1.0, 1.1, 0.5, 1.5, 0.0, 1.0)), Block((1.9, 2.0, 0.5, 1.5, 0.0, 1.0)),
        Block((1.0, 2.0, 0.4, 0.5, 0.0, 1.0)), Block((1.0, 2.0, 1.5, 1.6, 0.0, 1.0)),
    )
    grid = OccupancyGrid.from_world(World((0.0, 3.0, 0.0, 2.0, 0.0, 1.0), cage), 0.1, 0.1)

    # Test / Assert
    with pytest.raises(PlanningError, match=r"no collision-free path from start \(0\.500, 1\.000, 0\.500\) m to goal "
                                            r"\(1\.500, 1\.000, 0\.500\) m .* voxel \(15, 10, 5\) is not connected"):
        plan(grid, [0.5, 1.0, 0.5], [1.5, 1.0, 0.5], planner=planner)


def test_that_an_unknown_planner_or_connectivity_is_a_value_error() -> None:
    # Fixture
    grid = OccupancyGrid.from_world(World.empty((0.0, 1.0, 0.0, 1.0, 0.0, 1.0)), 0.1, 0.0)

    # Test / Assert
    with pytest.raises(ValueError, match="planner must be one of astar, dijkstra"):
        plan(grid, [0.2, 0.2, 0.2], [0.8, 0.8, 0.8], planner="rrt")
    with pytest.raises(ValueError, match="connectivity must be 26 or 6"):
        plan(grid, [0.2, 0.2, 0.2], [0.8, 0.8, 0.8], connectivity=18)


def test_that_plan_route_gives_free_simplified_waypoints_and_a_json_summary() -> None:
    # Fixture
    world = World((-3.0, 3.0, -3.0, 3.0, 0.0, 3.0), (Block((-0.1, 0.1, -3.0, 2.0, 0.0, 3.0)),))
    start, goal = [-2.0, -2.0, 1.0], [2.0, -2.0, 1.5]

    # Test
    route = plan_route(world, start, goal)
    summary = json.loads(json.dumps(route.to_json()))

    # Assert
    w = route.waypoints_m
    assert np.array_equal(w[0], start) and np.array_equal(w[-1], goal)
    assert 3 <= len(w) < len(route.plan.path_m)
    tol = route.grid.move_tolerance_m(26)
    assert min_distance_to_boxes(w, world.blocks_array()) >= 0.2 - tol - 1e-9
    assert np.max(w[:, 1]) > 2.0  # round the end of the wall
    assert summary["cost_m"] == pytest.approx(route.plan.cost_m)
    assert summary["path"] == route.plan.path_m.tolist() and summary["waypoints"] == w.tolist()
    assert summary["nodes_expanded"] == route.plan.nodes_expanded
    assert summary["planning_time_s"] == route.plan.planning_time_s


def test_that_check_waypoints_free_names_the_offending_waypoint() -> None:
    # Fixture
    world = World((0.0, 4.0, 0.0, 4.0, 0.0, 2.0), (Block((1.9, 2.1, 0.0, 4.0, 0.0, 2.0)),))
    waypoints = [[0.5, 0.5, 1.0], [1.0, 1.0, 1.0], [1.8, 1.0, 1.0], [3.0, 3.0, 1.0]]

    # Test / Assert
    with pytest.raises(PlanningError, match=r"waypoint 2 \(1\.800, 1\.000, 1\.000\) m is inside the 0\.200 m safety "
                                            r"margin of block 0"):
        check_waypoints_free(world, waypoints, 0.2)
    with pytest.raises(PlanningError, match=r"waypoint 1 \(1\.000, 5\.000, 1\.000\) m is outside the bounds"):
        check_waypoints_free(world, [[1.0, 1.0, 1.0], [1.0, 5.0, 1.0]], 0.2)


def test_that_check_waypoints_free_passes_a_planned_route_and_can_check_segments() -> None:
    # Fixture
    world = World((0.0, 4.0, 0.0, 4.0, 0.0, 2.0), (Block((1.9, 2.1, 0.0, 3.0, 0.0, 2.0)),))
    route = plan_route(world, [1.0, 1.0, 1.0], [3.0, 1.0, 1.0])

    # Test
    check_waypoints_free(world, route.waypoints_m, 0.2, check_segments=True,
                         tolerance_m=route.grid.move_tolerance_m())

    # Assert: the same endpoints joined directly cross the wall.
    with pytest.raises(PlanningError, match=r"segment from waypoint 0 .* to waypoint 1 .* block 0"):
        check_waypoints_free(world, [[1.0, 1.0, 1.0], [3.0, 1.0, 1.0]], 0.2, check_segments=True)


BUNDLED_QUERIES = {
    "maze": ([-2.4, -2.4, 1.0], [2.4, -2.4, 1.0]),
    "forest": ([-2.6, -0.2, 1.2], [2.6, 0.4, 1.5]),
    "window": ([-2.0, -1.5, 1.0], [2.0, 1.5, 1.6]),
    "over_under": ([-2.5, 0.0, 1.2], [2.5, 0.0, 1.2]),
}


@pytest.mark.parametrize("name", sorted(BUNDLED_QUERIES))
def test_that_each_bundled_world_plans_its_suggested_route_clear_of_blocks_and_walls(name: str) -> None:
    # Fixture
    world = load_world(Path(__file__).resolve().parents[3] / "missions" / "worlds" / f"{name}.yaml")
    start, goal = BUNDLED_QUERIES[name]

    # Test
    route = plan_route(world, start, goal)

    # Assert
    tol = route.grid.move_tolerance_m()
    assert min_distance_to_boxes(route.waypoints_m, world.blocks_array(), 0.005) >= 0.2 - tol - 1e-9
    assert np.all(route.grid.wall_clearance_m(route.plan.path_m) >= 0.2 - 1e-9)
    assert route.plan.cost_m > float(np.linalg.norm(np.subtract(goal, start))) + 0.1  # the obstacles matter
