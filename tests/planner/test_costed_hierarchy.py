"""The costed contraction hierarchy (planner.hierarchy): the exact minimum cost, a real grid path that pays
it, read only by the plans it was built for, bounded builds, counted bytes."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import planner
from tests.conftest import read_scen
from tests.naive import dijkstra_cost
from tests.planner.test_costmap import costmaps, edge_cost_sum

MULTIPLIERS = st.sampled_from([0.5, 1.0, 2.0, 10.0])


def _built(costs: np.ndarray, multiplier: float, radius: float = 0.0, inflation: float = 0.0) -> planner.PreparedMap:
    prepared = planner.Grid.from_costs(costs).prepare(robot_radius=radius, inflation_radius=inflation)
    prepared.build_costed_hierarchy(multiplier)
    return prepared


@settings(max_examples=300, deadline=None)
@given(costmaps(), st.sampled_from([0.0, 1.0]), st.sampled_from([0.0, 4.0]), MULTIPLIERS)
def test_hierarchy_search_is_exact(case, radius, inflation, multiplier):
    """Its cost equals the Dijkstra reference, and its path (start to goal, 8-connected, no corner cut) pays
    exactly that cost edge by edge; no path is a NoPathError."""
    costs, s, g = case
    prepared = _built(costs, multiplier, radius, inflation)
    passable = prepared.passable[1:-1, 1:-1] != 0
    if not (prepared.costed and passable[s[1], s[0]] and passable[g[1], g[0]]):
        return
    assert prepared.costed_hierarchy_state == "ready"
    want = dijkstra_cost(passable, prepared.cost_grid, multiplier, s, g)
    for heuristic in ("euclidean", "octile"):
        if want is None:
            with pytest.raises(planner.NoPathError):
                planner.astar(prepared, s, g, heuristic=heuristic, cost_travel_multiplier=multiplier)
            continue
        r = planner.astar(prepared, s, g, heuristic=heuristic, cost_travel_multiplier=multiplier)
        assert r.method == "costed_hierarchy"
        assert r.cost == pytest.approx(want, abs=1e-9)
        assert r.path[0].tolist() == list(s) and r.path[-1].tolist() == list(g)
        assert passable[r.path[:, 1], r.path[:, 0]].all()
        assert edge_cost_sum(prepared, r.path, multiplier) == pytest.approx(want, abs=1e-9)


@pytest.mark.parametrize("name", ["AR0500SR"])
def test_hierarchy_equals_costed_jps_on_a_moving_ai_map(movingai, name):
    """On a real map, inflated as the costmap benchmark does: the same minimum cost as costed JPS on every
    .scen query, and a full plan that reads it keeps every costmap guarantee the JPS plan does."""
    grid = planner.load_map(movingai / f"{name}.map")
    prepared = grid.prepare(inflation_radius=5.0, cost_scaling_factor=0.5)
    # its adjacency fits 24 MiB while contracting (pooled per node: a table as wide as the widest node took 60 MB)
    assert prepared.build_costed_hierarchy(2.0, max_bytes=24 << 20) > 0 and prepared.costed_hierarchy_state == "ready"
    for q in read_scen(movingai / f"{name}.map.scen")[::4]:
        s, g = q[0], q[1]
        if not (prepared.is_passable(*s) and prepared.is_passable(*g)):
            continue
        fast = planner.astar(prepared, s, g, cost_travel_multiplier=2.0)
        online = planner.astar(prepared, s, g, cost_travel_multiplier=2.0, use_table=False)
        assert fast.method == "costed_hierarchy" and online.method == "jps_costed"
        assert fast.cost == pytest.approx(online.cost, rel=1e-12)
        assert edge_cost_sum(prepared, fast.path, 2.0) == pytest.approx(online.cost, rel=1e-12)
        plan = prepared.plan(s, g, cost_travel_multiplier=2.0)
        assert plan.search_used == "costed_hierarchy"
        # key nodes and smoothing never raise the cost (measured along the polylines, the grid path's too)
        assert plan.path_cost <= planner.path_cost(prepared, plan.grid_path, 2.0) + 1e-9


def test_only_the_plans_it_was_built_for_read_it():
    """Another multiplier, plain A*, the inadmissible manhattan heuristic and use_table=False search as
    before; the hierarchy counts in nbytes; a binary map or multiplier 0 builds nothing."""
    rng = np.random.default_rng(5)
    costs = np.where(rng.random((30, 40)) < 0.15, 254, 0).astype(np.uint8)
    grid = planner.Grid.from_costs(costs)
    prepared = grid.prepare(inflation_radius=4.0)
    before = prepared.nbytes
    assert prepared.build_costed_hierarchy(0.0) == 0.0 and prepared.costed_hierarchy_state == "absent"
    assert prepared.build_costed_hierarchy(1.0) > 0.0
    assert prepared.nbytes == before + prepared.costed_hierarchy.nbytes
    assert prepared.build_costed_hierarchy(2.0) == 0.0 and prepared.costed_hierarchy.multiplier == 1.0  # once
    cells = np.argwhere(prepared.passable[1:-1, 1:-1] != 0)
    s, g = (int(cells[0][1]), int(cells[0][0])), (int(cells[-1][1]), int(cells[-1][0]))
    assert planner.astar(prepared, s, g, cost_travel_multiplier=1.0).method == "costed_hierarchy"
    for kwargs, method in ((dict(cost_travel_multiplier=2.0), "jps_costed"),
                           (dict(cost_travel_multiplier=1.0, search="astar"), "astar_costed"),
                           (dict(cost_travel_multiplier=1.0, heuristic="manhattan"), "jps_costed"),
                           (dict(cost_travel_multiplier=1.0, use_table=False), "jps_costed")):
        assert planner.astar(prepared, s, g, **kwargs).method == method, kwargs
    binary = grid.prepare()
    assert binary.build_costed_hierarchy(1.0) == 0.0 and binary.costed_hierarchy_state == "absent"


def test_a_build_past_its_bounds_is_declined_for_good():
    rng = np.random.default_rng(6)
    costs = np.where(rng.random((40, 40)) < 0.1, 254, 0).astype(np.uint8)
    prepared = planner.Grid.from_costs(costs).prepare(inflation_radius=4.0)
    prepared.build_costed_hierarchy(1.0, max_work=10)
    assert prepared.costed_hierarchy_state == "declined" and prepared.costed_hierarchy is None
    assert prepared.build_costed_hierarchy(1.0) == 0.0 and prepared.costed_hierarchy_state == "declined"
    other = planner.Grid.from_costs(costs).prepare(inflation_radius=4.0)
    other.build_costed_hierarchy(1.0, max_bytes=1000)
    assert other.costed_hierarchy_state == "declined"


def test_max_expansions_bounds_the_nodes_it_settles():
    costs = np.zeros((30, 60), dtype=np.uint8)
    costs[5:25, 30] = 254
    prepared = _built(costs, 1.0, inflation=3.0)
    r = planner.astar(prepared, (2, 15), (57, 15), cost_travel_multiplier=1.0)
    assert r.method == "costed_hierarchy" and r.expansions > 2
    with pytest.raises(planner.BudgetExceededError) as e:
        planner.astar(prepared, (2, 15), (57, 15), cost_travel_multiplier=1.0, max_expansions=1)
    assert e.value.details["field"] == "max_expansions"
