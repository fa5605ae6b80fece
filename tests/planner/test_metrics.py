import numpy as np
import pytest

import planner
from planner import max_turn_deg, max_turn_per_px, min_clearance, path_length


def test_path_length():
    assert path_length(np.array([[0, 0], [3, 4], [3, 5]])) == pytest.approx(6.0)
    assert path_length(np.array([[1, 1]])) == 0.0


def test_turns():
    square = np.array([[0, 0], [10, 0], [10, 10]], dtype=float)
    assert max_turn_deg(square) == pytest.approx(90.0)
    assert max_turn_per_px(square) == pytest.approx(90.0)
    straight = np.array([[0, 0], [1, 1], [2, 2], [2, 2]], dtype=float)  # repeated points have no heading
    assert max_turn_deg(straight) == 0.0 and max_turn_per_px(straight) == 0.0
    # a quarter circle sampled every pixel spreads 90 degrees over ~pi*r/2 pixels
    r = 20.0
    t = np.linspace(0, np.pi / 2, int(np.pi * r / 2) + 1)
    arc = np.c_[r * np.cos(t), r * np.sin(t)]
    assert max_turn_per_px(arc) < 4.0 and max_turn_deg(arc) < 4.0


def test_min_clearance():
    free = np.ones((5, 9), dtype=bool)
    free[2, 4] = False
    g = planner.load_map(free)
    assert min_clearance(g, np.array([[0, 2], [2, 2]])) == pytest.approx(1.0)  # (0, 2) is next to the map edge
    assert min_clearance(g, np.array([[4, 1.5]])) == pytest.approx(0.5)  # halfway into the blocked cell
    assert min_clearance(g, np.array([[6.5, 2.0]])) == pytest.approx(2.0)  # between (6,2)=2 and (7,2)=2


@pytest.mark.parametrize("seed", range(6))
def test_answer_metrics_equal_the_metrics_one_by_one(seed):
    """The plan's one compiled call gives every metric bit for bit as the public functions do, on costed and
    binary maps, with points off the map (clipped for clearance), repeats and single points."""
    from planner.metrics import answer_metrics, cost_stats, path_clearance, turn_summary
    from planner.poses import headings_from_tangents, path_headings

    rng = np.random.default_rng(seed)
    free = rng.random((30, 40)) > 0.2
    grid = planner.load_map(free)
    prepared = grid.prepare(robot_radius=0.0, inflation_radius=4.0) if seed % 2 else grid.prepare()
    n = int(rng.integers(1, 12))
    points = rng.uniform(-2.0, 42.0, size=(n, 2))
    if n > 2:
        points[1] = points[0]  # a repeated point has no heading
    keys = points[:: max(1, n // 3)]
    m = float(rng.choice([0.0, 1.5]))
    got = answer_metrics(prepared, points, keys, m, origin_yaw=0.25)
    assert (got.path_cost, got.mean_cost, got.max_cost) == cost_stats(prepared, points, m)
    assert (got.max_turn_deg, got.max_turn_per_px) == turn_summary(points)
    assert (got.key_path_length, got.path_length) == (path_length(keys), path_length(points))
    assert got.min_clearance == path_clearance(prepared, points)
    for goal_yaw, final in [(None, False), (1.0, False), (1.0, True)]:
        want = path_headings(points, start_yaw=0.5, goal_yaw=goal_yaw, origin_yaw=0.25,
                             use_final_approach_orientation=final)
        mine = headings_from_tangents(got.tangent_yaws.copy(), got.moving, start_yaw=0.5, goal_yaw=goal_yaw,
                                      use_final_approach_orientation=final)
        assert np.array_equal(mine, want)


@pytest.mark.parametrize("seed", range(4))
def test_a_grid_path_s_length_is_its_float_copy_s(seed):
    # path_length takes a search's int32 path without a float copy: the same value to the bit
    rng = np.random.default_rng(seed)
    free = rng.random((70, 90)) > 0.3
    cells = np.argwhere(free)
    grid = planner.load_map(free)
    for _ in range(10):
        (sy, sx), (gy, gx) = cells[rng.integers(len(cells), size=2)]
        try:
            path = planner.astar(grid, (int(sx), int(sy)), (int(gx), int(gy))).path
        except planner.NoPathError:
            continue
        assert path.dtype == np.int32
        assert path_length(path) == path_length(path.astype(np.float64)) == path_length(path.tolist())
