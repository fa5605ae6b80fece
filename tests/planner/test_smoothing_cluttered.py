"""Smoothing on cluttered maps: the early turn check returns what the end rule would, only sooner."""

from __future__ import annotations

import numpy as np
import pytest

import planner
from bench.checker import count_collisions
from planner import smoothing


def _maze_like(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    free = np.ones((81, 81), dtype=bool)
    free[::4, :] = False
    free[:, ::4] = False
    for _ in range(900):  # knock doors into the walls: 3-wide corridors with many corners
        y, x = rng.integers(1, 80, size=2)
        free[y, x] = True
    free[1:-1, 1:-1] |= rng.random((79, 79)) < 0.25
    return free


@pytest.mark.parametrize("seed", range(4))
def test_early_turn_check_changes_no_answer(seed, monkeypatch):
    free = _maze_like(seed)
    grid = planner.load_map(free)
    cells = np.argwhere(free)
    rng = np.random.default_rng(seed + 100)
    stopped_early = 0
    for _ in range(12):
        (sy, sx), (gy, gx) = cells[rng.integers(len(cells), size=2)]
        try:
            early = planner.plan(grid, (int(sx), int(sy)), (int(gx), int(gy)))
        except planner.NoPathError:
            continue
        with monkeypatch.context() as m:
            m.setattr(smoothing, "_TURN_CHECK_FIRST", 10**9)
            late = planner.plan(grid, (int(sx), int(sy)), (int(gx), int(gy)))
        np.testing.assert_array_equal(early.waypoints, late.waypoints)
        assert early.apf_fallbacks == late.apf_fallbacks
        assert count_collisions(free, early.waypoints) == 0
        assert early.path_length <= early.grid_path_length + 1e-9
        stopped_early += early.apf_fallbacks == len(early.key_nodes) - 1
    assert stopped_early >= 1  # the cluttered case is exercised


def test_taut_corners_are_smoothed_through_the_cells_beside_them():
    """A thin wall's end holds two taut key nodes 1 px apart, touching its corners: leaving along a start
    heading no curve reaches them, so the smoother tries the free cells beside them and curves there."""
    import math

    from planner import _taut

    free = np.ones((40, 60), dtype=bool)
    free[10:30, 30] = False
    grid = planner.load_map(free)
    r = planner.plan(grid, (5, 20, math.pi / 2), (55, 20))
    assert r.options.key_nodes == "taut" and len(r.key_nodes) == 4  # both corners of the wall's lower end
    assert r.apf_fallbacks == 0 and len(r.waypoints) > 20
    assert count_collisions(free, r.waypoints) == 0 and r.path_length <= r.grid_path_length + 1e-9
    prepared = grid.prepare()
    guides = prepared.from_padded(_taut.cell_guides(prepared.passable, prepared.to_padded(r.key_nodes), _taut.MARGIN))
    assert guides[1:-1].tolist() == [[29.0, 30.0], [31.0, 30.0]]  # the free cells diagonal to the corners
    assert count_collisions(free, guides) == 0


@pytest.mark.parametrize("seed", range(4))
def test_compiled_legs_equal_the_python_leg_loop(seed, monkeypatch):
    """Uncosted smoothing runs every leg in one compiled call (kernels.apf_path): the same waypoints and
    fallbacks, bit for bit, as the Python leg loop, on cluttered and open maps, with and without a start
    heading and a length budget, for taut and greedy key nodes."""
    free = _maze_like(seed) if seed % 2 else np.random.default_rng(seed).random((60, 90)) > 0.08
    grid = planner.load_map(free)
    cells = np.argwhere(free)
    rng = np.random.default_rng(seed + 200)
    compared = 0
    for i in range(16):
        (sy, sx), (gy, gx) = cells[rng.integers(len(cells), size=2)]
        start = (int(sx), int(sy), float(rng.uniform(-3, 3))) if i % 2 else (int(sx), int(sy))
        options = planner.PlanOptions(key_nodes="greedy" if i % 3 == 0 else "taut")
        try:
            fast = planner.plan(grid, start, (int(gx), int(gy)), options=options)
        except planner.NoPathError:
            continue
        with monkeypatch.context() as m:
            m.setattr(smoothing._LegRunner, "compiled", False)
            slow = planner.plan(grid, start, (int(gx), int(gy)), options=options)
        np.testing.assert_array_equal(fast.waypoints, slow.waypoints)
        assert fast.apf_fallbacks == slow.apf_fallbacks
        free_smooth = smoothing.smooth_apf(grid.prepare(), fast.key_nodes, options)  # no budget
        with monkeypatch.context() as m:
            m.setattr(smoothing._LegRunner, "compiled", False)
            slow_smooth = smoothing.smooth_apf(grid.prepare(), fast.key_nodes, options)
        np.testing.assert_array_equal(free_smooth.waypoints, slow_smooth.waypoints)
        assert free_smooth.fallbacks == slow_smooth.fallbacks
        compared += 1
    assert compared >= 8
