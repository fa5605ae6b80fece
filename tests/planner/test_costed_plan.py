"""Key nodes and APF smoothing on costmaps: never costlier than the grid path, never in inscribed/lethal
cells; and the answer's cost and clearance metrics against brute force."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import planner
from planner import _kernels as k
from tests.naive import line_of_sight, polyline_clearance, polyline_cost
from tests.planner.strategies import grids_with_endpoints


def rooms(seed: int) -> planner.Grid:
    rng = np.random.default_rng(seed)
    free = np.ones((48, 64), dtype=bool)
    for _ in range(6):
        y, x = rng.integers(0, 40), rng.integers(0, 56)
        free[y:y + rng.integers(2, 9), x:x + rng.integers(2, 9)] = False
    free[:3, :3] = True
    free[-3:, -3:] = True
    return planner.load_map(free)


def assert_clear(prepared: planner.PreparedMap, points: np.ndarray) -> None:
    p = prepared.to_padded(points)
    for a, b in zip(p[:-1], p[1:]):
        assert k.segment_clear(prepared.passable, a[0], a[1], b[0], b[1]), (a - 1, b - 1)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.sampled_from([0.0, 1.0, 2.0]), st.sampled_from([3.0, 5.0, 8.0]),
       st.sampled_from([0.5, 1.0, 2.0, 5.0]), st.sampled_from(["apf", "none"]))
def test_costed_plan_never_costs_more_than_its_grid_path(seed, radius, inflation, multiplier, smoothing):
    g = rooms(seed)
    opts = dict(robot_radius=radius, inflation_radius=inflation, cost_scaling_factor=0.5,
                cost_travel_multiplier=multiplier, smoothing=smoothing)
    try:
        r = planner.plan(g, (1, 1), (62, 46), **opts)
    except (planner.NoPathError, planner.PointError):
        return
    prepared = g.prepare(robot_radius=radius, inflation_radius=inflation, cost_scaling_factor=0.5)
    grid_cost = planner.path_cost(prepared, r.grid_path, multiplier)
    key_cost = planner.path_cost(prepared, r.key_nodes, multiplier)
    assert key_cost <= grid_cost + 1e-9
    assert r.path_cost <= grid_cost + 1e-9
    assert r.path_cost == pytest.approx(planner.path_cost(prepared, r.waypoints, multiplier))
    assert r.path_length <= r.grid_path_length + 1e-9
    assert_clear(prepared, r.key_nodes.astype(float))
    assert_clear(prepared, r.waypoints)
    assert r.max_cost < 253  # never in an inscribed or lethal cell


def costed_grid_path(case, radius: float, inflation: float, multiplier: float):
    """A hypothesis case's prepared map and costed grid path, or None where the endpoints have no path."""
    free, s, goal = case
    prepared = planner.load_map(free).prepare(robot_radius=radius, inflation_radius=inflation)
    try:
        return prepared, planner.astar(prepared, s, goal, cost_travel_multiplier=multiplier).path
    except (planner.NoPathError, planner.PointError):
        return None


@settings(max_examples=80, deadline=None)
@given(grids_with_endpoints(max_side=12), st.sampled_from([0.0, 0.5, 1.0]), st.sampled_from([2.0, 4.0]),
       st.sampled_from([1.0, 3.0]))
def test_costed_key_nodes_on_random_maps(case, radius, inflation, multiplier):
    _, s, goal = case
    planned = costed_grid_path(case, radius, inflation, multiplier)
    if planned is None:
        return
    prepared, path = planned
    keys = planner.key_nodes(prepared, path, cost_travel_multiplier=multiplier)
    assert keys[0].tolist() == list(s) and keys[-1].tolist() == list(goal)
    assert planner.path_cost(prepared, keys, multiplier) <= planner.path_cost(prepared, path, multiplier) + 1e-9
    assert_clear(prepared, keys.astype(float))
    smooth = planner.smooth_apf(prepared, keys, planner.PlanOptions(cost_travel_multiplier=multiplier),
                                max_length=planner.path_length(path),
                                max_cost=planner.path_cost(prepared, path, multiplier))
    assert planner.path_cost(prepared, smooth.waypoints, multiplier) <= \
        planner.path_cost(prepared, path, multiplier) + 1e-9
    assert_clear(prepared, smooth.waypoints)


