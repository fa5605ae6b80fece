"""Subgoal graphs and their contraction hierarchy (planner.subgoals): exact, counted in bytes, built once."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from hypothesis import given, settings

import planner
from bench.checker import corner_cuts
from planner import subgoals
from tests.conftest import read_scen
from tests.naive import dijkstra_length
from tests.planner.strategies import grids_with_endpoints


def _with_graph(free: np.ndarray, hierarchy: bool) -> planner.PreparedMap:
    prepared = planner.load_map(free).prepare()
    if hierarchy:
        assert prepared.build_subgoal_graph() > 0
    else:  # the graph alone: queries run A* over it
        prepared._subgoals.graph = subgoals.build_subgoal_graph(prepared.passable, hierarchy=False)
    return prepared


def _assert_valid(free: np.ndarray, path: np.ndarray, start, goal) -> None:
    assert tuple(path[0]) == tuple(start) and tuple(path[-1]) == tuple(goal)
    if len(path) > 1:
        assert np.abs(np.diff(path, axis=0)).max(axis=1).tolist() == [1] * (len(path) - 1)  # 8-neighbour moves
    assert all(free[y, x] for x, y in path)
    assert corner_cuts(free, path) == 0


@pytest.mark.parametrize("hierarchy", [True, False])
@settings(max_examples=400, deadline=None)
@given(case=grids_with_endpoints(max_side=18))
def test_shortest_paths_as_dijkstra(hierarchy, case):
    free, s, g = case
    prepared = _with_graph(free, hierarchy)
    best = dijkstra_length(free, s, g)
    if best is None:
        with pytest.raises(planner.NoPathError):
            planner.astar(prepared, s, g)
        return
    r = planner.astar(prepared, s, g)
    assert r.method == "subgoals"
    _assert_valid(free, r.path, s, g)
    assert planner.path_length(r.path) == pytest.approx(best, abs=1e-9)
    assert r.cost == pytest.approx(best, abs=1e-9)


def _maze(side: int, seed: int) -> np.ndarray:
    """A perfect maze with 1-cell corridors (randomised depth-first carving), some walls knocked out."""
    rng = np.random.default_rng(seed)
    n = side // 2
    free = np.zeros((2 * n + 1, 2 * n + 1), dtype=bool)
    seen = np.zeros((n, n), dtype=bool)
    stack = [(0, 0)]
    seen[0, 0] = True
    free[1, 1] = True
    while stack:
        x, y = stack[-1]
        options = [(x + dx, y + dy) for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1))
                   if 0 <= x + dx < n and 0 <= y + dy < n and not seen[y + dy, x + dx]]
        if not options:
            stack.pop()
            continue
        nx, ny = options[rng.integers(len(options))]
        seen[ny, nx] = True
        free[2 * ny + 1, 2 * nx + 1] = free[y + ny + 1, x + nx + 1] = True
        stack.append((nx, ny))
    walls = np.argwhere(~free[1:-1, 1:-1])
    for y, x in walls[rng.random(len(walls)) < 0.08]:  # loops, so there are several ways round
        free[y + 1, x + 1] = True
    return free


def test_mazes_with_loops_as_dijkstra():
    for seed in range(6):
        free = _maze(41, seed)
        prepared = _with_graph(free, True)
        cells = np.argwhere(free)
        rng = np.random.default_rng(seed)
        for a, b in rng.integers(0, len(cells), size=(15, 2)):
            s, g = (int(cells[a][1]), int(cells[a][0])), (int(cells[b][1]), int(cells[b][0]))
            r = planner.astar(prepared, s, g)
            _assert_valid(free, r.path, s, g)
            assert planner.path_length(r.path) == pytest.approx(dijkstra_length(free, s, g), abs=1e-9)


def test_a_small_work_bound_leaves_a_core_and_stays_exact():
    free = _maze(41, 3)
    prepared = planner.load_map(free).prepare()
    prepared._subgoals.graph = graph = subgoals.build_subgoal_graph(prepared.passable, max_work=2000,
                                                                         max_core_share=1.0)
    assert graph.hierarchy and 0 < graph.core <= graph.subgoals
    # by default a hierarchy left mostly uncontracted is declined (its queries would search the core)
    assert subgoals.build_subgoal_graph(prepared.passable, max_work=2000) is None
    cells = np.argwhere(free)
    for a, b in np.random.default_rng(1).integers(0, len(cells), size=(30, 2)):
        s, g = (int(cells[a][1]), int(cells[a][0])), (int(cells[b][1]), int(cells[b][0]))
        r = planner.astar(prepared, s, g)
        _assert_valid(free, r.path, s, g)
        assert planner.path_length(r.path) == pytest.approx(dijkstra_length(free, s, g), abs=1e-9)


def test_clutter_is_declined_early_only_where_the_full_build_leaves_a_large_core():
    """On random clutter the contraction stops as soon as its budget cannot leave a small core (the order alone
    takes over half of it); run to the end of the budget (any core allowed), the same build leaves most of
    the subgoals uncontracted, so declining early loses no graph that would have been kept."""
    free = np.random.default_rng(7).random((300, 300)) >= 0.2
    passable = planner.load_map(free).prepare().passable
    assert subgoals.build_subgoal_graph(passable) is None
    full = subgoals.build_subgoal_graph(passable, max_core_share=1.0)
    assert full is not None and full.core > subgoals.MAX_CORE_SHARE * full.subgoals


def test_counted_in_bytes_built_once_and_bounded():
    free = _maze(61, 0)
    grid = planner.load_map(free)
    prepared = grid.prepare()
    before = prepared.nbytes
    assert prepared.subgoal_graph_state == "absent"
    assert prepared.build_subgoal_graph() > 0
    graph = prepared.subgoal_graph
    assert prepared.subgoal_graph_state == "ready" and graph.nbytes > 0
    assert prepared.nbytes == before + graph.nbytes
    assert prepared.build_subgoal_graph() == 0.0  # built once
    off = planner.plan(grid, (1, 1), (59, 59), preprocess="off")
    on = planner.plan(grid, (1, 1), (59, 59))
    assert on.search_used == "subgoals" and off.search_used == "jps"
    assert on.grid_path_length == pytest.approx(off.grid_path_length, abs=1e-9)
    assert planner.plan(grid, (1, 1), (59, 59), search="astar").search_used == "astar"
    with pytest.raises(planner.BudgetExceededError):
        planner.astar(prepared, (1, 1), (59, 59), max_expansions=1)
    tight = planner.load_map(free).prepare()
    assert tight.build_subgoal_graph(max_bytes=1000) > 0 and tight.subgoal_graph_state == "declined"
    assert tight.subgoal_graph is None and tight.build_subgoal_graph() == 0.0  # never rebuilt


def test_a_table_comes_first_and_a_costed_search_ignores_the_graph():
    free = np.ones((40, 40), dtype=bool)
    free[5:35, 20] = False
    prepared = planner.load_map(free).prepare()
    prepared.build_subgoal_graph()
    assert planner.astar(prepared, (2, 20), (38, 20)).method == "subgoals"
    prepared.build_jump_table()
    assert planner.astar(prepared, (2, 20), (38, 20)).method == "jps+"
    costed = planner.load_map(free).prepare(inflation_radius=4.0)
    assert costed.costed
    costed.build_subgoal_graph()
    r = planner.astar(costed, (2, 20), (38, 20), cost_travel_multiplier=1.0)
    assert r.method == "jps_costed"


def test_built_in_a_thread_while_plans_run():
    free = _maze(81, 2)
    grid = planner.load_map(free)
    prepared = grid.prepare()
    lengths = set()
    builder = threading.Thread(target=prepared.build_subgoal_graph)
    builder.start()
    while builder.is_alive() or len(lengths) < 2:
        lengths.add(round(planner.plan(grid, (1, 1), (79, 79), smoothing="none").grid_path_length, 9))
        if not builder.is_alive() and len(lengths) == 1:
            break
    builder.join()
    assert prepared.subgoal_graph_state == "ready" and len(lengths) == 1


def test_the_maze_keeps_its_graph_and_every_query_is_optimal(movingai):
    grid = planner.load_map(movingai / "maze512-2-5.map")
    prepared = grid.prepare()
    prepared.build_subgoal_graph(keep="if_worth")
    online_ms, graph_ms = prepared.subgoal_probe_ms
    assert prepared.subgoal_graph_state == "ready", (online_ms, graph_ms)  # 10-20x faster: kept
    assert prepared.subgoal_graph.nbytes < subgoals.MAX_GRAPH_BYTES
    for start, goal, optimum in read_scen(movingai / "maze512-2-5.map.scen"):
        r = planner.astar(prepared, start, goal)
        assert r.method == "subgoals"
        assert planner.path_length(r.path) == pytest.approx(optimum, abs=1e-6), (start, goal)
        assert corner_cuts(grid.free, r.path) == 0
