"""Batches are spread over the idle workers (issue 14): contiguous chunks, one task each, the items back in
order with their own results and errors, and FUSION_MAX_BATCH_POINTS held over all the chunks together."""

from __future__ import annotations

from fastapi.testclient import TestClient
from service_testlib import png, serpentine, wait_ready

from service.app import create_app
from service.config import Settings
from service.routes.plan import split


def test_split_keeps_the_order_and_evens_the_chunks() -> None:
    q = list(range(7))
    assert split(q, 2) == [[0, 1, 2, 3], [4, 5, 6]]
    assert split(q, 3) == [[0, 1, 2], [3, 4], [5, 6]]
    assert split(q, 0) == [q] and split(q, 1) == [q] and split(q[:2], 8) == [[0], [1]]


def test_a_batch_runs_on_both_workers_in_order() -> None:
    """A fresh map: with two idle workers, the first item of each chunk is a cache miss (each worker decodes
    the map and computes its field), every other item a hit; the items keep their order and own errors."""
    with TestClient(create_app(Settings(workers=2)), raise_server_exceptions=False) as c:
        wait_ready(c, workers=2)
        map_id = c.post("/v1/maps", files={"file": ("maze.png", png(serpentine(64)))}).json()["map_id"]
        goals = [[0, 63], [63, 0], [1, 1], [0, 62], [63, 63], [2, 0]]
        queries = [{"start": [0, 0], "goal": g} for g in goals]
        queries[4] = {"start": [0, 0], "goal": [500, 500]}  # its own error, in its place
        r = c.post("/v1/plan/batch", json={"map_id": map_id, "queries": queries})
        assert r.status_code == 200, r.text[:300]
        body = r.json()
        items = body["items"]
        assert [i["index"] for i in items] == list(range(6))
        assert items[4]["result"] is None and items[4]["error"]["code"] == "goal_outside_map"
        assert body["succeeded"] == 5 and body["failed"] == 1
        for i, item in enumerate(items):
            if i != 4:
                assert item["result"]["waypoints"][-1] == [float(v) for v in goals[i]], (i, item)
        caches = [i["result"]["cache"] for i in items if i["result"] is not None]
        assert caches == ["miss", "hit", "hit", "miss", "hit"], caches  # chunks [0, 1, 2] and [3, 4, 5]


def test_the_batch_point_bound_holds_over_the_chunks() -> None:
    """As with one worker (test_answers.py): with max_batch_points=3000 and answers of about a thousand points,
    the first items that fit get results and every later one its own 422 (field points), although each
    worker's chunk alone would have fitted more."""
    limit = 3000
    with TestClient(create_app(Settings(workers=2, max_batch_points=limit)), raise_server_exceptions=False) as c:
        wait_ready(c, workers=2)
        map_id = c.post("/v1/maps", files={"file": ("maze.png", png(serpentine(64)))}).json()["map_id"]
        cells = {"key_nodes": "refined"}  # cell key nodes: the APF rounds every U-turn (see test_answers.py)
        zigzag = {"start": [0, 0], "goal": [0, 63]}
        one = c.post("/v1/plan", json={"map_id": map_id, **zigzag, "options": cells}).json()
        points = len(one["waypoints"]) + len(one["key_nodes"])
        assert limit / 4 < points < limit / 2, points
        n = 6
        wait_ready(c, workers=2)
        items = c.post("/v1/plan/batch", json={"map_id": map_id, "queries": [zigzag] * n,
                                               "options": cells}).json()["items"]
        fits = limit // points
        assert [i["result"] is not None for i in items] == [True] * fits + [False] * (n - fits)
        for item in items[fits:]:
            err = item["error"]
            assert err["code"] == "validation_error" and err["field"] == "points" and err["limit"] == limit
            assert f"max_batch_points={limit}" in err["message"]
