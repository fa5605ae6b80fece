import math

import numpy as np
import pytest
from hypothesis import given, settings

import planner
from bench.checker import corner_cuts
from tests.naive import dijkstra_length
from tests.planner.strategies import grids_with_endpoints

SQ2 = math.sqrt(2)


def grid(rows: list[str]) -> planner.Grid:
    return planner.load_map(np.array([[c == "." for c in r] for r in rows]))


@pytest.mark.parametrize("search", ["jps", "astar"])
def test_open_grid_diagonal(search):
    g = grid(["....."] * 5)
    r = planner.astar(g, (0, 0), (4, 4), search=search)
    assert r.path.tolist() == [[i, i] for i in range(5)]


@pytest.mark.parametrize("search", ["jps", "astar"])
def test_no_corner_cutting(search):
    g = grid([".#",
              "#."])
    with pytest.raises(planner.NoPathError):
        planner.astar(g, (0, 0), (1, 1), search=search)
    g = grid(["..",
              "#."])
    r = planner.astar(g, (0, 0), (1, 1), search=search)
    assert planner.path_length(r.path) == pytest.approx(2.0)  # around, not through the corner


@pytest.mark.parametrize("search", ["jps", "astar"])
def test_wall_detour_exact_length(search):
    g = grid(["......",
              "..#...",
              "..#...",
              "..#...",
              "......"])
    r = planner.astar(g, (0, 2), (5, 2), search=search)
    assert planner.path_length(r.path) == pytest.approx(dijkstra_length(g.free, (0, 2), (5, 2)))
    # (0,2) (1,1) (1,0) (2,0) (3,0) (4,1) (5,2): the wall's ends forbid the diagonals next to it
    assert planner.path_length(r.path) == pytest.approx(3 + 3 * SQ2)
    assert r.path[0].tolist() == [0, 2] and r.path[-1].tolist() == [5, 2]


def test_start_equals_goal():
    g = grid(["..."])
    r = planner.plan(g, (1, 0), (1, 0))
    assert r.grid_path.tolist() == [[1, 0]]
    assert r.waypoints.tolist() == [[1.0, 0.0]]
    assert r.path_length == 0


@settings(max_examples=150, deadline=None)
@given(grids_with_endpoints())
def test_optimal_against_dijkstra(case):
    free, s, g = case
    m = planner.load_map(free)
    want = dijkstra_length(free, s, g)
    for search in ("jps", "astar"):
        for heuristic in ("euclidean", "octile"):
            if want is None:
                with pytest.raises(planner.NoPathError):
                    planner.astar(m, s, g, heuristic=heuristic, search=search)
                continue
            r = planner.astar(m, s, g, heuristic=heuristic, search=search)
            assert planner.path_length(r.path) == pytest.approx(want, abs=1e-9)
            assert corner_cuts(free, r.path) == 0
            assert r.path[0].tolist() == list(s) and r.path[-1].tolist() == list(g)
            assert free[r.path[:, 1], r.path[:, 0]].all()
    if want is not None:  # manhattan overestimates: valid, never shorter than optimal
        r = planner.astar(m, s, g, heuristic="manhattan", search="astar")
        assert planner.path_length(r.path) >= want - 1e-9
        assert corner_cuts(free, r.path) == 0


def test_manhattan_can_be_longer():
    # the paper's "conventional A*": its heuristic is inadmissible on an 8-connected grid
    rng = np.random.default_rng(3)
    free = rng.random((60, 60)) > 0.3
    free[0, 0] = free[59, 59] = True
    m = planner.load_map(free)
    longer = 0
    pairs = [((0, 0), (59, 59))] + [(tuple(map(int, rng.integers(0, 60, 2))), tuple(map(int, rng.integers(0, 60, 2))))
                                    for _ in range(40)]
    for s, g in pairs:
        if not (free[s[1], s[0]] and free[g[1], g[0]]):
            continue
        try:
            best = planner.astar(m, s, g, heuristic="octile")
        except planner.NoPathError:
            continue
        man = planner.astar(m, s, g, heuristic="manhattan", search="astar")
        longer += planner.path_length(man.path) > planner.path_length(best.path) + 1e-9
    assert longer > 0


def test_deterministic():
    rng = np.random.default_rng(7)
    free = rng.random((80, 80)) > 0.2
    free[np.arange(80), np.arange(80)] = True  # keep the diagonal open so a path exists
    m = planner.load_map(free)
    a = planner.plan(m, (0, 0), (79, 79))
    b = planner.plan(planner.load_map(free.copy()), (0, 0), (79, 79))
    np.testing.assert_array_equal(a.grid_path, b.grid_path)
    np.testing.assert_array_equal(a.waypoints, b.waypoints)


# ---- every error code


