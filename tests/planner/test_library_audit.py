"""Bad input to the public library API (found by the session-12 library audit): every refusal is a
PlannerError naming the argument and its value, never a segfault, a hang, a raw TypeError/IndexError or a
silently wrong answer."""

import numpy as np
import pytest

import planner
from planner import InvalidArgumentError


def _map() -> planner.Grid:
    free = np.ones((20, 30), dtype=bool)
    free[5:15, 10] = False  # a wall at x = 10, rows 5-14
    return planner.Grid.from_free(free)


def _costed() -> planner.Grid:
    costs = np.zeros((20, 30), dtype=np.uint8)
    costs[5:15, 10] = 254
    costs[:, 20] = 100
    return planner.Grid.from_costs(costs)


def test_imported_from_this_tree():
    assert "planner" in planner.__file__


@pytest.mark.parametrize("method", ["greedy", "refined", "taut"])
@pytest.mark.parametrize(("path", "field"), [
    ([[0, 0], [np.nan, 1], [2, 2]], "path[1]"),          # cast to int32: the kernels read far outside the map
    ([[0, 0], [1, 1], [100, 100], [2, 2]], "path[2]"),    # off the map: read outside the mask, unnoticed
    ([[0, 0], [1, 1], [-50, 3], [2, 2]], "path[2]"),
    ([[0, 0], [0.5, 1], [2, 2]], "path[1]"),             # truncated to a cell before
    ([[9, 8], [10, 8], [11, 8]], "path[1]"),              # through the wall: "key nodes" through it
])
def test_key_nodes_refuse_paths_that_are_not_usable_cells_of_the_map(path, field, method):
    with pytest.raises(InvalidArgumentError) as err:
        planner.key_nodes(_map(), np.array(path, dtype=np.float64), method=method)
    assert err.value.details["field"] == field


def test_costed_key_nodes_refuse_an_off_map_cell():
    with pytest.raises(InvalidArgumentError) as err:
        planner.key_nodes(_costed().prepare(), np.array([[0, 0], [1, 1], [500, 500], [2, 2]]),
                          cost_travel_multiplier=1.0)
    assert err.value.details["field"] == "path[2]"


@pytest.mark.parametrize("path", [np.zeros((0, 2)), np.zeros(3), "abc", None])
def test_key_nodes_refuse_a_malformed_path(path):
    with pytest.raises(InvalidArgumentError) as err:
        planner.key_nodes(_map(), path)
    assert err.value.details["field"] == "path"


def test_key_nodes_of_a_planned_path_are_unchanged():
    g = _map()
    path = planner.astar(g, (0, 0), (29, 19)).path
    for method in ("greedy", "refined", "taut"):
        assert np.array_equal(planner.key_nodes(g, path, method=method),
                              planner.key_nodes(g, path.tolist(), method=method))


@pytest.mark.parametrize(("a", "b", "field"), [(("a", 0), (1, 1), "points"), ((0,), (1, 1), "a"),
                                               ((0, 0), 5, "b"), ((0, 0), (np.nan, 1), "points[1]")])
def test_line_of_sight_refuses_what_is_not_a_point(a, b, field):
    with pytest.raises(InvalidArgumentError) as err:
        planner.line_of_sight(_map(), a, b)
    assert err.value.details["field"] == field


def test_line_of_sight_far_off_the_map_is_blocked():
    g = _map()
    assert not planner.line_of_sight(g, (0.5, 0), (1e300, 5))
    assert not planner.line_of_sight(g, (0.5, 0), (1e18, -1e18))
    assert planner.line_of_sight(g, (0, 0), (5, 3))
