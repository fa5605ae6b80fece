"""Bounded answers (issue 11, items 4 and 8): the worker's one serializer against the PlanResponse schema,
the render pixel bound, the batch point bound, large replies off the event loop, and a worker cache per
tenant with API keys."""

from __future__ import annotations

import json
import threading
import time

import cv2
import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient
from service_testlib import png, run_server, serpentine, wait_ready, wall_map

import planner
from clients.models import PlanResponse
from planner.render import render_scale
from service.answer import answer_points, encode_plan
from service.app import create_app
from service.config import Settings


@pytest.mark.parametrize("case", ["plain", "grid_path", "world", "no_field", "costed"])
def test_the_worker_serializer_is_the_plan_response_schema(case: str) -> None:
    free = wall_map(40)
    grid = planner.Grid.from_free(free, resolution=0.05, origin=(1.0, -2.0, 0.0)) if case == "world" \
        else planner.Grid.from_free(free)
    options = {"smoothing": "none"} if case == "no_field" else {"robot_radius": 1.0}
    if case == "costed":
        options.update(inflation_radius=5.0, cost_scaling_factor=0.5, cost_travel_multiplier=2.0)
    result = planner.plan(grid, (2, 2), (37, 3), **options)
    body, meta = encode_plan(result, case == "grid_path", hit=False)
    model = PlanResponse.model_validate_json(body)
    raw = json.loads(body)
    assert set(raw) == set(PlanResponse.model_fields)  # every field, nothing else
    assert model.waypoints == [tuple(p) for p in result.waypoints.round(3).tolist()]
    assert model.key_nodes == [tuple(p) for p in result.key_nodes.tolist()]
    assert model.start == result.start and model.goal == result.goal and model.cache == "miss"
    assert model.path_length == result.path_length and model.timings == result.timings
    assert model.search_used == result.search_used is not None
    assert (model.grid_path is not None) == (case == "grid_path")
    if case == "grid_path":
        assert model.grid_path == [tuple(p) for p in result.grid_path.tolist()]
    assert (model.world is not None) == (case == "world")
    if case == "world":
        assert model.world.waypoints == [tuple(p) for p in result.waypoints_world.round(4).tolist()]
        assert model.world.path_length == result.path_length_m
    # the planner measures clearance on every plan now (the field is computed once per map): NaN would be null
    expected = None if result.min_clearance != result.min_clearance else result.min_clearance
    assert model.min_clearance == expected
    assert (model.path_cost, model.mean_cost, model.max_cost, model.grid_path_cost) == (
        result.path_cost, result.mean_cost, result.max_cost, result.grid_path_cost)
    if case == "costed":  # the wall is within the inflation radius: the path pays for it
        assert model.max_cost > 0 and model.path_cost > model.path_length
    else:
        assert model.max_cost == 0 and model.path_cost == pytest.approx(model.path_length)
    assert meta.run_time_ms == result.run_time_ms and meta.timings == result.timings and not meta.cache_hit
    assert meta.points == answer_points(result, case == "grid_path") > 0


def test_render_scale_is_bounded() -> None:
    assert render_scale(100, 100, None) == 8 and render_scale(100, 100, None, 100 * 100 * 4) == 2
    assert render_scale(4000, 4000, None, 16_000_000) == 1 and render_scale(100, 100, 3, 90_000) == 3
    for width, height, scale, limit in ((100, 100, 4, 100_000), (4000, 4000, 8, 16_000_000),
                                        (5000, 4000, None, 16_000_000)):
        with pytest.raises(planner.InvalidArgumentError) as e:
            render_scale(width, height, scale, limit)
        assert e.value.details["field"] == "scale" and e.value.details["limit"] == limit


def test_render_past_the_pixel_bound_is_a_422_naming_scale() -> None:
    settings = Settings(workers=1, max_render_pixels=100 * 100 * 4)
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        wait_ready(c)
        map_id = c.post("/v1/maps", files={"file": ("wall.png", png(wall_map(100)))}).json()["map_id"]
        q = {"map_id": map_id, "start": "2,2", "goal": "97,3"}
        r = c.get("/v1/plan/render", params={**q, "scale": 3})
        assert r.status_code == 422, r.text[:300]
        err = r.json()["error"]
        assert err["code"] == "validation_error" and err["field"] == "scale" and err["value"] == 3
        assert err["limit"] == 40_000 and "max_render_pixels=40000" in err["message"]
        for params, side in (({"scale": 2}, 200), ({}, 200)):  # the default (8 for 100 px) shrinks to fit
            ok = c.get("/v1/plan/render", params={**q, **params})
            assert ok.status_code == 200 and ok.headers["content-type"] == "image/png", ok.text[:300]
            img = cv2.imdecode(np.frombuffer(ok.content, np.uint8), cv2.IMREAD_COLOR)
            assert img.shape[:2] == (side, side)


