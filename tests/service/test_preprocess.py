"""Per-map JPS+ tables in the service: built in the workers' background, reported in /metrics, plans the same."""

from __future__ import annotations

import re
import time

import numpy as np
import pytest
from fastapi.testclient import TestClient
from service_testlib import png

import planner
import planner.jps_plus
from service import preprocess
from service.metrics import Metrics


def _counter(text: str, name: str, labels: str = "") -> float:
    m = re.search(rf"^{name}{re.escape(labels)} ([0-9.e+]+)$", text, re.M)
    return float(m.group(1)) if m else 0.0


def test_tables_are_built_in_the_background_and_serve_plans(client: TestClient) -> None:
    free = np.ones((200, 200), dtype=bool)
    free[20:180, 100] = False  # open rooms: long scans, the table pays
    map_id = client.post("/v1/maps", files={"file": ("rooms.png", png(free))}).json()["map_id"]
    body = {"map_id": map_id, "start": [5, 100], "goal": [195, 100]}
    lengths, served, searches = set(), 0.0, []
    # the client may have served other maps from tables before: count this test's plans only
    before = _counter(client.get("/metrics").text, "fusion_plans_by_search_total", '{search="jps+"}')
    end = time.monotonic() + 30
    while time.monotonic() < end:  # two workers: each builds its own once it has served two plans
        r = client.post("/v1/plan", json=body)
        assert r.status_code == 200, r.text[:300]
        lengths.add(round(r.json()["grid_path_length"], 9))
        searches.append(r.json()["search_used"])
        assert r.json()["timings"]["preprocess"] == 0.0  # no request builds: the thread does
        text = client.get("/metrics").text
        served = _counter(text, "fusion_plans_by_search_total", '{search="jps+"}') - before
        if served >= 1:
            break
        time.sleep(0.05)
    assert served >= 1, "no plan was served from a JPS+ table within 30 s"
    assert _counter(text, "fusion_preprocess_builds_total", '{outcome="kept"}') >= 1
    assert _counter(text, "fusion_preprocess_build_seconds_total") > 0
    assert _counter(text, "fusion_plans_by_search_total", '{search="online"}') >= 2
    assert len(lengths) == 1  # the same optimal path whichever search served it
    # the answer names its search: online JPS first, then the table (the counter and the answers agree)
    assert searches[0] == "jps" and searches.count("jps+") == served, searches
    assert 'stage="jps_plus"' not in text and 'stage="preprocess_built"' not in text


def test_preprocessor_builds_after_two_plans_and_declines_clutter() -> None:
    pre = preprocess.Preprocessor()
    rooms = planner.load_map(np.ones((100, 100), dtype=bool))
    rng = np.random.default_rng(5)
    clutter = planner.load_map(rng.random((100, 100)) >= 0.3)
    for grid in (rooms, clutter):
        s, g = [tuple(int(v) for v in c[::-1]) for c in np.argwhere(grid.free)[[0, -1]]]
        first = planner.plan(grid, s, g)
        pre.after_plan(grid, first)
        assert grid.prepare().jump_table_state == "absent"  # one plan: not yet
        pre.after_plan(grid, planner.plan(grid, s, g))
    assert pre.wait_idle(30)
    assert rooms.prepare().jump_table_state == "ready"
    assert clutter.prepare().jump_table_state == "declined"
    result = planner.plan(rooms, (0, 0), (99, 99))
    meta = pre.annotate(planner_ok(), result)
    assert meta.timings[preprocess.SERVED_BY_TABLE] == 1.0
    assert meta.timings[preprocess.BUILT] == 2.0 and meta.timings[preprocess.DECLINED] == 1.0
    assert preprocess.BUILT not in pre.annotate(planner_ok(), result).timings  # reported once
    metrics = Metrics()
    metrics.observe_ok(True, meta.timings)
    text = metrics.render().decode()
    assert _counter(text, "fusion_preprocess_builds_total", '{outcome="kept"}') == 1
    assert _counter(text, "fusion_preprocess_builds_total", '{outcome="declined"}') == 1
    assert _counter(text, "fusion_plans_by_search_total", '{search="jps+"}') == 1


def planner_ok():
    from service.protocol import Ok

    return Ok(run_time_ms=1.0, timings={"astar": 0.5, "total": 1.0})


