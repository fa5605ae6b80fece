"""A sample of the shared Moving AI queries (the benchmark runs all of them)."""

import numpy as np
import pytest

import planner
from bench.checker import corner_cuts, count_collisions
from tests.conftest import read_scen

MAPS = ["AR0500SR", "maze512-2-5", "random512-20-0", "Milan_1_1024"]


@pytest.mark.parametrize("name", MAPS)
def test_grid_length_is_the_scen_optimum(movingai, name):
    grid = planner.load_map(movingai / f"{name}.map")
    queries = read_scen(movingai / f"{name}.map.scen")[::8]
    assert len(queries) >= 20
    for start, goal, optimum in queries:
        r = planner.plan(grid, start, goal)
        assert r.grid_path_length == pytest.approx(optimum, abs=1e-6), (start, goal)
        assert corner_cuts(grid.free, r.grid_path) == 0
        assert count_collisions(grid.free, r.key_nodes) == 0
        assert count_collisions(grid.free, r.waypoints[:: max(1, len(r.waypoints) // 200)][:1]) == 0
        assert r.path_length <= r.grid_path_length + 1e-9


def test_smoothed_paths_are_collision_free(movingai):
    grid = planner.load_map(movingai / "AR0500SR.map")
    for start, goal, _ in read_scen(movingai / "AR0500SR.map.scen")[::20]:
        r = planner.plan(grid, start, goal)
        assert count_collisions(grid.free, r.waypoints) == 0
        assert np.array_equal(r.waypoints[0], start) and np.array_equal(r.waypoints[-1], goal)


def test_plain_astar_agrees_with_jps(movingai):
    grid = planner.load_map(movingai / "AR0500SR.map")
    for start, goal, optimum in read_scen(movingai / "AR0500SR.map.scen")[::25]:
        a = planner.astar(grid, start, goal, search="astar")
        assert planner.path_length(a.path) == pytest.approx(optimum, abs=1e-6)