def naive_costed_key_nodes(passable: np.ndarray, costs: np.ndarray, multiplier: float, path: np.ndarray) -> list[int]:
    """The costed key-node rule as written (planner.key_nodes), slowly: from key node i scan j = i+2, i+3, ...
    up to the first cell out of sight (rational line of sight), keeping the last j whose segment costs no more
    than the grid sub-path (clipping every cell) and passes no cell costlier than the sub-path's costliest."""
    keep, i, n = [0], 0, len(path)
    while i < n - 1:
        nxt = i + 1
        for j in range(i + 2, n):
            if not line_of_sight(passable, path[i], path[j]):
                break
            sub_cost, sub_peak = polyline_cost(costs, path[i:j + 1].astype(float), multiplier)
            seg_cost, seg_peak = polyline_cost(costs, path[[i, j]].astype(float), multiplier)
            if seg_cost <= sub_cost + 1e-9 and seg_peak <= sub_peak:
                nxt = j
        keep.append(nxt)
        i = nxt
    return keep


@settings(max_examples=60, deadline=None)
@given(grids_with_endpoints(max_side=12), st.sampled_from([0.0, 1.0]), st.sampled_from([3.0, 6.0]),
       st.sampled_from([1.0, 3.0]))
def test_costed_key_nodes_equal_the_rule_as_written(case, radius, inflation, multiplier):
    planned = costed_grid_path(case, radius, inflation, multiplier)
    if planned is None:
        return
    prepared, path = planned
    want = naive_costed_key_nodes(prepared.passable[1:-1, 1:-1].astype(bool), prepared.cost_grid, multiplier, path)
    assert planner.key_nodes(prepared, path, cost_travel_multiplier=multiplier).tolist() == path[want].tolist()


# ---- metrics against brute force


@settings(max_examples=80, deadline=None)
@given(grids_with_endpoints(max_side=10), st.integers(0, 2**31), st.sampled_from([0.0, 1.0, 4.0]))
def test_path_cost_matches_clipping_reference(case, seed, multiplier):
    free, _, _ = case
    prepared = planner.load_map(free).prepare(inflation_radius=3.0, cost_scaling_factor=0.7)
    h, w = free.shape
    rng = np.random.default_rng(seed)
    points = rng.uniform([0, 0], [w - 1, h - 1], size=(int(rng.integers(2, 6)), 2))
    want, worst = polyline_cost(prepared.cost_grid, points, multiplier)
    cost, mean, top = planner.cost_stats(prepared, points, multiplier)
    assert cost == pytest.approx(want, rel=1e-9, abs=1e-9)
    assert top == worst
    length = planner.path_length(points)
    assert mean == pytest.approx((want - length) / multiplier * 252 / length if multiplier else mean)


@settings(max_examples=80, deadline=None)
@given(grids_with_endpoints(max_side=12), st.integers(0, 2**31))
def test_path_clearance_matches_brute_force(case, seed):
    free, _, _ = case
    g = planner.load_map(free)
    h, w = free.shape
    rng = np.random.default_rng(seed)
    points = rng.uniform([0, 0], [w - 1, h - 1], size=(int(rng.integers(1, 6)), 2))
    assert planner.path_clearance(g, points) == pytest.approx(polyline_clearance(free, points), abs=1e-9)


def test_clearance_along_segments_not_only_vertices():
    free = np.ones((21, 21), dtype=bool)
    free[10, 10] = False
    g = planner.load_map(free)
    seg = np.array([[4.0, 9.0], [16.0, 9.0]])  # passes 1 px from the blocked centre, between its vertices
    assert planner.path_clearance(g, seg) == pytest.approx(1.0)
    assert planner.min_clearance(g, seg) > 4  # the vertices alone are far from it


def test_plan_reports_clearance_and_costs():
    g = rooms(3)
    r = planner.plan(g, (1, 1), (62, 46), inflation_radius=5.0, cost_travel_multiplier=2.0)
    free = g.free
    assert r.min_clearance == pytest.approx(polyline_clearance(free, r.waypoints[::1]), abs=1e-9)
    prepared = g.prepare(inflation_radius=5.0)
    want, worst = polyline_cost(prepared.cost_grid, r.waypoints, 2.0)
    assert r.path_cost == pytest.approx(want) and r.max_cost == worst
    assert 0 <= r.mean_cost <= r.max_cost < 253
    assert r.grid_path_cost >= r.grid_path_length and math.isfinite(r.grid_path_cost)


# ---- the compiled legs