def test_no_table_past_its_share_of_the_cache_bound() -> None:
    grid = planner.load_map(np.ones((100, 100), dtype=bool))
    bound = int(planner.jps_plus.table_nbytes((102, 102)) / preprocess.MAX_TABLE_SHARE) - 1
    pre = preprocess.Preprocessor(cache_bytes=bound)
    for _ in range(3):
        pre.after_plan(grid, planner.plan(grid, (0, 0), (99, 99)))
    assert pre.wait_idle(5) and grid.prepare().jump_table_state == "absent"
    roomy = preprocess.Preprocessor(cache_bytes=bound + 1)
    for _ in range(2):
        roomy.after_plan(grid, planner.plan(grid, (0, 0), (99, 99)))
    assert roomy.wait_idle(30) and grid.prepare().jump_table_state == "ready"


def _maze_png_free(side: int = 241, seed: int = 4) -> np.ndarray:
    """A maze where the subgoal graph's probe wins clearly, since keeping it is a timed decision: on a maze
    of 121 cells a side the graph took 0.75-0.89 of online JPS's time on an AMD EPYC machine (kept at 0.7 or
    less: declined), at 241 cells 0.30."""
    from tests.planner.test_subgoals import _maze

    return _maze(side, seed)


def test_a_maze_gets_a_subgoal_graph_where_its_table_is_declined() -> None:
    pre = preprocess.Preprocessor()
    grid = planner.load_map(_maze_png_free())
    s, g = (1, 1), (239, 239)
    for _ in range(2):
        pre.after_plan(grid, planner.plan(grid, s, g))
    assert pre.wait_idle(60)
    prepared = grid.prepare()
    assert prepared.jump_table_state == "declined"
    assert prepared.subgoal_graph_state == "ready", prepared.subgoal_probe_ms
    result = planner.plan(grid, s, g)
    assert result.search_used == "subgoals"
    meta = pre.annotate(planner_ok(), result)
    assert meta.timings[preprocess.SERVED_BY_GRAPH] == 1.0 and meta.timings[preprocess.SERVED_BY_TABLE] == 0.0
    assert meta.timings[preprocess.GRAPH_BUILT] == 1.0 and meta.timings[preprocess.GRAPH_DECLINED] == 0.0
    assert meta.timings[preprocess.GRAPH_MS] > 0
    metrics = Metrics()
    metrics.observe_ok(True, meta.timings)
    text = metrics.render().decode()
    assert _counter(text, "fusion_preprocess_subgoal_graphs_total", '{outcome="kept"}') == 1
    assert _counter(text, "fusion_plans_by_search_total", '{search="subgoals"}') == 1
    assert _counter(text, "fusion_plans_by_search_total", '{search="online"}') == 0
    assert 'stage="subgoals' not in text


def test_subgoal_graphs_serve_plans_over_http(client: TestClient) -> None:
    free = _maze_png_free()
    map_id = client.post("/v1/maps", files={"file": ("maze.png", png(free))}).json()["map_id"]
    body = {"map_id": map_id, "start": [1, 1], "goal": [239, 239]}
    before = _counter(client.get("/metrics").text, "fusion_plans_by_search_total", '{search="subgoals"}')
    kept_before = _counter(client.get("/metrics").text, "fusion_preprocess_subgoal_graphs_total",
                           '{outcome="kept"}')
    lengths, searches, served, kept = set(), [], 0.0, 0.0
    end = time.monotonic() + 60
    while time.monotonic() < end:  # a build is reported with its worker's next answer: wait for both
        r = client.post("/v1/plan", json=body)
        assert r.status_code == 200, r.text[:300]
        lengths.add(round(r.json()["grid_path_length"], 9))
        searches.append(r.json()["search_used"])
        text = client.get("/metrics").text
        served = _counter(text, "fusion_plans_by_search_total", '{search="subgoals"}') - before
        kept = _counter(text, "fusion_preprocess_subgoal_graphs_total", '{outcome="kept"}') - kept_before
        if served >= 1 and kept >= 1:
            break
        time.sleep(0.05)
    assert served >= 1 and kept >= 1, f"no plan was served by a kept subgoal graph within 60 s: {searches}"
    assert searches[0] == "jps" and searches.count("subgoals") == served
    assert len(lengths) == 1  # the same optimal length whichever search served it


def _clutter(side: int = 300, seed: int = 2) -> np.ndarray:
    free = np.random.default_rng(seed).random((side, side)) >= 0.2
    free[:3, :3] = free[-3:, -3:] = True  # corners joined to the clutter
    return free


