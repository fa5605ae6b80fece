"""The bad-input corpus (tests/service/corpus/bad_inputs.py): every case is a clear 4xx in the one error
shape that names the field or value, the service keeps serving, and its memory does not jump."""

from __future__ import annotations

import importlib.util
import sys
import time
from pathlib import Path

import httpx
import pytest
from fastapi.testclient import TestClient
from service_testlib import png, serpentine, wait_ready, wall_map

from service.app import create_app
from service.config import Settings

_spec = importlib.util.spec_from_file_location("bad_inputs", Path(__file__).parent / "corpus" / "bad_inputs.py")
corpus = sys.modules["bad_inputs"] = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(corpus)

# the in-process `client` fixture's limits (conftest.py)
LIMITS = {"max_map_pixels": 600 * 600, "max_batch": 5, "max_json_bytes": 100_000}
CASES = {c.name: c for c in corpus.cases(**LIMITS)}
VALID = {"start": [2, 30], "goal": [60, 30]}


def check_case(case, r: httpx.Response) -> None:
    assert r.status_code == case.status, f"{case.name}: {r.status_code} {r.text[:300]}"
    body = r.json()
    assert set(body) == {"error"}, case.name
    err = body["error"]
    assert err["code"] == case.code, (case.name, err)
    assert err["message"] and err["request_id"] == r.headers["x-request-id"], case.name
    if case.names:
        named = err["message"] + " " + str(err.get("field"))
        assert case.names.lower() in named.lower(), (case.name, err)


@pytest.fixture(scope="module")
def corpus_map(client: TestClient) -> str:
    r = client.post("/v1/maps", files={"file": ("wall.png", png(wall_map()), "image/png")})
    assert r.status_code in (200, 201), r.text
    return r.json()["map_id"]


@pytest.mark.parametrize("name", list(CASES))
def test_bad_input_is_a_clear_4xx(client: TestClient, corpus_map: str, name: str) -> None:
    case = CASES[name]
    check_case(case, case.request(client, corpus_map))
    ok = client.post("/v1/plan", json={"map_id": corpus_map, **VALID})  # still serving
    assert ok.status_code == 200, ok.text[:300]


@pytest.mark.parametrize("upload", corpus.convertible_uploads(), ids=lambda u: u.name)
def test_unusual_images_are_converted(client: TestClient, upload) -> None:
    r = client.post("/v1/maps", files={"file": (upload.name, upload.data, "application/octet-stream")})
    assert r.status_code in (200, 201), f"{upload.name}: {r.text[:300]}"
    info = r.json()
    assert (info["width"], info["height"]) == (upload.width, upload.height)
    assert 0 < info["free_fraction"] < 1  # the dark column stays an obstacle, the rest is free


def test_corpus_against_a_real_server_keeps_memory_flat(server_process) -> None:
    """The whole corpus, three times, against ``fusion-planner serve``: every answer as in-process, the
    server stays up, and the RSS of the server and its workers grows by less than 100 MB."""
    url, proc = server_process
    cases = corpus.cases(max_map_pixels=16_000_000, max_batch=256, max_json_bytes=2**20)
    with httpx.Client(base_url=url, timeout=30) as c:
        map_id = c.post("/v1/maps", files={"file": ("wall.png", png(wall_map()))}).json()["map_id"]

        def tree_rss() -> int:
            return sum(corpus.rss_kb(p) for p in corpus.tree_pids(proc.pid))

        for case in cases:  # first round: warms up the allocator and the caches
            check_case(case, case.request(c, map_id))
        before, main_before = tree_rss(), corpus.rss_kb(proc.pid)
        t0 = time.monotonic()
        for _ in range(2):
            for case in cases:
                check_case(case, case.request(c, map_id))
        after, main_after = tree_rss(), corpus.rss_kb(proc.pid)
        assert c.post("/v1/plan", json={"map_id": map_id, **VALID}).status_code == 200
        assert proc.poll() is None
        assert after - before < 100_000, f"RSS grew by {(after - before) / 1024:.1f} MB"
        assert main_after - main_before < 100_000
        print(f"corpus x2 ({2 * len(cases)} requests) in {time.monotonic() - t0:.1f} s; tree RSS "
              f"{before / 1024:.1f} -> {after / 1024:.1f} MB")


def test_an_answer_over_max_waypoints_is_a_clear_422() -> None:
    """Refused, not thinned out (dropping points of a smoothed path could cut a corner into an obstacle);
    the message says how to get a shorter answer. Batch items get the error each."""
    with TestClient(create_app(Settings(workers=1, max_waypoints=8)), raise_server_exceptions=False) as c:
        wait_ready(c)
        map_id = c.post("/v1/maps", files={"file": ("maze.png", png(serpentine(64)))}).json()["map_id"]
        zigzag = {"start": [0, 0], "goal": [0, 63]}  # through every corridor: dozens of key nodes
        along = {"start": [0, 0], "goal": [20, 0]}  # along the first corridor: a straight line
        r = c.post("/v1/plan", json={"map_id": map_id, **zigzag})
        assert r.status_code == 422, r.text[:300]
        err = r.json()["error"]
        assert err["code"] == "validation_error" and err["field"] == "waypoints" and err["limit"] == 8
        assert err["value"] > 8 and "max_waypoints=8" in err["message"] and "step_size" in err["message"]
        short = c.post("/v1/plan", json={"map_id": map_id, **along})
        assert short.status_code == 200 and len(short.json()["waypoints"]) <= 8, short.text[:300]
        r = c.post("/v1/plan", json={"map_id": map_id, **along, "include_grid_path": True})
        assert r.status_code == 422 and r.json()["error"]["field"] == "grid_path", r.text[:300]
        batch = c.post("/v1/plan/batch", json={"map_id": map_id, "queries": [zigzag, along]})
        items = batch.json()["items"]
        assert items[0]["error"]["field"] == "waypoints" and items[1]["result"] is not None