@pytest.mark.parametrize("seed", range(6))
def test_compiled_costed_legs_equal_the_python_leg_loop(seed, monkeypatch):
    """Costed smoothing runs every leg in one compiled call (kernels.apf_path with costs): the same waypoints
    and fallbacks, bit for bit, as the Python leg loop (redos, fallbacks, cost and peak checks, give-up rule),
    with and without a start heading and the length and cost budgets, on rooms and on cluttered random maps."""
    from planner import smoothing

    rng = np.random.default_rng(seed + 300)
    if seed % 2:
        g = planner.load_map(np.random.default_rng(seed).random((60, 90)) > 0.06)
    else:
        g = rooms(seed)
    free = g.free
    cells = np.argwhere(free)
    compared = fell_back = 0
    for i in range(14):
        (sy, sx), (gy, gx) = cells[rng.integers(len(cells), size=2)]
        start = (int(sx), int(sy), float(rng.uniform(-3, 3))) if i % 2 else (int(sx), int(sy))
        opts = dict(robot_radius=float(rng.choice([0.0, 1.0])), inflation_radius=float(rng.choice([3.0, 5.0, 8.0])),
                    cost_scaling_factor=0.5, cost_travel_multiplier=float(rng.choice([1.0, 2.0, 5.0])))
        try:
            fast = planner.plan(g, start, (int(gx), int(gy)), **opts)
        except (planner.NoPathError, planner.PointError):
            continue
        with monkeypatch.context() as m:
            m.setattr(smoothing._LegRunner, "compiled", False)
            slow = planner.plan(g, start, (int(gx), int(gy)), **opts)
        np.testing.assert_array_equal(fast.waypoints, slow.waypoints)
        assert fast.apf_fallbacks == slow.apf_fallbacks
        prepared = g.prepare(robot_radius=opts["robot_radius"], inflation_radius=opts["inflation_radius"],
                             cost_scaling_factor=0.5)
        options = planner.PlanOptions(**opts)
        budget = planner.path_cost(prepared, fast.grid_path, opts["cost_travel_multiplier"])
        for kwargs in ({}, {"max_cost": budget}, {"max_cost": budget, "max_length": fast.grid_path_length}):
            a = smoothing.smooth_apf(prepared, fast.key_nodes, options, **kwargs)
            with monkeypatch.context() as m:
                m.setattr(smoothing._LegRunner, "compiled", False)
                b = smoothing.smooth_apf(prepared, fast.key_nodes, options, **kwargs)
            np.testing.assert_array_equal(a.waypoints, b.waypoints)
            assert a.fallbacks == b.fallbacks
        assert prepared.costed
        compared += 1
        fell_back += fast.apf_fallbacks > 0
    assert compared >= 6 and fell_back >= 1  # the fallback paths are exercised


def test_compiled_costed_legs_equal_the_python_leg_loop_on_milan(movingai, monkeypatch):
    """The benchmark's costmap on Milan_1_1024 (long legs, redos and fallbacks; queries 132 and 181 once told
    Python's math.hypot from the kernels' C hypot): compiled and Python legs agree to the bit."""
    from planner import smoothing
    from tests.conftest import read_scen

    grid = planner.load_map(movingai / "Milan_1_1024.map")
    queries = read_scen(movingai / "Milan_1_1024.map.scen")
    opts = dict(inflation_radius=5.0, cost_scaling_factor=0.5, cost_travel_multiplier=2.0)
    fell_back = 0
    for s, g, _ in queries[132:133] + queries[181:182] + queries[::25]:
        fast = planner.plan(grid, s, g, **opts)
        with monkeypatch.context() as m:
            m.setattr(smoothing._LegRunner, "compiled", False)
            slow = planner.plan(grid, s, g, **opts)
        np.testing.assert_array_equal(fast.waypoints, slow.waypoints)
        assert fast.apf_fallbacks == slow.apf_fallbacks
        fell_back += fast.apf_fallbacks > 0
    assert fell_back >= 2