def test_clutter_gets_a_landmark_table_where_table_and_graph_are_declined() -> None:
    pre = preprocess.Preprocessor()
    grid = planner.load_map(_clutter())
    s, g = (0, 0), (299, 299)
    first = planner.plan(grid, s, g)
    pre.after_plan(grid, first)
    pre.after_plan(grid, planner.plan(grid, s, g))
    assert first.search_used == "jps"  # served online until a structure is ready
    assert pre.wait_idle(60)
    prepared = grid.prepare()
    assert prepared.jump_table_state == "declined" and prepared.subgoal_graph_state == "declined"
    assert prepared.landmark_table_state == "ready", prepared.landmark_probe_ms
    result = planner.plan(grid, s, g)
    assert result.search_used == "jps_landmarks" and result.timings["preprocess"] == 0.0
    assert result.grid_path_length == pytest.approx(first.grid_path_length, abs=1e-9)
    assert result.expansions < first.expansions
    meta = pre.annotate(planner_ok(), result)
    assert meta.timings[preprocess.SERVED_BY_LANDMARKS] == 1.0 and meta.timings[preprocess.SERVED_BY_TABLE] == 0.0
    assert meta.timings[preprocess.MARKS_BUILT] == 1.0 and meta.timings[preprocess.MARKS_DECLINED] == 0.0
    assert meta.timings[preprocess.MARKS_MS] > 0
    metrics = Metrics()
    metrics.observe_ok(True, meta.timings)
    text = metrics.render().decode()
    assert _counter(text, "fusion_preprocess_landmark_tables_total", '{outcome="kept"}') == 1
    assert _counter(text, "fusion_plans_by_search_total", '{search="landmarks"}') == 1
    assert _counter(text, "fusion_plans_by_search_total", '{search="online"}') == 0
    assert 'stage="landmarks' not in text


def test_no_landmark_table_past_its_share_of_the_cache_bound() -> None:
    from planner.landmarks import uniform_table_nbytes

    grid = planner.load_map(_clutter(120, 3))
    shape = grid.prepare().passable.shape
    # room for the (declined) JPS+ table, not for the landmark table
    assert planner.jps_plus.table_nbytes(shape) < uniform_table_nbytes(shape)
    pre = preprocess.Preprocessor(cache_bytes=int(planner.jps_plus.table_nbytes(shape) / preprocess.MAX_TABLE_SHARE))
    for _ in range(2):
        pre.after_plan(grid, planner.plan(grid, (0, 0), (119, 119)))
    assert pre.wait_idle(60)
    assert grid.prepare().subgoal_graph_state == "declined" and grid.prepare().landmark_table_state == "absent"
    assert planner.plan(grid, (0, 0), (119, 119)).search_used == "jps"


def test_landmark_tables_serve_plans_over_http(client: TestClient) -> None:
    map_id = client.post("/v1/maps", files={"file": ("clutter.png", png(_clutter()))}).json()["map_id"]
    body = {"map_id": map_id, "start": [0, 0], "goal": [299, 299]}
    text = client.get("/metrics").text
    before = _counter(text, "fusion_plans_by_search_total", '{search="landmarks"}')
    kept_before = _counter(text, "fusion_preprocess_landmark_tables_total", '{outcome="kept"}')
    lengths, searches, served, kept = set(), [], 0.0, 0.0
    end = time.monotonic() + 60
    while time.monotonic() < end:  # a build is reported with its worker's next answer: wait for both
        r = client.post("/v1/plan", json=body)
        assert r.status_code == 200, r.text[:300]
        lengths.add(round(r.json()["grid_path_length"], 9))
        searches.append(r.json()["search_used"])
        assert r.json()["timings"]["preprocess"] == 0.0  # no request builds: the thread does
        text = client.get("/metrics").text
        served = _counter(text, "fusion_plans_by_search_total", '{search="landmarks"}') - before
        kept = _counter(text, "fusion_preprocess_landmark_tables_total", '{outcome="kept"}') - kept_before
        if served >= 1 and kept >= 1:
            break
        time.sleep(0.05)
    assert served >= 1 and kept >= 1, f"no plan was served by a kept landmark table within 60 s: {searches}"
    assert searches[0] == "jps" and searches.count("jps_landmarks") == served
    assert len(lengths) == 1  # the same shortest length whichever search served it
