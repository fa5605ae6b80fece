"""Landmark tables (planner.landmarks) and costed hierarchies (planner.hierarchy) in the service: built in the
workers' background for costed maps, answers then say jps_costed_landmarks or costed_hierarchy with the same
optimum; never built on request, never past the cache share."""

from __future__ import annotations

import re
import time

import numpy as np
import pytest
from fastapi.testclient import TestClient
from service_testlib import png

import planner
import planner.landmarks
from service import preprocess

COSTED = dict(inflation_radius=5.0, cost_scaling_factor=0.5, cost_travel_multiplier=2.0)


def _rooms() -> np.ndarray:
    free = np.ones((120, 160), dtype=bool)
    free[40:44, :110] = False
    free[80:84, 50:] = False
    return free


def test_landmarks_are_built_in_the_background_after_two_costed_plans() -> None:
    pre = preprocess.Preprocessor(hierarchy_after_s=0.0)
    grid = planner.load_map(_rooms())
    prepared = grid.prepare(inflation_radius=5.0, cost_scaling_factor=0.5)
    first = planner.plan(grid, (5, 5), (150, 110), **COSTED)
    assert first.search_used == "jps_costed"
    pre.after_plan(grid, first)
    assert prepared.landmark_table is None  # one plan: not yet
    pre.after_plan(grid, planner.plan(grid, (5, 5), (150, 110), **COSTED))
    assert pre.wait_idle(30) and prepared.landmark_table is not None
    assert prepared.costed_jump_table is not None  # the same job: the costed search's table (long open runs)
    assert grid.prepare().jump_table_state == "absent"  # the binary map was not touched
    assert prepared.costed_hierarchy_state == "absent"  # not in that job
    served = planner.plan(grid, (5, 5), (150, 110), **COSTED)
    assert served.search_used == "jps_costed_landmarks" and served.timings["preprocess"] == 0.0
    assert served.grid_path_cost == pytest.approx(first.grid_path_cost, abs=1e-9)
    from service.protocol import Ok

    meta = pre.annotate(Ok(run_time_ms=1.0, timings={"total": 1.0}), served)
    assert meta.timings[preprocess.BUILT] == 2.0 and meta.timings[preprocess.BUILD_MS] > 0  # table, landmarks
    assert meta.timings[preprocess.DECLINED] == 0.0 and preprocess.HIER_BUILT not in meta.timings
    assert meta.timings[preprocess.SERVED_BY_TABLE] == 0.0  # that key counts JPS+ plans only
    assert meta.timings[preprocess.SERVED_BY_LANDMARKS] == 1.0
    # a plan the landmarks served queues the costed hierarchy, for its multiplier (a small map)
    pre.after_plan(grid, served)
    assert pre.wait_idle(60) and prepared.costed_hierarchy_state == "ready"
    assert prepared.costed_hierarchy.multiplier == 2.0
    after = planner.plan(grid, (5, 5), (150, 110), **COSTED)
    assert after.search_used == "costed_hierarchy" and after.timings["preprocess"] == 0.0
    assert after.grid_path_cost == pytest.approx(first.grid_path_cost, abs=1e-9)
    other = planner.plan(grid, (5, 5), (150, 110), **{**COSTED, "cost_travel_multiplier": 1.0})
    assert other.search_used == "jps_costed_landmarks"  # another multiplier reads the landmarks, scaled
    assert other.grid_path_cost == pytest.approx(
        planner.plan(grid, (5, 5), (150, 110), preprocess="off",
                     **{**COSTED, "cost_travel_multiplier": 1.0}).grid_path_cost, abs=1e-9)
    meta = pre.annotate(Ok(run_time_ms=1.0, timings={"total": 1.0}), after)
    assert meta.timings[preprocess.HIER_BUILT] == 1.0 and meta.timings[preprocess.HIER_MS] > 0
    assert meta.timings[preprocess.HIER_DECLINED] == 0.0 and preprocess.BUILT not in meta.timings
    assert meta.timings[preprocess.SERVED_BY_HIERARCHY] == 1.0
    pre.after_plan(grid, after)  # a plan it served queues nothing more
    assert pre.pending == 0