@pytest.mark.parametrize("seed", range(4))
def test_a_leg_tracks_its_cost_as_polyline_cost_sums_it_and_stops_once_over_its_peak(seed):
    """kernels.apf_leg with a peak limit: the cost sums of the points it wrote are polyline_cost's of the leg
    (from where it began), to the bit; it stops (REJECTED) only once a cell costlier than the limit is passed,
    and the same leg without the limit runs through such a cell before it ends the way it would have."""
    from planner.smoothing import _STALL_STEPS, _steering_limits

    g = rooms(seed)
    prepared = g.prepare(inflation_radius=6.0, cost_scaling_factor=0.5)
    field, passable, costs = prepared.field, prepared.passable, prepared.costs
    o = planner.PlanOptions()
    gains = (o.attractive_gain, o.repulsive_gain, o.influence_distance, o.goal_exponent, o.step_size,
             o.switch_radius)
    turn = float(_steering_limits(o.max_turn_deg)[0])
    rng = np.random.default_rng(seed)
    cells = np.argwhere(passable != 0)
    rejected = 0
    for _ in range(60):
        (py, px), (gy, gx), (ny, nx) = cells[rng.integers(len(cells), size=3)]
        limit = int(rng.choice([0, 20, 60, 120, 252]))
        heading = rng.normal(size=2)
        heading /= np.hypot(*heading)
        args = (float(px), float(py), heading[0], heading[1], float(gx), float(gy), float(nx), float(ny),
                bool(rng.random() < 0.5), *gains, turn, _STALL_STEPS, 400)
        out = np.empty((800, 2))
        free_run = np.empty((800, 2))
        status, count, *_, integral, length, worst = k.apf_leg(field, passable, 0.0, *args, out, costs, limit)
        plain, plain_count, *_ = k.apf_leg(field, passable, -1.0, *args, free_run, k.NO_COSTS, -1)
        leg = np.concatenate([[[px, py]], out[:count]]).astype(np.float64)
        assert (integral, length, worst) == k.polyline_cost(costs, leg)
        if status == k.REJECTED:
            rejected += 1
            assert worst > limit and plain_count >= count
            np.testing.assert_array_equal(free_run[:count], out[:count])  # the same leg, stopped there
        else:
            assert status == plain and count == plain_count
            np.testing.assert_array_equal(free_run[:count], out[:count])
            if status != k.ARRIVED and count > 0:  # every step but an arrival's last is checked
                assert worst <= limit
    assert rejected >= 5


@settings(max_examples=80, deadline=None)
@given(grids_with_endpoints(max_side=14), st.sampled_from([0.0, 1.0]), st.sampled_from([1.0, 3.0]),
       st.integers(0, 2**31))
def test_the_cost_of_a_grid_path_is_the_polyline_cost_of_its_centres_to_the_bit(case, radius, multiplier, seed):
    # metrics.path_cost takes a grid path (int32 cells) without the float copy (kernels.polyline_cost_cells)
    planned = costed_grid_path(case, radius, 4.0, multiplier)
    if planned is None:
        return
    prepared, path = planned
    costs = prepared.padded_costs()
    rng = np.random.default_rng(seed)
    jumpy = path[np.sort(rng.choice(len(path), size=min(len(path), 4), replace=False))]  # key-cell-like steps
    for cells in (path, np.ascontiguousarray(jumpy, dtype=np.int32), np.ascontiguousarray(path[::-1])):
        if len(cells) < 2:
            continue
        want = k.polyline_cost(costs, cells.astype(np.float64) + 1.0)
        assert k.polyline_cost_cells(costs, cells) == want
        assert planner.cost_stats(prepared, cells, multiplier) == planner.cost_stats(prepared, cells.astype(float),
                                                                                       multiplier)


@pytest.mark.parametrize("seed", range(3))
def test_a_short_segment_in_free_cells_costs_what_the_walk_says(seed):
    """kernels.segment_cost answers a short segment whose bounding box's cells are all free without the walk:
    the same (integral, length, largest cost) to the bit, on APF-like steps, ones ending on cell boundaries and
    corners, and ones near costed cells."""
    g = rooms(seed)
    costs = g.prepare(inflation_radius=4.0, cost_scaling_factor=0.5).padded_costs()
    h, w = costs.shape
    rng = np.random.default_rng(seed)
    shortcut = 0
    for _ in range(4000):
        ax, ay = rng.uniform(1.0, [w - 2.0, h - 2.0])
        if rng.random() < 0.3:  # on a boundary or a corner
            ax, ay = np.floor([ax, ay]) + 0.5 * rng.integers(0, 2, size=2)
        angle = rng.uniform(0, 2 * np.pi)
        step = rng.choice([1.0, 0.5, rng.uniform(0, 1.5)])
        bx, by = ax + step * np.cos(angle), ay + step * np.sin(angle)
        if rng.random() < 0.2:
            bx, by = np.floor([bx, by]) + 0.5
        got = k.segment_cost(costs, ax, ay, bx, by)
        if got[1] == 0.0:
            continue
        assert got == k.segment_cost_walk(costs, ax, ay, bx, by), (ax, ay, bx, by)
        shortcut += got[2] == 0
    assert shortcut > 1000  # the free case is exercised
