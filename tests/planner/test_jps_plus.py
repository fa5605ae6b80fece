"""JPS+ (planner.jps_plus): exact, the same search as online JPS, counted in the map's bytes, built once."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from hypothesis import given, settings

import planner
from planner import _kernels as k
from planner import jps_plus
from planner.search import _workspace
from tests.naive import dijkstra_length
from tests.planner.strategies import grids_with_endpoints


def _run(prepared, start, goal, table):
    ws = _workspace(prepared.passable.size)
    gen = ws.next_generation()
    args = (prepared.node(start), prepared.node(goal), k.H_EUCLIDEAN, ws.g, ws.parent, ws.stamp, gen, ws.heap_f,
            ws.heap_h, ws.heap_n, -1, 2**62, k.NO_UNIFORM_LANDMARKS, k.NO_UNIFORM_GOAL, k.NO_ACTIVE)
    if table is None:
        status, _, expansions = k.jps_run(prepared.passable, k.NO_JUMP_TABLE, *args)
    else:
        status, _, expansions = k.jps_run(prepared.passable, table, *args)
    if status != k.FOUND:
        return None, expansions
    return k.trace_path(ws.parent, prepared.node(goal), prepared.passable.shape[1]), expansions


@settings(max_examples=300, deadline=None)
@given(grids_with_endpoints(max_side=16))
def test_same_search_as_online_jps_and_optimal(case):
    free, s, g = case
    prepared = planner.load_map(free).prepare()
    table, _ = jps_plus.build_jump_table(prepared.passable)
    online, online_exp = _run(prepared, s, g, None)
    plus, plus_exp = _run(prepared, s, g, table)
    assert plus_exp == online_exp
    best = dijkstra_length(free, s, g)
    if best is None:
        assert online is None and plus is None
        return
    assert plus.tolist() == online.tolist()
    assert planner.path_length(plus) == pytest.approx(best)


def test_plan_builds_and_uses_the_table():
    free = np.ones((60, 80), dtype=bool)
    free[10:50, 40] = False
    grid = planner.load_map(free)
    prepared = grid.prepare()
    planner.plan(grid, (5, 30), (75, 30), preprocess="off")  # the lazy arrays a plan computes, before
    before, grid_before = prepared.nbytes, grid.nbytes
    first = planner.plan(grid, (5, 30), (75, 30), preprocess="build")
    assert first.search_used == "jps+" and first.timings["preprocess"] > 0
    assert prepared.jump_table_state == "ready"
    added = jps_plus.table_nbytes(prepared.passable.shape)
    assert added == 8 * 62 * 82 * 2  # int16 entries
    assert prepared.nbytes == before + added and grid.nbytes == grid_before + added  # the cache counts it
    again = planner.plan(grid, (5, 30), (75, 30))  # "use": the ready table, nothing built
    assert again.search_used == "jps+" and again.timings["preprocess"] == 0.0
    off = planner.plan(grid, (5, 30), (75, 30), preprocess="off")
    assert off.search_used == "jps"
    assert off.grid_path.tolist() == again.grid_path.tolist() == first.grid_path.tolist()
    assert prepared.build_jump_table() == 0.0  # built once


def test_costed_search_never_reads_the_table():
    costs = np.zeros((20, 20), dtype=np.uint8)
    costs[5:15, 5:15] = 100
    grid = planner.Grid.from_free(np.ones((20, 20), dtype=bool)).with_costs(costs)
    r = planner.plan(grid, (0, 10), (19, 10), preprocess="off", cost_travel_multiplier=2.0)
    assert r.search_used == "jps_costed" and r.timings["preprocess"] == 0.0
    # "build" on a costed plan builds the landmark table (planner.landmarks), never a JPS+ table
    built = planner.plan(grid, (0, 10), (19, 10), preprocess="build", cost_travel_multiplier=2.0)
    assert built.search_used == "jps_costed_landmarks" and built.timings["preprocess"] > 0.0
    assert grid.prepare().jump_table_state == "absent" and built.grid_path_cost == pytest.approx(r.grid_path_cost)


def test_declined_where_it_would_not_pay():
    rng = np.random.default_rng(3)
    clutter = planner.load_map(rng.random((120, 120)) >= 0.3).prepare()
    seconds = clutter.build_jump_table(keep="if_worth")
    assert seconds > 0 and clutter.jump_table_state == "declined" and clutter.jump_table is None
    assert clutter.build_jump_table(keep="if_worth") == 0.0  # never rebuilt
    assert jps_plus.mean_scan(jps_plus.build_jump_table(clutter.passable)[0], clutter.passable) \
        < jps_plus.MIN_MEAN_SCAN
    rooms = planner.load_map(np.ones((120, 120), dtype=bool)).prepare()
    rooms.build_jump_table(keep="if_worth")
    assert rooms.jump_table_state == "ready"


def test_built_in_a_thread_while_plans_run():
    free = np.ones((300, 300), dtype=bool)
    free[50:250, 150] = False
    grid = planner.load_map(free)
    prepared = grid.prepare()
    worker = threading.Thread(target=prepared.build_jump_table)
    worker.start()
    lengths = {planner.plan(grid, (10, 150), (290, 150)).grid_path_length for _ in range(20)}
    worker.join(30)
    assert prepared.jump_table_state == "ready"
    assert planner.plan(grid, (10, 150), (290, 150)).search_used == "jps+"
    assert len(lengths) == 1


def test_bad_option_values_name_the_field():
    with pytest.raises(planner.InvalidArgumentError) as e:
        planner.PlanOptions(preprocess="always")
    assert e.value.details["field"] == "preprocess"
    with pytest.raises(planner.InvalidArgumentError) as e:
        planner.PlanOptions(key_nodes="theta")
    assert e.value.details["field"] == "key_nodes"
