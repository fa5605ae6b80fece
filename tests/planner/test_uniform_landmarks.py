"""The uniform landmark table (planner.landmarks.UniformLandmarkTable): online JPS's differential heuristic is
admissible, the search with it stays a shortest path, it is built once, counted in bytes, and bounded."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import planner
from planner import _kernels as k
from planner import landmarks
from tests.conftest import read_scen
from tests.naive import dijkstra_length
from tests.planner.strategies import grids_with_endpoints


def _with_table(free: np.ndarray, count: int | None = None) -> planner.PreparedMap:
    prepared = planner.load_map(free).prepare()
    prepared.build_uniform_landmarks(**({} if count is None else {"count": count}))
    return prepared


@settings(max_examples=400, deadline=None)
@given(grids_with_endpoints(max_side=18), st.sampled_from([None, 1, 2, 5]))
def test_jps_with_the_table_returns_a_shortest_path(case, count):
    free, s, g = case
    prepared = _with_table(free, count)
    expected = dijkstra_length(free, s, g)
    if expected is None:
        with pytest.raises(planner.NoPathError):
            planner.astar(prepared, s, g)
        return
    r = planner.astar(prepared, s, g)
    assert r.method == "jps_landmarks"
    assert planner.path_length(r.path) == pytest.approx(expected, abs=1e-9)
    assert r.cost == pytest.approx(expected, abs=1e-9)
    steps = np.abs(np.diff(r.path, axis=0))
    assert steps.max(initial=1) == 1 and (steps.sum(axis=1) > 0).all()  # a connected 8-step path
    for (x0, y0), (x1, y1) in zip(r.path[:-1], r.path[1:]):  # through free cells, no corner cut
        assert free[y1, x1] and free[y0, x1] and free[y1, x0]
    # the euclidean request gets the same optimum (the bound is octile and the table's, both admissible)
    assert planner.path_length(planner.astar(prepared, s, g, heuristic="euclidean").path) == \
        pytest.approx(expected, abs=1e-9)


@settings(max_examples=100, deadline=None)
@given(grids_with_endpoints(max_side=14))
def test_the_bound_never_exceeds_the_distance(case):
    free, _, g = case
    prepared = _with_table(free)
    table = prepared.landmark_table
    goal = prepared.node(g)
    goal_row, active = table.query(goal, goal, active=table.nodes.size)
    for y, x in np.argwhere(free):
        d = dijkstra_length(free, (int(x), int(y)), g)
        bound = k._uniform_landmark_bound(table.distances, prepared.node((int(x), int(y))), goal_row, active)
        if d is None:
            continue  # another region: no bound is needed (the search never reaches it)
        assert bound <= d + 1e-9, ((x, y), g, bound, d)


def test_distances_are_floored_sixteenths_of_the_grid_distance():
    rng = np.random.default_rng(3)
    free = rng.random((30, 40)) >= 0.25
    prepared = _with_table(free, 3)
    table = prepared.landmark_table
    width = prepared.passable.shape[1]
    for j, node in enumerate(table.nodes):
        lx, ly = int(node) % width - 1, int(node) // width - 1
        for y, x in np.argwhere(free)[::7]:
            d = dijkstra_length(free, (lx, ly), (int(x), int(y)))
            q = int(table.distances[prepared.node((int(x), int(y))), j])
            if d is None:
                assert q == landmarks.NO_DISTANCE
            else:
                assert q == int(np.floor(d * landmarks.QUANTUM + 1e-9)) or q == int(np.floor(d * landmarks.QUANTUM))


def test_landmarks_lie_in_the_largest_region_along_the_border_and_other_regions_stay_exact():
    free = np.ones((30, 50), dtype=bool)
    free[:, 20] = False  # two regions: 20 columns and 29 columns
    prepared = _with_table(free, 6)
    table = prepared.landmark_table
    width = prepared.passable.shape[1]
    xs = table.nodes % width - 1
    assert (xs > 20).all() and table.nodes.size == 6
    r = planner.astar(prepared, (2, 3), (15, 25))  # the small region: no landmark reaches it, still a shortest path
    assert planner.path_length(r.path) == pytest.approx(dijkstra_length(free, (2, 3), (15, 25)), abs=1e-9)
    with pytest.raises(planner.NoPathError):
        planner.astar(prepared, (2, 3), (40, 25))


def test_built_once_counted_in_bytes_and_only_read_by_online_jps():
    rng = np.random.default_rng(7)
    free = rng.random((60, 60)) >= 0.2
    free[0, 0] = free[59, 59] = True
    prepared = planner.load_map(free).prepare()
    prepared.components()  # the build reads the region labels (counted on their own)
    before = prepared.nbytes
    assert prepared.landmark_table_state == "absent"
    assert prepared.build_uniform_landmarks(count=4) > 0.0
    table = prepared.landmark_table
    assert prepared.build_uniform_landmarks() == 0.0 and prepared.landmark_table is table
    assert prepared.nbytes - before == table.nbytes == 4 * 2 * prepared.passable.size + table.nodes.nbytes
    assert prepared.landmark_table_state == "ready"
    assert planner.astar(prepared, (0, 0), (59, 59)).method == "jps_landmarks"
    assert planner.astar(prepared, (0, 0), (59, 59), use_table=False).method == "jps"
    assert planner.astar(prepared, (0, 0), (59, 59), search="astar").method == "astar"
    assert planner.astar(prepared, (0, 0), (59, 59), heuristic="manhattan").method == "jps"  # not admissible
    assert prepared.plan((0, 0), (59, 59), preprocess="off").search_used == "jps"
    assert prepared.plan((0, 0), (59, 59)).search_used == "jps_landmarks"
    # a JPS+ table, where there is one, comes first (its map's scans are long: the landmarks are not needed)
    prepared.build_jump_table()
    assert planner.astar(prepared, (0, 0), (59, 59)).method == "jps+"


def test_costed_maps_get_no_uniform_table():
    costed = planner.load_map(np.ones((20, 20), dtype=bool)).prepare(inflation_radius=3.0)
    assert costed.costed and costed.build_uniform_landmarks() == 0.0 and costed.landmark_table is None


def test_a_table_that_does_not_pay_is_declined_and_never_rebuilt():
    open_map = planner.load_map(np.ones((120, 120), dtype=bool)).prepare()  # octile is exact: nothing to gain
    open_map.build_uniform_landmarks(keep="if_worth")
    online_ms, with_ms = open_map.landmark_probe_ms
    assert open_map.landmark_table_state == "declined", (online_ms, with_ms)
    assert open_map.landmark_table is None and open_map.build_uniform_landmarks() == 0.0


def test_memory_and_build_bounds_for_a_1024_map():
    """Issue 15's preprocessing budget: at most 64 MB for a 1024x1024 map; the build's Dijkstra runs settle at
    most UNIFORM_BUILD_CELLS cells (8 landmarks there, about 2 s)."""
    shape = (1026, 1026)
    assert landmarks.uniform_table_nbytes(shape) <= 64 * 2**20
    assert landmarks.uniform_landmark_count(shape) * shape[0] * shape[1] <= landmarks.UNIFORM_BUILD_CELLS
    assert landmarks.uniform_landmark_count((514, 514)) == landmarks.UNIFORM_LANDMARKS


def test_every_random512_query_is_optimal_with_the_table(movingai):
    grid = planner.load_map(movingai / "random512-20-0.map")
    prepared = grid.prepare()
    prepared.build_uniform_landmarks()
    assert prepared.landmark_table.nodes.size == landmarks.UNIFORM_LANDMARKS
    fewer = 0
    for start, goal, optimum in read_scen(movingai / "random512-20-0.map.scen"):
        r = planner.astar(prepared, start, goal)
        assert r.method == "jps_landmarks"
        assert planner.path_length(r.path) == pytest.approx(optimum, abs=1e-6), (start, goal)
        fewer += r.expansions < planner.astar(prepared, start, goal, use_table=False).expansions
    assert fewer >= 150  # the point of it: most queries expand fewer jump points (about a sixth, median)


@settings(max_examples=60, deadline=None)
@given(grids_with_endpoints(max_side=20))
def test_bucket_dijkstra_equals_the_heap_one(case):
    from planner import _landmark_kernels as lk

    free, s, _ = case
    passable = planner.load_map(free).prepare().passable
    cells = passable.size
    source = (s[1] + 1) * passable.shape[1] + s[0] + 1
    heap_dist, bucket_dist = np.empty(cells), np.empty(cells)
    lk.dijkstra_all(passable, passable, 0.0, source, False, heap_dist, np.empty(cells),
                    np.empty(cells, dtype=np.int32), np.empty(cells, dtype=np.int32))
    settled = lk.dijkstra_uniform(passable, source, bucket_dist, *[np.empty(cells, dtype=np.int32) for _ in range(3)])
    assert np.array_equal(np.isfinite(heap_dist), np.isfinite(bucket_dist))
    assert settled == int(np.isfinite(bucket_dist).sum())
    finite = np.isfinite(heap_dist)
    assert np.allclose(heap_dist[finite], bucket_dist[finite], rtol=0, atol=1e-9)


@pytest.mark.parametrize("seed", range(12))
def test_longer_searches_on_larger_clutter_stay_shortest(seed):
    """60x90 clutter, 20 queries each: long enough searches for the table's bound to re-open jump points."""
    rng = np.random.default_rng(100 + seed)
    free = rng.random((60, 90)) >= rng.choice([0.1, 0.2, 0.3])
    prepared = _with_table(free, int(rng.integers(2, 20)))
    cells = np.argwhere(free)
    for _ in range(20):
        (sy, sx), (gy, gx) = cells[rng.integers(len(cells), size=2)]
        s, g = (int(sx), int(sy)), (int(gx), int(gy))
        expected = dijkstra_length(free, s, g)
        if expected is None:
            continue
        assert planner.path_length(planner.astar(prepared, s, g).path) == pytest.approx(expected, abs=1e-9), (s, g)