def test_the_hierarchy_waits_until_the_map_has_served_costed_plans_for_a_while() -> None:
    """A map replaced every few seconds (live patches) never pays for a hierarchy: it is queued only by a plan
    at least ``hierarchy_after_s`` after the map's first costed plan."""
    pre = preprocess.Preprocessor(hierarchy_after_s=0.6)
    grid = planner.load_map(_rooms())
    prepared = grid.prepare(inflation_radius=5.0, cost_scaling_factor=0.5)
    t0 = time.monotonic()
    for _ in range(2):
        pre.after_plan(grid, planner.plan(grid, (5, 5), (150, 110), **COSTED))
    assert pre.wait_idle(30) and prepared.landmark_table is not None
    early = planner.plan(grid, (5, 5), (150, 110), **COSTED)
    assert early.search_used == "jps_costed_landmarks"
    if time.monotonic() - t0 < 0.6:  # (a slow machine may already be past it)
        pre.after_plan(grid, early)
        assert pre.pending == 0 and pre.wait_idle(5) and prepared.costed_hierarchy_state == "absent"
    time.sleep(max(0.0, t0 + 0.65 - time.monotonic()))
    pre.after_plan(grid, planner.plan(grid, (5, 5), (150, 110), **COSTED))
    assert pre.wait_idle(60) and prepared.costed_hierarchy_state == "ready"
    slow = preprocess.Preprocessor()  # the default: 30 s
    assert slow.hierarchy_after_s == preprocess.HIERARCHY_AFTER_S == 30.0
    other = planner.load_map(_rooms()[::-1])
    for _ in range(4):
        slow.after_plan(other, planner.plan(other, (5, 5), (150, 110), **COSTED))
    assert slow.wait_idle(30)
    assert other.prepare(inflation_radius=5.0, cost_scaling_factor=0.5).costed_hierarchy_state == "absent"


def test_no_landmarks_past_the_cache_share_or_with_preprocess_off() -> None:
    grid = planner.load_map(_rooms())
    prepared = grid.prepare(inflation_radius=5.0, cost_scaling_factor=0.5)
    bound = int(planner.landmarks.table_nbytes(prepared.passable.shape) / preprocess.MAX_TABLE_SHARE) - 1
    tight = preprocess.Preprocessor(cache_bytes=bound)
    for _ in range(3):
        tight.after_plan(grid, planner.plan(grid, (5, 5), (150, 110), **COSTED))
    off = preprocess.Preprocessor()
    for _ in range(3):
        off.after_plan(grid, planner.plan(grid, (5, 5), (150, 110), preprocess="off", **COSTED))
    assert tight.wait_idle(5) and off.wait_idle(5) and prepared.landmark_table is None
    assert prepared.costed_jump_table is None


def _counter(text: str, name: str, labels: str = "") -> float:
    m = re.search(rf"^{name}{re.escape(labels)} ([0-9.e+]+)$", text, re.M)
    return float(m.group(1)) if m else 0.0


def test_the_service_serves_costed_plans_from_landmarks_then_the_hierarchy() -> None:
    """Online first, then (the worker's job: the costed JPS+ table and the landmarks) plans from the
    landmarks, which (FUSION_HIERARCHY_AFTER_S=0 here) queue the hierarchy, and then the hierarchy: the same
    optimum throughout, counted."""
    from service_testlib import wait_ready

    from service.app import create_app
    from service.config import Settings

    app = create_app(Settings(workers=1, request_timeout_s=20, hierarchy_after_s=0.0))
    with TestClient(app, raise_server_exceptions=False) as client:
        wait_ready(client)
        map_id = client.post("/v1/maps", files={"file": ("rooms.png", png(_rooms()))}).json()["map_id"]
        body = {"map_id": map_id, "start": [5, 5], "goal": [150, 110], "options": COSTED}
        searches, costs = [], []
        end = time.monotonic() + 60
        while time.monotonic() < end:
            r = client.post("/v1/plan", json=body)
            assert r.status_code == 200, r.text[:300]
            searches.append(r.json()["search_used"])
            costs.append(r.json()["grid_path_cost"])
            assert r.json()["timings"]["preprocess"] == 0.0  # no request builds: the thread does
            if searches[-1] == "costed_hierarchy":
                break
            time.sleep(0.05)
        assert searches[0] == "jps_costed" and searches[-1] == "costed_hierarchy", searches
        assert "jps_costed_landmarks" in searches, searches  # the hierarchy waits for a plan they served
        assert set(searches) <= {"jps_costed", "jps_costed_landmarks", "costed_hierarchy"}, searches
        assert costs == pytest.approx([costs[0]] * len(costs), abs=1e-9)  # the same optimum whichever search
        text = client.get("/metrics").text
        assert _counter(text, "fusion_preprocess_builds_total", '{outcome="kept"}') >= 2  # table, landmarks
        assert _counter(text, "fusion_plans_by_search_total", '{search="landmarks"}') == \
            searches.count("jps_costed_landmarks")
        assert _counter(text, "fusion_plans_by_search_total", '{search="hierarchy"}') == 1
        assert _counter(text, "fusion_preprocess_costed_hierarchies_total", '{outcome="kept"}') == 1


