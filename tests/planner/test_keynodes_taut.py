"""Key nodes off the cell centres (key_nodes="taut"): exact sight, never longer than the greedy key nodes,
and within a hair per bend of the exact any-angle optimum under the same sight rule."""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings

import planner
from bench._visibility import any_angle_optimum, wrap_points
from bench.checker import count_collisions
from planner import _taut
from tests.planner.strategies import grids_with_endpoints

#: the most a pulled bend may cost over bending at the corner itself (the point is 1/256 px off it each axis)
_PER_BEND = 2 * math.sqrt(2) * _taut.CORNER_OFFSET


def _exact_clear(free: np.ndarray, a, b) -> bool:
    """In rationals (a float is an exact rational): the segment a-b meets no blocked cell's closed square
    and stays on the map."""
    h, w = free.shape
    ax, ay, bx, by = (Fraction(float(v)) for v in (*a, *b))
    half = Fraction(1, 2)
    for v, hi in ((ax, w), (bx, w), (ay, h), (by, h)):
        if not (-half < v < hi - half):
            return False
    for y, x in np.argwhere(~free):
        lo, hi = Fraction(0), Fraction(1)
        for p, d, c in ((ax, bx - ax, int(x)), (ay, by - ay, int(y))):
            if d == 0:
                if not (c - half <= p <= c + half):
                    lo = Fraction(2)
                continue
            t1, t2 = (c - half - p) / d, (c + half - p) / d
            lo, hi = max(lo, min(t1, t2)), min(hi, max(t1, t2))
        if lo <= hi:
            return False
    return True


@settings(max_examples=150, deadline=None)
@given(grids_with_endpoints(max_side=14))
def test_taut_key_nodes_clear_and_never_longer(case):
    free, s, g = case
    grid = planner.load_map(free)
    try:
        path = planner.astar(grid, s, g).path
    except planner.NoPathError:
        return
    greedy = planner.key_nodes(grid, path, optimal=True, method="greedy")
    taut = planner.key_nodes(grid, path, optimal=True, method="taut")
    assert taut.dtype == np.float64
    assert taut[0].tolist() == list(s) and taut[-1].tolist() == list(g)
    assert planner.path_length(taut) <= planner.path_length(greedy) + 1e-9
    for a, b in zip(taut[:-1], taut[1:]):
        assert _exact_clear(free, a, b)
    assert count_collisions(free, taut) == 0  # the independent checker, with its tolerance, agrees
    # never shorter than the any-angle optimum under the same rule (which also checks the reference)
    best = any_angle_optimum(grid.prepare().passable, wrap_points(grid.prepare().passable), s, g)
    assert planner.path_length(taut) >= best - 1e-9


def test_taut_wraps_a_corner_like_the_optimum():
    free = np.ones((30, 30), dtype=bool)
    free[4:20, 14:17] = False  # a wall; the path from lower left to upper right wraps its lower end
    grid = planner.load_map(free)
    s, g = (2, 27), (27, 2)
    taut = planner.key_nodes(grid, planner.astar(grid, s, g).path, optimal=True, method="taut")
    # the optimum bends at the wall's lower-right corner (16.5, 19.5): through it, straight on to the goal
    corner = np.array([16.5, 19.5])
    optimum = np.hypot(*(corner - s)) + np.hypot(*(np.array(g) - corner))
    assert len(taut) == 3
    assert np.abs(taut[1] - corner).max() <= _taut.CORNER_OFFSET + 1e-12
    assert optimum < planner.path_length(taut) <= optimum + _PER_BEND


