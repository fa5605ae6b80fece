import numpy as np
import pytest
from hypothesis import given, settings

import planner
from bench.checker import count_collisions
from tests.naive import dijkstra_length
from tests.planner.strategies import grids_with_endpoints


def rooms() -> planner.Grid:
    free = np.ones((60, 80), dtype=bool)
    free[18:23, :50] = False
    free[38:43, 30:] = False
    free[5:12, 60:65] = False
    return planner.load_map(free)


def test_plan_result_fields():
    g = rooms()
    r = planner.plan(g, (5, 5), (70, 55))
    assert r.map_id == g.map_id
    assert r.waypoints[0].tolist() == [5.0, 5.0] and r.waypoints[-1].tolist() == [70.0, 55.0]
    assert r.grid_path.shape[1] == 2 and r.key_nodes.shape[1] == 2 and r.waypoints.shape[1] == 2
    assert r.grid_path_length == pytest.approx(dijkstra_length(g.free, (5, 5), (70, 55)))
    assert r.key_path_length <= r.grid_path_length
    assert r.path_length <= r.grid_path_length
    assert r.path_length == pytest.approx(planner.path_length(r.waypoints))
    assert set(r.timings) == {"field", "astar", "keynodes", "smoothing", "metrics", "total", "preprocess"}
    # the total covers every stage, the answer's metrics included: run_time_ms is the whole plan
    stages = sum(r.timings[k] for k in ("field", "astar", "keynodes", "smoothing", "metrics"))
    assert r.timings["metrics"] > 0 and r.timings["total"] >= stages - 1e-9
    assert r.timings["preprocess"] == 0.0 and r.search_used == "jps"  # no table unless asked for
    assert r.run_time_ms == r.timings["total"] >= r.timings["astar"]
    assert count_collisions(g.free, r.waypoints) == 0
    assert r.max_turn_deg < 90 and r.min_clearance >= 0.5
    # the smoothed path turns gradually where the key-node path has corners
    assert r.max_turn_per_px < planner.max_turn_per_px(r.key_nodes)


@pytest.mark.parametrize("world", [False, True])
def test_plan_result_is_the_dataclass_s_own(world):
    """A plan builds its PlanResult without the frozen dataclass's __init__ (planning._plan_result): it must
    be the object PlanResult(**fields) is, every field the same, in the same order, and still frozen."""
    import dataclasses
    import pickle

    free = rooms().free
    g = planner.Grid.from_free(free, resolution=0.05, origin=(1.0, 2.0, 0.3)) if world else planner.load_map(free)
    r = planner.plan(g, (5, 5, 0.5), (70, 55, 1.0))
    want = planner.PlanResult(**{f.name: getattr(r, f.name) for f in dataclasses.fields(planner.PlanResult)})
    assert list(vars(r)) == list(vars(want)) == [f.name for f in dataclasses.fields(planner.PlanResult)]
    for name, value in vars(want).items():
        mine = getattr(r, name)
        assert type(mine) is type(value), name
        assert np.array_equal(mine, value) if isinstance(value, np.ndarray) else mine == value, name
    assert (r.waypoints_world is not None) == world and (r.headings is not None)
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.path_length = 0.0  # type: ignore[misc]
    again = pickle.loads(pickle.dumps(r))
    assert list(vars(again)) == list(vars(r)) and again.path_length == r.path_length
    assert dataclasses.replace(r, apf_fallbacks=7).apf_fallbacks == 7


def test_field_cached_on_grid():
    g = rooms()
    first = planner.plan(g, (5, 5), (70, 55))
    second = planner.plan(g, (5, 5), (70, 55))
    assert not first.field_cached and second.field_cached
    assert second.timings["field"] == 0.0


def test_smoothing_none_returns_key_path():
    g = rooms()
    r = planner.plan(g, (5, 5), (70, 55), smoothing="none")
    np.testing.assert_array_equal(r.waypoints, r.key_nodes.astype(float))
    assert r.apf_fallbacks == 0 and r.path_length == pytest.approx(r.key_path_length)


def test_apf_falls_back_where_it_cannot_turn():
    # a 1-cell-wide zigzag corridor: no room for any curve, every leg falls back to its key segment
    free = np.zeros((9, 9), dtype=bool)
    free[1, 1:8] = True
    free[1:8, 7] = True
    free[7, 1:8] = True
    g = planner.load_map(free)
    r = planner.plan(g, (1, 1), (1, 7))
    assert r.apf_fallbacks >= 1
    assert count_collisions(g.free, r.waypoints) == 0
    assert r.waypoints[-1].tolist() == [1.0, 7.0]


def test_options_object_and_overrides():
    g = rooms()
    opts = planner.PlanOptions(heuristic="octile", smoothing="none")
    a = planner.plan(g, (5, 5), (70, 55), options=opts)
    b = planner.plan(g, (5, 5), (70, 55), options=opts, smoothing="apf")
    assert a.options.heuristic == b.options.heuristic == "octile"
    assert b.options.smoothing == "apf"


@settings(max_examples=120, deadline=None)
@given(grids_with_endpoints(max_side=24))
def test_plans_never_collide(case):
    free, s, g = case
    m = planner.load_map(free)
    for radius in (0.0, 1.0):
        try:
            r = planner.plan(m, s, g, robot_radius=radius)
        except (planner.NoPathError, planner.PointError):
            continue
        usable = m.distance_field() > radius if radius else m.free
        assert count_collisions(usable, r.key_nodes) == 0
        assert count_collisions(usable, r.waypoints) == 0
        assert r.waypoints[0].tolist() == list(s) and r.waypoints[-1].tolist() == list(g)
        assert r.key_path_length <= r.grid_path_length + 1e-9
        assert r.path_length <= r.grid_path_length + 1e-9
