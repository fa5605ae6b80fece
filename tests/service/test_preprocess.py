"""Per-map JPS+ tables in the service: built in the workers' background, reported in /metrics, plans the same."""

from __future__ import annotations

import re
import time

import numpy as np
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