def test_the_default_service_does_not_contract_a_map_in_its_first_seconds(client: TestClient) -> None:
    """FUSION_HIERARCHY_AFTER_S's default (30 s): a costed map served for a few seconds gets its landmarks
    but no hierarchy."""
    map_id = client.post("/v1/maps", files={"file": ("rooms.png", png(_rooms()[:, ::-1]))}).json()["map_id"]
    body = {"map_id": map_id, "start": [150, 5], "goal": [5, 110], "options": COSTED}
    searches = []
    end = time.monotonic() + 20
    while time.monotonic() < end and searches.count("jps_costed_landmarks") < 4:
        r = client.post("/v1/plan", json=body)
        assert r.status_code == 200, r.text[:300]
        searches.append(r.json()["search_used"])
        time.sleep(0.05)
    assert searches.count("jps_costed_landmarks") == 4 and "costed_hierarchy" not in searches, searches


def test_a_patched_version_waits_as_long_as_its_parents_builds_took() -> None:
    """Found by the session-10 audit: a map patched every 100 ms with 2-3 costed plans a version queued a
    landmark build for each version; the worker's builder ran on at a full core for minutes after the traffic
    stopped, and its memory grew to 3.5 GB against a 512 MiB cache bound. A patched version now serves plans
    for as long as its parent's builds took before it queues its own (a version replaced sooner never pays)."""
    now = [1000.0]
    pre = preprocess.Preprocessor(clock=lambda: now[0])
    grid = planner.load_map(_rooms())
    for _ in range(2):
        pre.after_plan(grid, planner.plan(grid, (5, 5), (150, 110), **COSTED))
    assert pre.wait_idle(30) and grid.prepare(inflation_radius=5.0, cost_scaling_factor=0.5).landmark_table
    took = pre.build_s[grid]
    assert took > 0
    child = planner.patch_grid(grid, [{"op": "block", "rect": [100, 100, 103, 103]}]).grid
    assert child.map_id != grid.map_id
    pre.derived(grid, child)
    prepared = child.prepare(inflation_radius=5.0, cost_scaling_factor=0.5)
    for _ in range(3):
        pre.after_plan(child, planner.plan(child, (5, 5), (150, 110), **COSTED))
    now[0] += 0.9 * took
    pre.after_plan(child, planner.plan(child, (5, 5), (150, 110), **COSTED))
    assert pre.pending == 0 and prepared.landmark_table is None  # younger than its parent's builds took
    now[0] += 0.2 * took
    pre.after_plan(child, planner.plan(child, (5, 5), (150, 110), **COSTED))
    assert pre.wait_idle(30) and prepared.landmark_table is not None
    grandchild = planner.patch_grid(child, [{"op": "block", "rect": [20, 100, 23, 103]}]).grid
    pre.derived(child, grandchild)
    assert pre.wait_s[grandchild] == pytest.approx(pre.build_s[child])
    # a version whose parent finished no build yet (still building, or never planned on twice) waits as long
    # as the dearest build per cell seen here would take on it
    orphan = planner.patch_grid(grandchild, [{"op": "block", "rect": [20, 10, 23, 13]}]).grid
    pre.derived(grandchild, orphan)
    assert pre.s_per_cell >= preprocess.BUILD_S_PER_CELL
    assert pre.wait_s[orphan] == pytest.approx(pre.s_per_cell * 120 * 160)


def test_a_queued_build_of_a_version_a_patch_replaced_is_skipped() -> None:
    """A build still queued when a patch replaces its version, which no plan reads since, is skipped at its
    turn; a plan on that version afterwards counts afresh towards it."""
    pre = preprocess.Preprocessor()
    started: list[bool] = []
    pre._start = lambda: started.append(True)  # type: ignore[method-assign]  # hold the jobs in the queue
    grid = planner.load_map(_rooms())
    prepared = grid.prepare(inflation_radius=5.0, cost_scaling_factor=0.5)
    for _ in range(2):
        pre.after_plan(grid, planner.plan(grid, (5, 5), (150, 110), **COSTED))
    assert started and pre.pending == 1  # queued
    child = planner.patch_grid(grid, [{"op": "block", "rect": [100, 100, 103, 103]}]).grid
    pre.derived(grid, child)
    del pre._start
    pre._start()
    assert pre.wait_idle(30) and prepared.landmark_table is None  # skipped: nothing was built
    assert pre.annotate(__import__("service.protocol").protocol.Ok(run_time_ms=1.0, timings={}),
                        planner.plan(grid, (5, 5), (150, 110), **COSTED)).timings.get(preprocess.BUILT) is None
    for _ in range(2):  # the parent serves plans again: it is still in use, so it builds
        pre.after_plan(grid, planner.plan(grid, (5, 5), (150, 110), **COSTED))
    assert pre.wait_idle(30) and prepared.landmark_table is not None
