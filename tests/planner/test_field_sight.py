"""Sight proven from the distance field (kernels.clear_by_field): never says clear where the exact walks
(los_cells, segment_clear) say blocked, on the maps where its premise holds, and proves most open segments."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import planner
from planner import _kernels as k
from tests.naive import line_of_sight as naive_los
from tests.planner.strategies import grids_with_endpoints

RADII = [0.0, 0.5, 1.0, 1.5, 2.3]


def _prepared(free: np.ndarray, radius: float, inflation: float) -> planner.PreparedMap:
    return planner.load_map(free).prepare(robot_radius=radius, inflation_radius=inflation,
                                          cost_scaling_factor=0.5)


@settings(max_examples=120, deadline=None)
@given(grids_with_endpoints(max_side=16), st.sampled_from(RADII), st.sampled_from([0.0, 4.0]))
def test_blocked_cells_are_exactly_those_within_the_sight_radius(case, radius, inflation):
    # the premise clear_by_field rests on, on binary and costed prepared maps without a static layer
    free, _, _ = case
    prepared = _prepared(free, radius, inflation)
    r = prepared.sight_radius
    assert r == radius
    np.testing.assert_array_equal(prepared.passable == 0, prepared.field <= r)


def test_no_sight_radius_where_a_static_layer_blocks_cells_the_field_does_not_see():
    costs = np.zeros((12, 12), dtype=np.uint8)
    costs[4, 4] = 254  # an obstacle: a source of the field
    costs[8, 2:10] = 253  # grey inscribed cells of the map's own layer: blocked, far from any obstacle
    prepared = planner.Grid.from_costs(costs).prepare(inflation_radius=3.0)
    assert prepared.sight_radius == -1.0
    assert prepared.passable[9, 5] == 0 and prepared.field[9, 5] > 3  # the premise fails here
    # and the proof is never tried: a segment through the grey row is not proven clear
    assert not k.clear_by_field(prepared.field, -1.0, 5.0, 7.0, 5.0, 11.0, 0.0)


@settings(max_examples=300, deadline=None)
@given(grids_with_endpoints(max_side=16), st.sampled_from(RADII), st.integers(0, 2**31),
       st.sampled_from([0.0, 4.0]))
def test_a_proof_of_sight_is_never_wrong(case, radius, seed, inflation):
    free, a, b = case
    prepared = _prepared(free, radius, inflation)
    r = prepared.sight_radius
    field, passable = prepared.field, prepared.passable
    ax, ay, bx, by = a[0] + 1, a[1] + 1, b[0] + 1, b[1] + 1
    skip = max(k._free_radius(field, r, float(ax), float(ay)), 0.0)
    end_skip = max(k._free_radius(field, r, float(bx), float(by)), 0.0)
    for start, end in ((0.0, 0.0), (skip, 0.0), (skip, end_skip), (0.0, end_skip)):
        if k.clear_by_field(field, r, float(ax), float(ay), float(bx), float(by), start, end):
            assert k.los_cells(passable, ax, ay, bx, by)
            assert naive_los(passable[1:-1, 1:-1] != 0, a, b)
    # real endpoints anywhere in the map, as the smoothing's steps and switch checks have them
    rng = np.random.default_rng(seed)
    h, w = free.shape
    for _ in range(20):
        px, qx = rng.uniform(0.5, w + 0.5, size=2)
        py, qy = rng.uniform(0.5, h + 0.5, size=2)
        if rng.random() < 0.3:  # short steps too
            qx, qy = px + rng.uniform(-1, 1), py + rng.uniform(-1, 1)
        if k.clear_by_field(field, r, px, py, qx, qy, 0.0):
            assert k.segment_clear(passable, px, py, qx, qy)


@pytest.mark.parametrize("radius", [0.0, 1.0, 2.5])
def test_open_segments_are_proven_and_grazing_ones_are_left_to_the_walk(radius):
    free = np.ones((60, 80), dtype=bool)
    free[20:30, 30:40] = False
    prepared = _prepared(free, radius, 5.0)
    r, field, passable = prepared.sight_radius, prepared.field, prepared.passable
    rng = np.random.default_rng(7)
    proven = clear = 0
    for _ in range(400):
        ax, bx = rng.integers(1, 81, size=2)
        ay, by = rng.integers(1, 61, size=2)
        if not k.los_cells(passable, ax, ay, bx, by):
            assert not k.clear_by_field(field, r, float(ax), float(ay), float(bx), float(by), 0.0)
            continue
        clear += 1
        proven += k.clear_by_field(field, r, float(ax), float(ay), float(bx), float(by), 0.0)
    assert proven >= 0.5 * clear  # it pays: most clear segments need no walk
    # passing exactly through the block's top-left corner, diagonally past it: blocked (its closed square),
    # and not proven either
    x, y = 30 + 1, 20 + 1  # the block's top-left cell, padded
    a, b = (x - 2, y + 1), (x + 1, y - 2)
    assert not k.los_cells(passable, *a, *b)
    assert not k.clear_by_field(field, r, *map(float, a), *map(float, b), 0.0)


@pytest.mark.parametrize("radius", [0.0, 1.0])
def test_segments_grazing_a_blocked_square_are_never_proven(radius):
    # the tightest cases for the bound: segments that pass a blocked cell's square within a hair, through or
    # past its corners, beginning or ending at the corner itself (a point whose nearest centre is diagonal)
    free = np.ones((21, 21), dtype=bool)
    free[10, 10] = False
    prepared = _prepared(free, radius, 0.0)
    r, field, passable = prepared.sight_radius, prepared.field, prepared.passable
    ox, oy = 11.0, 11.0  # the blocked cell, padded
    rng = np.random.default_rng(3)
    touched = 0
    reach = 0.5 + (radius if radius > 0 else 0.0)
    for _ in range(3000):
        sx, sy = rng.choice([-1.0, 1.0], size=2)
        corner = (ox + sx * reach, oy + sy * reach)
        angle = rng.uniform(0, 2 * np.pi)
        d = np.array([np.cos(angle), np.sin(angle)])
        near = np.array(corner) + rng.uniform(-0.05, 0.05, size=2) * (rng.random() < 0.5)
        a = near - d * rng.uniform(0.0, 6.0)
        b = near + d * rng.uniform(0.0, 6.0)
        if k.clear_by_field(field, r, a[0], a[1], b[0], b[1], 0.0):
            assert k.segment_clear(passable, a[0], a[1], b[0], b[1]), (a, b)
        touched += not k.segment_clear(passable, a[0], a[1], b[0], b[1])
    assert touched > 300  # many of them do touch it


@settings(max_examples=200, deadline=None)
@given(grids_with_endpoints(max_side=16), st.sampled_from([0.0, 1.0]), st.integers(0, 2**31))
def test_a_sampled_costlier_cell_is_one_the_cost_walk_meets(case, radius, seed):
    # kernels._passes_costlier rejects a key node segment without the walk: only where _segment_fits would
    free, a, b = case
    prepared = _prepared(free, radius, 6.0)
    costs = prepared.padded_costs()
    rng = np.random.default_rng(seed)
    h, w = free.shape
    ends = [(a[0] + 1.0, a[1] + 1.0, b[0] + 1.0, b[1] + 1.0)]
    ends += [tuple(rng.integers(1, [w + 1, h + 1, w + 1, h + 1]).astype(float)) for _ in range(10)]
    ends += [tuple(rng.uniform(0.5, [w + 0.5, h + 0.5, w + 0.5, h + 0.5])) for _ in range(10)]
    # diagonals whose sample points fall on cell corners, where the cell a point "lies in" is ambiguous
    for _ in range(10):
        x, y = rng.integers(1, [w + 1, h + 1])
        n = int(rng.integers(1, 4))
        sx, sy = rng.choice([-1, 1], size=2)
        if 1 <= x + sx * n <= w and 1 <= y + sy * n <= h:
            ends.append((float(x), float(y), float(x + sx * n), float(y + sy * n)))
    for ax, ay, bx, by in ends:
        _, _, worst = k.segment_cost(costs, ax, ay, bx, by)
        for peak in (0, 40, 120, 252):
            if k._passes_costlier(costs, ax, ay, bx, by, peak):
                assert worst > peak
                assert not k._segment_fits(costs, ax, ay, bx, by, peak, 1.0, 1e300)