def test_error_codes():
    g = grid(["....",
              ".##.",
              "....",
              "####",
              "...."])
    cases = [
        (dict(start=(4, 0), goal=(0, 0)), planner.StartOutsideMapError, "start_outside_map", "start [4, 0]"),
        (dict(start=(0, 0), goal=(0, -1)), planner.GoalOutsideMapError, "goal_outside_map", "4x5"),
        (dict(start=(1, 1), goal=(0, 0)), planner.StartOccupiedError, "start_occupied", "start [1, 1]"),
        (dict(start=(0, 0), goal=(2, 1)), planner.GoalOccupiedError, "goal_occupied", "goal [2, 1]"),
        (dict(start=(0, 0), goal=(0, 4)), planner.NoPathError, "no_path", "no path"),
    ]
    for kwargs, cls, code, needle in cases:
        with pytest.raises(cls, match=needle.replace("[", r"\[")) as info:
            planner.plan(g, **kwargs)
        assert info.value.code == code
        assert isinstance(info.value, planner.PlannerError)


def test_budgets():
    free = np.ones((300, 300), dtype=bool)
    free[:-2, 3::7] = False  # a comb: the search has to visit most of the map
    m = planner.load_map(free)
    with pytest.raises(planner.BudgetExceededError, match="max_expansions=5") as info:
        planner.plan(m, (0, 0), (299, 299), max_expansions=5, search="astar")
    assert info.value.code == "budget_exceeded"
    with pytest.raises(planner.BudgetExceededError, match="timeout_s"):
        planner.plan(m, (0, 0), (299, 299), timeout_s=1e-7, search="astar")
    # a budget that suffices changes nothing
    r = planner.plan(m, (0, 0), (299, 299), max_expansions=10**7, timeout_s=60)
    assert r.grid_path_length == pytest.approx(planner.plan(m, (0, 0), (299, 299)).grid_path_length)


@pytest.mark.parametrize("kwargs, field", [
    (dict(heuristic="dijkstra"), "heuristic"),
    (dict(search="bfs"), "search"),
    (dict(smoothing="spline"), "smoothing"),
    (dict(robot_radius=-1.0), "robot_radius"),
    (dict(robot_radius=float("nan")), "robot_radius"),
    (dict(step_size=0.0), "step_size"),
    (dict(step_size=1e-9), "step_size"),  # its leg buffers would take gigabytes: a MemoryError, once
    (dict(max_expansions=0), "max_expansions"),
    (dict(timeout_s=float("inf")), "timeout_s"),
    (dict(goal_exponent=0.5), "goal_exponent"),
    (dict(bogus=1), "bogus"),
])
def test_invalid_options(kwargs, field):
    g = grid(["..."])
    with pytest.raises(planner.InvalidArgumentError) as info:
        planner.plan(g, (0, 0), (2, 0), **kwargs)
    assert info.value.code == "invalid_argument"
    assert info.value.details["field"] == field
    assert field in str(info.value)


@pytest.mark.parametrize("point", [(0.5, 0), (float("nan"), 0), (float("inf"), 0), (0,), "ab", None, (True, 0)])
def test_invalid_points(point):
    g = grid(["..."])
    with pytest.raises(planner.InvalidArgumentError, match="start"):
        planner.plan(g, point, (2, 0))


@pytest.mark.parametrize("point", [(10**30, 0), (1e300, 0), (-(10**30), 5), (2**40, 0)])
def test_huge_points_are_outside(point):
    g = grid(["..."])
    with pytest.raises(planner.StartOutsideMapError, match="outside the map"):
        planner.plan(g, point, (2, 0))


def test_a_paused_jps_search_finds_the_same_shortest_length(movingai, monkeypatch):
    """JPS expands a jump point whose f is no more than its parent's at once, from a small stack; a pause
    (the interrupt and clock check every _CLOCK_CHUNK expansions, as in the service) puts that stack back
    into the heap. Paused every 5 expansions on random clutter, online and with the uniform landmarks: the
    same lengths as unpaused, and the .scen optimum."""
    from planner import search as search_module
    from tests.conftest import read_scen

    prepared = planner.load_map(movingai / "random512-20-0.map").prepare()
    queries = read_scen(movingai / "random512-20-0.map.scen")[::40]
    for landmarks in (False, True):
        if landmarks:
            prepared.build_uniform_landmarks(keep="always")
        whole = [planner.astar(prepared, s, g) for s, g, _ in queries]
        monkeypatch.setattr(search_module, "_CLOCK_CHUNK", 5)
        search_module.set_interrupt(lambda: False)
        try:
            paused = [planner.astar(prepared, s, g) for s, g, _ in queries]
        finally:
            search_module.set_interrupt(None)
            monkeypatch.undo()
        assert {r.method for r in paused} == {"jps_landmarks" if landmarks else "jps"}
        assert [r.cost for r in paused] == pytest.approx([r.cost for r in whole], rel=1e-12)
        assert [r.cost for r in paused] == pytest.approx([opt for _, _, opt in queries], rel=1e-9)
