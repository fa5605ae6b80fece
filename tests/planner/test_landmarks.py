"""Landmarks (planner.landmarks, ALT): exact distances, an admissible bound, the same optimum, counted bytes."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import planner
from planner import landmarks
from tests.conftest import read_scen
from tests.naive import dijkstra_cost
from tests.planner.test_costmap import costmaps, edge_cost_sum

MULTIPLIERS = st.sampled_from([0.5, 1.0, 2.0, 10.0])


def _prepared(costs: np.ndarray, radius: float = 0.0, inflation: float = 0.0) -> planner.PreparedMap:
    return planner.Grid.from_costs(costs).prepare(robot_radius=radius, inflation_radius=inflation)


def _cell(prepared: planner.PreparedMap, node: int) -> tuple[int, int]:
    w = prepared.passable.shape[1]
    return node % w - 1, node // w - 1


@settings(max_examples=60, deadline=None)
@given(costmaps(), MULTIPLIERS, st.integers(1, 4))
def test_table_holds_the_exact_costs_to_and_from_each_landmark(case, multiplier, count):
    costs, s, _ = case
    prepared = _prepared(costs, inflation=3.0)
    if not prepared.costed:
        return
    prepared.build_landmarks(multiplier, count=count)
    table = prepared.landmark_table
    passable = prepared.passable[1:-1, 1:-1] != 0
    assert 1 <= len(table.nodes) <= count and table.distances.shape[1] == 2 * len(table.nodes)
    assert table.distances.dtype == np.float32 and not table.distances.flags.writeable
    for j, node in enumerate(table.nodes):
        mark = _cell(prepared, int(node))
        assert passable[mark[1], mark[0]]
        for cell in {s, mark, (0, 0), (costs.shape[1] - 1, costs.shape[0] - 1)}:
            if not passable[cell[1], cell[0]]:
                continue
            n = prepared.node(cell)
            for stored, (a, b) in ((table.distances[n, 2 * j], (mark, cell)),
                                   (table.distances[n, 2 * j + 1], (cell, mark))):
                want = dijkstra_cost(passable, prepared.cost_grid, multiplier, a, b)
                if want is None:
                    assert stored == np.inf
                else:
                    assert stored == pytest.approx(want, rel=1e-6)


@settings(max_examples=300, deadline=None)
@given(costmaps(), st.sampled_from([0.0, 0.5, 1.0]), st.sampled_from([0.0, 4.0]), MULTIPLIERS, MULTIPLIERS,
       st.integers(1, 4))
def test_search_with_landmarks_is_exact(case, radius, inflation, built_for, multiplier, count):
    """The search's cost equals the Dijkstra reference with a table built for this multiplier or another one
    (read scaled), and the path pays it edge by edge."""
    costs, s, g = case
    prepared = _prepared(costs, radius, inflation)
    passable = prepared.passable[1:-1, 1:-1] != 0
    if not (prepared.costed and passable[s[1], s[0]] and passable[g[1], g[0]]):
        return
    prepared.build_landmarks(built_for, count=count)
    want = dijkstra_cost(passable, prepared.cost_grid, multiplier, s, g)
    for heuristic in ("euclidean", "octile"):
        for search, method in (("jps", "jps_costed_landmarks"), ("astar", "astar_landmarks")):
            if want is None:
                with pytest.raises(planner.NoPathError):
                    planner.astar(prepared, s, g, heuristic=heuristic, search=search, cost_travel_multiplier=multiplier)
                continue
            r = planner.astar(prepared, s, g, heuristic=heuristic, search=search, cost_travel_multiplier=multiplier)
            assert r.method == method
            assert r.cost == pytest.approx(want, abs=1e-9)
            assert r.path[0].tolist() == list(s) and r.path[-1].tolist() == list(g)
            assert edge_cost_sum(prepared, r.path, multiplier) == pytest.approx(want, abs=1e-9)


@settings(max_examples=60, deadline=None)
@given(costmaps(), MULTIPLIERS, MULTIPLIERS)
def test_bound_never_exceeds_the_true_cost(case, built_for, multiplier):
    """Admissible at every cell: the bound the search uses (the kernel's own) is at most the true cost."""
    from planner import _kernels as k

    costs, _, g = case
    prepared = _prepared(costs, inflation=4.0)
    passable = prepared.passable[1:-1, 1:-1] != 0
    if not (prepared.costed and passable[g[1], g[0]]):
        return
    prepared.build_landmarks(built_for, count=3)
    table = prepared.landmark_table
    goal = prepared.node(g)
    goal_row = table.distances[goal].astype(np.float64)
    active = np.arange(len(table.nodes), dtype=np.int64)
    for y, x in np.argwhere(passable):
        bound = k._landmark_bound(table.distances, prepared.node((int(x), int(y))), goal_row, active,
                                  table.scale_for(multiplier))
        want = dijkstra_cost(passable, prepared.cost_grid, multiplier, (int(x), int(y)), g)
        assert bound <= (math.inf if want is None else want + 1e-12)


@pytest.mark.parametrize("params, multiplier", [
    (dict(inflation_radius=5.0, cost_scaling_factor=0.5), 2.0),
    (dict(robot_radius=1.0, inflation_radius=8.0, cost_scaling_factor=0.2), 1.0),
    (dict(robot_radius=0.5, inflation_radius=3.0, cost_scaling_factor=1.0), 10.0),
])
def test_landmarks_are_exact_and_expand_less_on_movingai(movingai, params, multiplier):
    grid = planner.load_map(movingai / "AR0500SR.map")
    prepared = grid.prepare(**params)
    prepared.build_landmarks(multiplier)
    passable = prepared.passable[1:-1, 1:-1] != 0
    plain = with_marks = checked = 0
    for start, goal, _ in read_scen(movingai / "AR0500SR.map.scen")[::25]:
        if not (passable[start[1], start[0]] and passable[goal[1], goal[0]]):
            continue
        want = dijkstra_cost(passable, prepared.cost_grid, multiplier, start, goal)
        if want is None:
            continue
        r = planner.astar(prepared, start, goal, cost_travel_multiplier=multiplier)
        off = planner.astar(prepared, start, goal, cost_travel_multiplier=multiplier, use_table=False)
        assert r.method == "jps_costed_landmarks" and off.method == "jps_costed"
        assert r.cost == pytest.approx(want, rel=1e-12, abs=1e-9) == off.cost
        assert edge_cost_sum(prepared, r.path, multiplier) == pytest.approx(want, rel=1e-12)
        plain += off.expansions
        with_marks += r.expansions
        checked += 1
    assert checked >= 5
    assert with_marks < plain  # the point of the table: a tighter bound, fewer cells expanded


def test_plans_build_use_and_ignore_the_table():
    free = np.ones((40, 60), dtype=bool)
    free[12:15, :40] = False
    free[26:29, 20:] = False
    grid = planner.load_map(free)
    kw = dict(inflation_radius=5.0, cost_scaling_factor=0.5, cost_travel_multiplier=2.0)
    prepared = grid.prepare(inflation_radius=5.0, cost_scaling_factor=0.5)
    prepared.components()  # the build labels the regions (counted in nbytes on their own)
    prepared.jump_cells()  # and the costed search marks its open cells (likewise)
    before = prepared.nbytes
    plain = planner.plan(grid, (2, 2), (57, 37), **kw)
    assert plain.search_used == "jps_costed" and prepared.landmark_table is None  # "use": none built
    built = planner.plan(grid, (2, 2), (57, 37), preprocess="build", **kw)
    assert built.search_used == "jps_costed_landmarks" and built.timings["preprocess"] > 0
    table = prepared.landmark_table
    assert prepared.nbytes == before + table.nbytes
    assert table.nbytes == landmarks.table_nbytes(prepared.passable.shape, len(table.nodes)) + table.nodes.nbytes
    again = planner.plan(grid, (2, 2), (57, 37), **kw)
    assert again.search_used == "jps_costed_landmarks" and again.timings["preprocess"] == 0.0
    assert prepared.build_landmarks(2.0) == 0.0 and prepared.landmark_table is table  # built once
    off = planner.plan(grid, (2, 2), (57, 37), preprocess="off", **kw)
    assert off.search_used == "jps_costed"
    manhattan = planner.plan(grid, (2, 2), (57, 37), heuristic="manhattan", **kw)
    assert manhattan.search_used == "jps_costed"  # an inadmissible heuristic is left as asked
    assert built.grid_path_cost == pytest.approx(plain.grid_path_cost) == again.grid_path_cost == off.grid_path_cost
    # the final path keeps its guarantees: never costlier than its grid path
    assert built.path_cost <= planner.path_cost(prepared, built.grid_path, 2.0) + 1e-9
    # a binary plan on the same grid is not affected
    assert planner.plan(grid, (2, 2), (57, 37)).search_used == "jps"


def test_queries_outside_the_landmarks_region_stay_exact():
    """Landmarks lie in the largest region; a query in another one gets no landmark bound, still exact."""
    free = np.ones((30, 50), dtype=bool)
    free[:, 30] = False  # a small region on the right, x 31..49, and a large one, x 0..29
    costs = np.where(free, 0, 254).astype(np.uint8)
    costs[10:20, 35:45] = 120
    prepared = planner.Grid.from_costs(costs).prepare(inflation_radius=2.0)
    prepared.build_landmarks(2.0, count=3)
    assert all(_cell(prepared, int(n))[0] < 30 for n in prepared.landmark_table.nodes)
    passable = prepared.passable[1:-1, 1:-1] != 0
    r = planner.astar(prepared, (33, 2), (47, 27), cost_travel_multiplier=2.0)
    assert r.cost == pytest.approx(dijkstra_cost(passable, prepared.cost_grid, 2.0, (33, 2), (47, 27)), abs=1e-9)
    with pytest.raises(planner.NoPathError):
        planner.astar(prepared, (2, 2), (47, 27), cost_travel_multiplier=2.0)


def test_binary_maps_and_multiplier_zero_build_nothing():
    grid = planner.load_map(np.ones((20, 20), dtype=bool))
    assert grid.prepare().build_landmarks(2.0) == 0.0 and grid.prepare().landmark_table is None
    costed = grid.prepare(inflation_radius=3.0)
    assert costed.build_landmarks(0.0) == 0.0 and costed.landmark_table is None


def test_memory_budget_for_a_1024_map():
    """Issue 15's preprocessing budget: at most 64 MB for a 1024x1024 map (the padded grid)."""
    assert landmarks.table_nbytes((1026, 1026)) <= 64 * 2**20
