import numpy as np
import pytest
from hypothesis import given, settings

import planner
from planner import _kernels as k
from tests.naive import line_of_sight as naive_los
from tests.planner.strategies import grids_with_endpoints


def test_corner_touch_blocks():
    free = np.ones((3, 3), dtype=bool)
    free[1, 0] = False  # cell (0, 1)
    g = planner.load_map(free)
    assert not planner.line_of_sight(g, (0, 0), (2, 2))  # touches the corner of (0, 1) at (0.5, 0.5)
    assert planner.line_of_sight(g, (0, 0), (2, 0))
    assert planner.line_of_sight(g, (0, 0), (2, 1))  # crosses the edge between (1, 0) and (1, 1) only
    assert not planner.line_of_sight(g, (0, 0), (0, 2))
    assert not planner.line_of_sight(g, (0, 0), (5, 0))  # outside the map


def test_real_valued_segments():
    free = np.ones((3, 3), dtype=bool)
    free[1, 1] = False
    g = planner.load_map(free)
    assert planner.line_of_sight(g, (0.0, 0.0), (2.0, 0.4))
    assert not planner.line_of_sight(g, (0.0, 0.1), (2.0, 1.9))
    assert not planner.line_of_sight(g, (0.2, 0.0), (3.2, 0.0))  # leaves the map


@settings(max_examples=200, deadline=None)
@given(grids_with_endpoints(max_side=9))
def test_los_matches_exact_reference(case):
    free, a, b = case
    g = planner.load_map(free)
    want = naive_los(free, a, b)
    assert planner.line_of_sight(g, a, b) == want
    # the real-valued traversal used for smoothing agrees on cell centres (corners within its tolerance)
    passable = g.prepare().passable
    assert bool(k.segment_clear(passable, a[0] + 1.0, a[1] + 1.0, b[0] + 1.0, b[1] + 1.0)) == want


@settings(max_examples=200, deadline=None)
@given(grids_with_endpoints(max_side=9))
def test_the_blocked_cell_a_walk_meets_and_the_exact_square_test(case):
    # first_blocked is los_cells saying where it stopped (a blocked cell the segment meets), and meets_cell is
    # the exact closed-square test the greedy key nodes trust in place of a walk: both against the rationals
    free, a, b = case
    passable = planner.load_map(free).prepare().passable
    ax, ay, bx, by = a[0] + 1, a[1] + 1, b[0] + 1, b[1] + 1
    met = k.first_blocked(passable, ax, ay, bx, by)
    assert (met < 0) == naive_los(free, a, b) == k.los_cells(passable, ax, ay, bx, by)
    w = passable.shape[1]
    if met >= 0:
        assert passable.flat[met] == 0 and k.meets_cell(ax, ay, bx, by, met % w, met // w)
    for cy in range(passable.shape[0]):
        for cx in range(w):
            one = np.ones((passable.shape[0] - 2, w - 2), dtype=bool)  # only cell (cx, cy) blocked
            if 0 < cx < w - 1 and 0 < cy < passable.shape[0] - 1:
                one[cy - 1, cx - 1] = False
                assert k.meets_cell(ax, ay, bx, by, cx, cy) == (not naive_los(one, a, b)), (cx, cy)


@settings(max_examples=150, deadline=None)
@given(grids_with_endpoints())
def test_key_nodes_properties(case):
    free, s, goal = case
    g = planner.load_map(free)
    try:
        path = planner.astar(g, s, goal).path
    except planner.NoPathError:
        return
    keys = planner.key_nodes(g, path)
    assert keys[0].tolist() == path[0].tolist() and keys[-1].tolist() == path[-1].tolist()
    index = {tuple(c): i for i, c in enumerate(path.tolist())}
    idx = [index[tuple(k)] for k in keys.tolist()]
    assert idx == sorted(idx)  # key nodes are path cells, in order
    for i, j in zip(idx[:-1], idx[1:]):
        assert naive_los(free, path[i], path[j])
        # greedy-farthest: no later path cell beyond the next key node is in sight
        for later in range(j + 1, len(path)):
            assert not naive_los(free, path[i], path[later])
    assert planner.path_length(keys) <= planner.path_length(path) + 1e-9
    # the shortcut for shortest paths changes nothing
    np.testing.assert_array_equal(planner.key_nodes(g, path, optimal=True), keys)


def test_key_nodes_respect_robot_radius():
    free = np.ones((21, 21), dtype=bool)
    free[5:16, 10] = False
    g = planner.load_map(free)
    r = planner.plan(g, (2, 10), (18, 10), robot_radius=2.0, smoothing="none")
    d = g.distance_field()
    assert (d[r.grid_path[:, 1], r.grid_path[:, 0]] > 2.0).all()
    for a, b in zip(r.key_nodes[:-1], r.key_nodes[1:]):
        assert planner.line_of_sight(g, tuple(a), tuple(b), robot_radius=2.0)
    with pytest.raises(planner.StartOccupiedError, match="robot_radius"):
        planner.plan(g, (9, 10), (18, 10), robot_radius=2.0)


@settings(max_examples=200, deadline=None)
@given(grids_with_endpoints(max_side=16))
def test_refined_key_nodes_exact_sight_and_never_longer(case):
    from tests.naive import line_of_sight as exact_sight

    free, s, g = case
    grid = planner.load_map(free)
    try:
        path = planner.astar(grid, s, g).path
    except planner.NoPathError:
        return
    greedy = planner.key_nodes(grid, path, optimal=True, method="greedy")
    refined = planner.key_nodes(grid, path, optimal=True, method="refined")
    assert refined[0].tolist() == list(s) and refined[-1].tolist() == list(g)
    assert planner.path_length(refined) <= planner.path_length(greedy) + 1e-9
    assert planner.path_length(refined) <= planner.path_length(path) + 1e-9
    cells = {tuple(c) for c in path.tolist()}
    for a, b in zip(refined.tolist(), refined.tolist()[1:]):
        assert tuple(a) in cells and tuple(b) in cells
        assert exact_sight(free, a, b)


def test_plan_key_nodes_option():
    free = np.ones((40, 40), dtype=bool)
    free[5:35, 20] = False
    grid = planner.load_map(free)
    greedy = planner.plan(grid, (2, 38), (38, 2), key_nodes="greedy")
    refined = planner.plan(grid, (2, 38), (38, 2), key_nodes="refined")
    taut = planner.plan(grid, (2, 38), (38, 2))
    assert taut.options.key_nodes == "taut"
    assert refined.key_path_length <= greedy.key_path_length + 1e-9
    assert taut.key_path_length < refined.key_path_length - 0.1  # the wall's end is wrapped at its corner
    assert refined.key_nodes.dtype == np.int32 and taut.key_nodes.dtype == np.float64


@pytest.mark.parametrize("seed", range(6))
def test_the_shortest_path_skip_changes_nothing_on_long_winding_paths(seed):
    rng = np.random.default_rng(seed)
    free = rng.random((90, 90)) >= 0.35  # long detours: the skip jumps many cells at a time here
    g = planner.load_map(free)
    cells = np.argwhere(free)
    for _ in range(5):
        (sy, sx), (gy, gx) = cells[rng.integers(len(cells), size=2)]
        try:
            path = planner.astar(g, (int(sx), int(sy)), (int(gx), int(gy))).path
        except planner.NoPathError:
            continue
        np.testing.assert_array_equal(planner.key_nodes(g, path, optimal=True), planner.key_nodes(g, path))