def test_batch_answers_are_bounded_in_total() -> None:
    """Each smoothed answer of serpentine(64)'s zigzag holds about a thousand points: with max_batch_points=3000 the
    first items get their results, the ones past the running total their own 422 (field points); an item
    whose grid path alone cannot fit in what is left is refused without planning."""
    limit = 3000
    with TestClient(create_app(Settings(workers=1, max_batch_points=limit)), raise_server_exceptions=False) as c:
        wait_ready(c)
        map_id = c.post("/v1/maps", files={"file": ("maze.png", png(serpentine(64)))}).json()["map_id"]
        # cell key nodes: the APF then rounds every U-turn (about a thousand points); taut key nodes hug the
        # wall ends, where no curve fits, and the answer is their 33 points
        cells = {"key_nodes": "refined"}
        zigzag = {"start": [0, 0], "goal": [0, 63]}
        one = c.post("/v1/plan", json={"map_id": map_id, **zigzag, "options": cells}).json()
        assert "error" not in one, one
        points = len(one["waypoints"]) + len(one["key_nodes"])
        assert limit / 4 < points < limit / 2, points
        n = 6
        batch = c.post("/v1/plan/batch", json={"map_id": map_id, "queries": [zigzag] * n, "options": cells})
        assert batch.status_code == 200, batch.text[:300]
        items = batch.json()["items"]
        fits = limit // points
        assert [i["result"] is not None for i in items] == [True] * fits + [False] * (n - fits)
        for item in items[fits:]:
            err = item["error"]
            assert err["code"] == "validation_error" and err["field"] == "points" and err["limit"] == limit
            assert f"max_batch_points={limit}" in err["message"]
        assert batch.json()["succeeded"] == fits and batch.json()["failed"] == n - fits
        # grid paths of at least 64 cells (the Chebyshev distance): once what is left of the 3000 points is
        # below that, the items are refused without being planned (expansions are not even counted)
        far = {"start": [0, 0], "goal": [63, 0]}
        r = c.post("/v1/plan/batch", json={"map_id": map_id, "queries": [far] * 50, "include_grid_path": True})
        assert r.status_code == 200, r.text[:300]
        items = r.json()["items"]
        done = [i for i in items if i["result"] is not None]
        assert 10 < len(done) < 50 and all(i["error"]["field"] == "points" for i in items[len(done):])
        assert sum(len(i["result"]["grid_path"]) + len(i["result"]["waypoints"]) + len(i["result"]["key_nodes"])
                   for i in done) <= limit
        assert "at least 64 points" in items[-1]["error"]["message"]


def test_a_tenant_never_sees_another_tenants_cache() -> None:
    """With API keys the worker caches per principal: B's first plan on a map A warmed is a miss and
    computes the field; B's second plan is a hit."""
    with TestClient(create_app(Settings(workers=1, api_keys=["key-a", "key-b"])),
                    raise_server_exceptions=False) as c:
        wait_ready(c)
        a, b = ({"Authorization": f"Bearer {k}"} for k in ("key-a", "key-b"))
        data = png(wall_map(200))
        map_id = c.post("/v1/maps", files={"file": ("w.png", data)}, headers=a).json()["map_id"]
        q = {"map_id": map_id, "start": [2, 2], "goal": [197, 3]}
        first_a, second_a = (c.post("/v1/plan", json=q, headers=a).json() for _ in range(2))
        assert first_a["cache"] == "miss" and first_a["timings"]["field"] > 0 and second_a["cache"] == "hit"
        assert c.post("/v1/maps", files={"file": ("w.png", data)}, headers=b).status_code in (200, 201)
        first_b, second_b = (c.post("/v1/plan", json=q, headers=b).json() for _ in range(2))
        assert first_b["cache"] == "miss" and first_b["timings"]["field"] > 0, first_b
        assert second_b["cache"] == "hit" and second_b["timings"]["field"] == 0
        assert c.post("/v1/plan", json=q, headers=a).json()["cache"] == "hit"  # A's entry is still there


def test_a_large_batch_answer_is_read_off_the_event_loop(tmp_path) -> None:
    """256 queries with their grid paths (~8 M points, ~60 MB of JSON) on a real server: the answer comes
    back whole, /healthz answers quickly throughout, and the worker survives."""
    env = {"FUSION_MAX_BATCH_POINTS": "10000000", "FUSION_REQUEST_TIMEOUT_S": "120"}
    with run_server(tmp_path, workers=1, env=env) as (url, _), httpx.Client(base_url=url, timeout=120) as c:
        map_id = c.post("/v1/maps", files={"file": ("maze.png", png(serpentine(300, pitch=3)))}).json()["map_id"]
        pids = c.get("/v1/_debug/workers").json()["pids"]
        queries = [{"start": [0, 0], "goal": [0, 299]}] * 256
        out: dict = {}

        def batch() -> None:
            out["r"] = c.post("/v1/plan/batch", json={"map_id": map_id, "queries": queries,
                                                      "include_grid_path": True, "options": {"smoothing": "none"}})

        worst = 0.0
        t = threading.Thread(target=batch)
        t.start()
        with httpx.Client(base_url=url, timeout=30) as probe:
            while t.is_alive():
                t0 = time.monotonic()
                assert probe.get("/healthz").status_code == 200
                worst = max(worst, time.monotonic() - t0)
                time.sleep(0.02)
        t.join()
        r = out["r"]
        assert r.status_code == 200, r.text[:300]
        body = r.json()
        assert body["succeeded"] == 256 and all(len(i["result"]["grid_path"]) > 30_000 for i in body["items"])
        assert worst < 0.5, f"/healthz took {worst:.3f} s while the answer ({len(r.content) >> 20} MB) was read"
        assert c.get("/v1/_debug/workers").json()["pids"] == pids
        print(f"batch answer {len(r.content) / 2**20:.1f} MB; slowest /healthz meanwhile {worst * 1000:.0f} ms")
