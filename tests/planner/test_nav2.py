"""Costmap semantics on Nav2's own maps: map_circular with its keep-out mask (and a weighted band)."""

import numpy as np
import pytest

import planner

LEFT, RIGHT = (160, 194), (196, 194)  # either side of the keep-out zone between two pillars
INSIDE = (178, 194)


@pytest.fixture(scope="module")
def circular(nav2):
    return planner.load_map(nav2 / "map_circular.yaml")


@pytest.fixture(scope="module")
def keepout(nav2):
    return planner.load_map(nav2 / "map_circular.yaml", mask=nav2 / "keepout_mask.pgm",
                            mask_yaml=nav2 / "keepout_mask.yaml")


def keepout_cells(grid: planner.Grid) -> np.ndarray:
    return (grid.costs == 254) & grid.free  # lethal, but not an obstacle of the map: the mask's


def cells_touched(points: np.ndarray, shape) -> np.ndarray:
    """Cells within which the polyline runs, sampled every 0.05 px (a conservative checker)."""
    out = np.zeros(shape, dtype=bool)
    for a, b in zip(points[:-1], points[1:]):
        n = max(2, int(np.hypot(*(b - a)) / 0.05) + 2)
        p = a + np.linspace(0, 1, n)[:, None] * (b - a)
        c = np.floor(p + 0.5).astype(int)
        out[c[:, 1], c[:, 0]] = True
    return out


def test_mask_yaml_path_alone(nav2, keepout):
    same = planner.load_map(nav2 / "map_circular.yaml", mask=nav2 / "keepout_mask.yaml")
    assert same.map_id == keepout.map_id


def test_mask_is_part_of_the_map(circular, keepout):
    assert keepout.map_id != circular.map_id
    assert keepout_cells(keepout).sum() > 100
    assert keepout.resolution == circular.resolution and keepout.origin == circular.origin


def test_no_path_enters_a_keepout_cell(circular, keepout):
    through = planner.plan(circular, LEFT, RIGHT)
    zone = keepout_cells(keepout)
    assert (cells_touched(through.waypoints, zone.shape) & zone).any()  # the shortest way crosses the zone
    for opts in ({}, {"smoothing": "none"}, {"robot_radius": 2.0}, {"inflation_radius": 8.0,
                                                                     "cost_travel_multiplier": 2.0}):
        r = planner.plan(keepout, LEFT, RIGHT, **opts)
        assert not (cells_touched(r.waypoints, zone.shape) & zone).any(), opts
        assert not zone[r.grid_path[:, 1], r.grid_path[:, 0]].any()
        assert r.max_cost < 253
        assert r.path_length > through.path_length


def test_goal_inside_keepout_is_goal_occupied(keepout):
    with pytest.raises(planner.GoalOccupiedError) as err:
        planner.plan(keepout, LEFT, INSIDE)
    assert "keep-out" in err.value.message and err.value.details["field"] == "goal"
    with pytest.raises(planner.StartOccupiedError):
        planner.plan(keepout, INSIDE, LEFT)


def test_weighted_band_is_paid_or_avoided(nav2, keepout):
    zone = keepout_cells(keepout)
    band = np.where(zone, 50, -1).astype(np.int16)  # weight 50 where the keep-out was: cost round(50 * 2.54)
    weighted = planner.load_map(nav2 / "map_circular.yaml", mask=band)
    assert int(weighted.costs[INSIDE[1], INSIDE[0]]) == 127
    cheap = planner.plan(weighted, LEFT, RIGHT, cost_travel_multiplier=0.0)
    dear = planner.plan(weighted, LEFT, RIGHT, cost_travel_multiplier=10.0)
    # multiplier 0: the shortest path crosses the band and pays for it in mean/max cost
    assert cheap.max_cost == 127 and cheap.mean_cost > 0
    assert (cells_touched(cheap.waypoints, zone.shape) & zone).any()
    # a high multiplier goes around the band: longer, but cheaper by the cost it is planned for
    assert dear.max_cost < 127 and not (cells_touched(dear.waypoints, zone.shape) & zone).any()
    assert dear.path_length > cheap.path_length
    cheap_at_10 = planner.path_cost(weighted.prepare(), cheap.waypoints, 10.0)
    assert dear.path_cost < cheap_at_10
    # the cost paid crossing: the path's cost at multiplier 1 exceeds its length by the band's share
    crossing = planner.path_cost(weighted.prepare(), cheap.waypoints, 1.0) - cheap.path_length
    assert crossing == pytest.approx(cheap.mean_cost * cheap.path_length / 252)
    assert crossing > 0.5 * 127 / 252 * 8  # about 9 px of the band at cost 127


def test_unknown_cells_need_allow_unknown(nav2, keepout):
    # with a mask the ROS map's unknown cells are unknown (255), not blocked: passable only when allowed
    unknown = keepout.costs == 255
    ys, xs = np.nonzero(unknown)
    outside = (int(xs[0]), int(ys[0]))
    with pytest.raises(planner.GoalOccupiedError) as err:
        planner.plan(keepout, LEFT, outside)
    assert "unknown" in err.value.message
    prepared = keepout.prepare(allow_unknown=True)
    assert prepared.is_passable(*outside) and not keepout.prepare().is_passable(*outside)
    assert prepared.cost_grid[outside[1], outside[0]] == 255


def test_world_frame_on_a_masked_map(keepout):
    start, goal = keepout.cell_to_world([LEFT, RIGHT])
    r = planner.plan(keepout, start, goal, frame="world", robot_radius=0.1, inflation_radius=0.4,
                     cost_scaling_factor=10.0, cost_travel_multiplier=2.0)
    px = planner.plan(keepout, LEFT, RIGHT, robot_radius=2.0, inflation_radius=8.0, cost_scaling_factor=0.5,
                      cost_travel_multiplier=2.0)
    np.testing.assert_allclose(r.waypoints, px.waypoints)
