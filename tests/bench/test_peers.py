"""The pure parts of bench/peers.py: query subsets, path scoring, the networkx grid graph, the summary."""

from __future__ import annotations

import math

import numpy as np
import pytest

import planner
from bench import peers

# a 4x4 map with one blocked cell at (1, 1)
FREE = np.ones((4, 4), bool)
FREE[1, 1] = False


def test_subset_is_evenly_spaced_fixed_and_nested():
    assert peers.subset(200, 25) == peers.subset(200, 25)
    idx = peers.subset(200, 25)
    assert len(idx) == 25 and idx[0] == 0 and idx[-1] == 199
    assert max(np.diff(idx)) - min(np.diff(idx)) <= 1
    assert peers.subset(10, 50) == list(range(10))
    fast = peers.subset(200, 40)
    slow = {fast[j] for j in peers.subset(len(fast), 5)}
    assert slow <= set(fast)


def test_measure_scores_a_clean_path():
    path = np.array([[0, 0], [1, 0], [2, 0], [3, 1]])
    r = peers.measure(FREE, "x", 7, path, 1.5, (0, 0), (3, 1), optimum=2 + math.sqrt(2), anya=3.0)
    assert r.ok and r.query == 7 and r.ms == 1.5
    assert r.length == pytest.approx(2 + math.sqrt(2))
    assert r.vs_opt == pytest.approx(0.0)
    assert r.vs_anya == pytest.approx((2 + math.sqrt(2)) / 3 - 1)
    assert (r.bad_paths, r.collisions, r.cuts) == (0, 0, 0)
    assert r.max_turn == pytest.approx(45.0)


def test_measure_flags_a_corner_cut():
    path = np.array([[0, 1], [1, 2], [2, 2]])  # (0,1) -> (1,2) squeezes past the blocked (1,1)
    r = peers.measure(FREE, "x", 0, path, 1.0, (0, 1), (2, 2), optimum=3.0, anya=2.0)
    assert r.ok and r.bad_paths == 1 and r.cuts == 1 and r.collisions == 1


def test_measure_reports_failure_and_wrong_endpoints():
    assert not peers.measure(FREE, "x", 0, None, 1.0, (0, 0), (3, 3), 1.0, 1.0).ok
    r = peers.measure(FREE, "x", 0, np.array([[0, 0], [1, 0]]), 1.0, (0, 0), (3, 3), 1.0, 1.0)
    assert not r.ok


def test_networkx_graph_has_no_corner_cutting_edges():
    pytest.importorskip("networkx")
    rng = np.random.default_rng(3)
    free = rng.random((12, 15)) > 0.3
    g = peers.Networkx(planner.Grid.from_free(free)).graph
    assert g.number_of_nodes() == int(free.sum())
    for (x0, y0), (x1, y1), w in g.edges(data="weight"):
        assert free[y0, x0] and free[y1, x1]
        dx, dy = abs(x1 - x0), abs(y1 - y0)
        assert max(dx, dy) == 1
        if dx and dy:
            assert free[y0, x1] and free[y1, x0]
            assert w == pytest.approx(math.sqrt(2))
        else:
            assert w == 1.0
    # every allowed move is there (slow obvious reference)
    h, w_ = free.shape
    expected = 0
    for y in range(h):
        for x in range(w_):
            for dx, dy in ((1, 0), (0, 1), (1, 1), (-1, 1)):
                x1, y1 = x + dx, y + dy
                if 0 <= x1 < w_ and y1 < h and free[y, x] and free[y1, x1] and free[y, x1] and free[y1, x]:
                    expected += 1
    assert g.number_of_edges() == expected


def test_summarize_ratios_are_to_fusion_on_the_same_queries():
    def run(method, q, ms, length):
        return peers.Run(method, q, ms, True, length, 0.0, 0.0, max_turn=0.0, turn_per_px=0.0)

    runs = [run("fusion", 0, 1.0, 10.0), run("fusion", 1, 2.0, 10.0), run("fusion", 2, 3.0, 10.0),
            run("slow", 1, 20.0, 11.0)]
    rows = {r[0]: r for r in peers.summarize(runs, ["fusion", "slow"])}
    assert rows["fusion"][5] == pytest.approx(1.0)
    assert rows["slow"][5] == pytest.approx(10.0)  # 20 ms vs fusion's 2 ms on query 1 only
    assert rows["slow"][8] == pytest.approx(1.1)
