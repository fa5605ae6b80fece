"""The plain-ASGI JSON plan route (``routes.plan.plan_json``, called by ServiceMiddleware) answers exactly what
the FastAPI route answers: the same status, body (but the request id) and content type, for good requests
and for every kind of bad one; and a task waiting in a worker's pipe (``FUSION_WORKER_PIPELINE``) is sent
again when the worker dies before starting it."""

from __future__ import annotations

import os
import signal
import threading
import time

import httpx
import numpy as np
import orjson
from fastapi.testclient import TestClient
from service_testlib import png, run_server, wait_ready, wall_map

from service.app import create_app
from service.config import Settings
from service.middleware import ServiceMiddleware


def _service_middleware(app) -> ServiceMiddleware:
    node = app.middleware_stack
    while not isinstance(node, ServiceMiddleware):
        node = node.app
    return node


def _comparable(r: httpx.Response) -> tuple[int, str, object]:
    body = r.json()
    if isinstance(body, dict) and "error" in body:
        assert body["error"].pop("request_id") == r.headers["x-request-id"]
    else:  # an answer: what may differ between two plans of the same query (times, the map's cache state,
        # and whether its JPS+ table was ready yet)
        for key in ("run_time_ms", "timings", "cache", "search_used"):
            body.pop(key)
    return r.status_code, r.headers["content-type"], body


def test_the_fast_route_answers_as_the_fastapi_route() -> None:
    app = create_app(Settings(workers=1, api_keys=["k1", "k2"], debug_endpoints=True))
    with TestClient(app, raise_server_exceptions=False) as c:
        wait_ready(c)
        auth = {"Authorization": "Bearer k1"}
        map_id = c.post("/v1/maps", files={"file": ("wall.png", png(wall_map()))}, headers=auth).json()["map_id"]
        ok = {"map_id": map_id, "start": [0, 0], "goal": [5, 6]}
        cases: list[tuple[dict[str, str], bytes]] = [
            (auth, orjson.dumps(ok)),
            (auth, orjson.dumps({**ok, "include_grid_path": True, "options": {"smoothing": "none"}})),
            (auth, b'{"map_id": '),  # not JSON
            (auth, orjson.dumps({"map_id": map_id, "start": [0, 0]})),  # goal missing
            (auth, orjson.dumps({**ok, "start": [0, 1e300]})),  # coordinates out of range
            (auth, orjson.dumps({**ok, "options": {"nope": 1}})),  # unknown option
            (auth, orjson.dumps({**ok, "options": {"robot_radius": -1}})),  # planner's range check
            (auth, orjson.dumps({**ok, "start": [500, 0]})),  # outside the map
            (auth, orjson.dumps({**ok, "map_id": "0" * 32})),  # unknown map
            ({"Authorization": "Bearer k2"}, orjson.dumps(ok)),  # another tenant's map: 404 as well
            ({}, orjson.dumps(ok)),  # no key: 401 from the middleware, before either route
        ]
        mw = _service_middleware(app)
        fast_routes = dict(mw.fast_routes)
        assert ("POST", "/v1/plan") in fast_routes

        def answers() -> list[tuple[int, str, object]]:
            return [_comparable(c.post("/v1/plan", content=body,
                                       headers={**headers, "content-type": "application/json"}))
                    for headers, body in cases]

        fast = answers()
        mw.fast_routes.clear()  # the same requests through FastAPI's routing
        try:
            slow = answers()
        finally:
            mw.fast_routes.update(fast_routes)
        assert [status for status, _, _ in fast] == [200, 200, 422, 422, 422, 422, 422, 422, 404, 404, 401]
        for case, (a, b) in enumerate(zip(fast, slow)):
            assert a == b, (case, a, b)
        assert "server-timing" in c.post("/v1/plan", json=ok, headers=auth).headers


def _slow_map(n: int = 2000) -> np.ndarray:
    """Open, with the far corner walled in: plain A* to it expands every cell (seconds), then no path."""
    free = np.ones((n, n), dtype=bool)
    free[n - 6, n - 6:] = False
    free[n - 6:, n - 6] = False
    return free


def test_a_task_waiting_in_the_pipe_of_a_worker_that_dies_is_sent_again(tmp_path) -> None:
    """One worker, pipeline 2: a slow plan runs, a quick one waits in the worker's pipe (counted as waiting);
    the worker is SIGKILLed: the slow plan is 503 worker_crashed, the quick one is planned by the replacement."""
    env = {"FUSION_WORKER_PIPELINE": "2", "FUSION_BACKLOG": "1", "FUSION_REQUEST_TIMEOUT_S": "120"}
    with run_server(tmp_path, workers=1, env=env) as (url, _), httpx.Client(base_url=url, timeout=120) as c:
        map_id = c.post("/v1/maps", files={"file": ("slow.png", png(_slow_map()))}).json()["map_id"]
        quick = {"map_id": map_id, "start": [0, 0], "goal": [5, 6]}
        assert c.post("/v1/plan", json=quick).status_code == 200  # the worker holds the map
        slow = {"map_id": map_id, "start": [0, 0], "goal": [1999, 1999], "options": {"search": "astar"}}
        out: dict[str, httpx.Response] = {}

        def post(name: str, body: dict) -> None:
            with httpx.Client(base_url=url, timeout=120) as c2:
                out[name] = c2.post("/v1/plan", json=body)

        threads = [threading.Thread(target=post, args=("slow", slow))]
        threads[0].start()
        t0 = time.monotonic()
        while not any(c.get("/v1/_debug/workers").json()["busy"]) and time.monotonic() - t0 < 10:
            time.sleep(0.02)
        threads.append(threading.Thread(target=post, args=("quick", quick)))
        threads[1].start()
        while "fusion_pool_queue_depth 1.0" not in c.get("/metrics").text and time.monotonic() - t0 < 10:
            time.sleep(0.02)
        assert "fusion_pool_queue_depth 1.0" in c.get("/metrics").text  # waiting in the pipe counts
        third = c.post("/v1/plan", json=quick)  # the backlog (1) is full: the pipe's place counts against it
        assert third.status_code == 503 and third.json()["error"]["code"] == "overloaded", third.text[:300]
        assert "quick" not in out  # it waits behind the slow plan
        (pid,) = c.get("/v1/_debug/workers").json()["pids"]
        os.kill(pid, signal.SIGKILL)
        for t in threads:
            t.join(120)
        assert out["slow"].status_code == 503 and out["slow"].json()["error"]["code"] == "worker_crashed"
        assert out["quick"].status_code == 200, out["quick"].text[:300]
        after = c.get("/v1/_debug/workers").json()
        assert after["restarts"] == 1 and after["pids"] != [pid]