@pytest.mark.parametrize("seed", range(5))
def test_taut_is_near_the_exact_optimum_on_random_maps(seed):
    rng = np.random.default_rng(seed)
    free = rng.random((40, 40)) >= 0.2
    grid = planner.load_map(free)
    passable = grid.prepare().passable
    corners = wrap_points(passable)
    cells = np.argwhere(free)
    gaps = []
    for _ in range(20):
        (sy, sx), (gy, gx) = cells[rng.integers(len(cells), size=2)]
        s, g = (int(sx), int(sy)), (int(gx), int(gy))
        try:
            path = planner.astar(grid, s, g).path
        except planner.NoPathError:
            continue
        best = any_angle_optimum(passable, corners, s, g)
        taut = planner.path_length(planner.key_nodes(grid, path, optimal=True, method="taut"))
        refined = planner.path_length(planner.key_nodes(grid, path, optimal=True, method="refined"))
        assert best - 1e-9 <= taut
        gaps.append((taut / best - 1, refined / best - 1))
    taut_gap, refined_gap = np.mean(gaps, axis=0)
    assert taut_gap < 0.25 * refined_gap  # the rubber band closes most of the cell key nodes' gap
    assert taut_gap < 0.01


def test_taut_keeps_the_costed_rule():
    free = np.ones((30, 30), dtype=bool)
    free[10:20, 10:20] = False
    grid = planner.load_map(free)
    prepared = grid.prepare(inflation_radius=6.0)
    path = planner.astar(prepared, (2, 2), (27, 27), cost_travel_multiplier=2.0).path
    costed = planner.key_nodes(prepared, path, cost_travel_multiplier=2.0, method="taut")
    assert costed.dtype == np.int32  # the costed rule: grid cells, never costlier than the grid path
    np.testing.assert_array_equal(costed, planner.key_nodes(prepared, path, cost_travel_multiplier=2.0))
    assert planner.path_cost(prepared, costed, 2.0) <= planner.path_cost(prepared, path, 2.0) + 1e-9


def test_taut_plan_is_clear_and_no_longer_than_the_grid_path():
    rng = np.random.default_rng(7)
    free = rng.random((60, 60)) >= 0.25
    grid = planner.load_map(free)
    cells = np.argwhere(free)
    planned = 0
    for _ in range(15):
        (sy, sx), (gy, gx) = cells[rng.integers(len(cells), size=2)]
        try:
            r = planner.plan(grid, (int(sx), int(sy)), (int(gx), int(gy)))
        except planner.NoPathError:
            continue
        planned += 1
        assert count_collisions(free, r.key_nodes) == 0 and count_collisions(free, r.waypoints) == 0
        assert r.key_path_length <= r.grid_path_length + 1e-9 and r.path_length <= r.grid_path_length + 1e-9
    assert planned >= 5


def _taut_both_ways(free: np.ndarray, s, g) -> None:
    """taut_path with and without the stays_wrapped shortcut: the same points, bit for bit."""
    from planner import _kernels as k

    grid = planner.load_map(free)
    prepared = grid.prepare()
    try:
        path = planner.astar(prepared, s, g).path
    except planner.NoPathError:
        return
    greedy = path[k.key_node_indices(prepared.passable, path, True)].astype(np.float64) + 1.0
    fast = _taut.taut_path(prepared.passable, greedy, 8, _taut.CORNER_OFFSET, _taut.MARGIN, True)
    slow = _taut.taut_path(prepared.passable, greedy, 8, _taut.CORNER_OFFSET, _taut.MARGIN, False)
    np.testing.assert_array_equal(fast, slow)


@settings(max_examples=300, deadline=None)
@given(grids_with_endpoints(max_side=40))
def test_the_wrapped_shortcut_changes_no_point(case):
    # stays_wrapped skips taut_between where it proves the node stays: the result must be the same
    free, s, g = case
    _taut_both_ways(free, s, g)


@pytest.mark.parametrize("seed", range(16))
def test_the_wrapped_shortcut_on_aligned_pillars(seed):
    # pillars on a lattice put many corners on one line: the slivers beside a wrapped corner are then
    # where another corner may sit (the case stays_wrapped must see and leave to taut_between)
    rng = np.random.default_rng(seed)
    free = np.ones((60, 60), dtype=bool)
    step = int(rng.integers(2, 6))
    free[1::step, 1::step] = False
    free[rng.random(free.shape) < 0.03] = False
    cells = np.argwhere(free)
    for _ in range(10):
        (sy, sx), (gy, gx) = cells[rng.integers(len(cells), size=2)]
        _taut_both_ways(free, (int(sx), int(sy)), (int(gx), int(gy)))
