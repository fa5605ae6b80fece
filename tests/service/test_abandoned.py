"""Abandoned requests (issue 11, item 6) against a real ``fusion-planner serve``: plans whose clients close
their sockets give up their backlog places at once, queued ones are never run, and running ones are told
to stop (the search checks a shared flag with its clock), so new plans are served within a second or two."""

from __future__ import annotations

import json
import re
import socket
import time

import httpx
import numpy as np
import pytest
from service_testlib import png, run_server, wall_map

ENV = {"FUSION_BACKLOG": "4", "FUSION_REQUEST_TIMEOUT_S": "60", "FUSION_KILL_GRACE_S": "10"}


#: the slow map's side: plain A* takes about 2 s to expand its 7.8 M free cells here (2000, then 2400, became
#: too quick for the test to tell a stopped plan from a finished one as the search and the machines got faster)
SIDE = 2800


def enclosed_goal(n: int = SIDE) -> np.ndarray:
    """An open n x n map whose goal corner is walled in: plain A* expands every free cell (seconds) and
    then finds no path, so the whole plan is search (which a cancel can stop)."""
    free = np.ones((n, n), dtype=bool)
    free[n - 6, n - 6:] = False
    free[n - 6:, n - 6] = False
    return free


def metric(text: str, name: str, **labels: str) -> float:
    sel = ",".join(f'{k}="{v}"' for k, v in labels.items())
    m = re.search(rf"^{name}{{{sel}}} (\S+)$" if labels else rf"^{name} (\S+)$", text, re.M)
    return float(m.group(1)) if m else 0.0


def post_then_hang_up(url: str, body: dict) -> socket.socket:
    host, port = url.removeprefix("http://").split(":")
    s = socket.create_connection((host, int(port)), timeout=10)
    data = json.dumps(body).encode()
    s.sendall(b"POST /v1/plan HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
              b"Content-Length: %d\r\n\r\n%s" % (len(data), data))
    return s


def until(c: httpx.Client, ok, timeout_s: float = 10.0) -> bool:
    """Polls /metrics until ``ok(text)`` holds (True) or ``timeout_s`` passes (False)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if ok(c.get("/metrics").text):
            return True
        time.sleep(0.02)
    return False


def test_abandoned_plans_free_their_places_and_stop(tmp_path) -> None:
    with run_server(tmp_path, workers=2, env=ENV) as (url, _), httpx.Client(base_url=url, timeout=30) as c:
        slow_map = c.post("/v1/maps", files={"file": ("enclosed.png", png(enclosed_goal()))}).json()["map_id"]
        quick_map = c.post("/v1/maps", files={"file": ("wall.png", png(wall_map()))}).json()["map_id"]
        quick = {"map_id": quick_map, "start": [0, 0], "goal": [5, 6]}
        assert c.post("/v1/plan", json=quick).status_code == 200
        pids = c.get("/v1/_debug/workers").json()["pids"]
        slow = {"map_id": slow_map, "start": [0, 0], "goal": [SIDE - 1, SIDE - 1],
                "options": {"search": "astar", "smoothing": "none"}}
        # one slow plan alone, to know what "computed to the end" costs here
        t0 = time.monotonic()
        r = c.post("/v1/plan", json=slow)
        full = time.monotonic() - t0
        assert r.status_code == 422 and r.json()["error"]["code"] == "no_path", r.text[:300]
        assert full > 1.5, f"the slow plan took only {full:.2f} s: not slow enough to tell"

        # two run, then four wait (backlog 4: two in the workers' pipes, two in the queue); each group is sent
        # once the one before is in place, so the test knows which clients wait
        running = [post_then_hang_up(url, slow) for _ in range(2)]
        assert until(c, lambda text: metric(text, "fusion_pool_busy_workers") == 2)
        waiting = [post_then_hang_up(url, slow) for _ in range(4)]
        assert until(c, lambda text: metric(text, "fusion_pool_queue_depth") == 4)
        overloaded = c.post("/v1/plan", json=quick)
        assert overloaded.status_code == 503, overloaded.text[:200]  # the backlog is full
        # the waiting clients leave first: their places free, the running plans go on
        for s in waiting:
            s.close()
        assert until(c, lambda text: metric(text, "fusion_pool_queue_depth") == 0)
        text = c.get("/metrics").text
        assert metric(text, "fusion_pool_abandoned_total", stage="queued") == 4
        assert metric(text, "fusion_pool_abandoned_total", stage="running") == 0
        for s in running:
            s.close()
        t0 = time.monotonic()
        while True:  # new plans are served as soon as the abandoned ones are gone
            r = c.post("/v1/plan", json=quick)
            if r.status_code == 200 or time.monotonic() - t0 > 10:
                break
            time.sleep(0.05)
        first_ok = time.monotonic() - t0
        assert r.status_code == 200, r.text[:300]
        assert first_ok < 2.0, f"the first new plan took {first_ok:.2f} s after the clients left"
        t0 = time.monotonic()
        while time.monotonic() - t0 < 10:  # both running plans stop, well before they could have finished
            text = c.get("/metrics").text
            if metric(text, "fusion_pool_busy_workers") == 0 and metric(text, "fusion_pool_queue_depth") == 0:
                break
            time.sleep(0.05)
        idle_after = time.monotonic() - t0 + first_ok
        assert idle_after < min(2.0, full), f"workers busy {idle_after:.2f} s after the clients left ({full:.2f})"
        assert metric(text, "fusion_plans_total", outcome="cancelled") == 6
        assert metric(text, "fusion_pool_abandoned_total", stage="queued") == 4
        assert metric(text, "fusion_pool_abandoned_total", stage="running") == 2
        debug = c.get("/v1/_debug/workers").json()
        assert debug["pids"] == pids and debug["restarts"] == 0  # stopped by the flag, not killed
        for _ in range(3):
            assert c.post("/v1/plan", json=quick).status_code == 200
        print(f"slow plan alone {full:.2f} s; first new plan {first_ok:.2f} s and idle {idle_after:.2f} s "
              f"after 6 clients hung up")


def test_an_abandoned_batch_or_mission_counts_each_of_its_plans(tmp_path) -> None:
    """Found by the session-13 routes-audit audit: fusion_plans_total counts a batch's queries and a mission's
    legs one by one when they are planned, but a batch or mission whose client left counted one cancelled
    plan (a mission of 4 legs: 1)."""
    with run_server(tmp_path, workers=2, env=ENV) as (url, _), httpx.Client(base_url=url, timeout=30) as c:
        slow_map = c.post("/v1/maps", files={"file": ("enclosed.png", png(enclosed_goal()))}).json()["map_id"]
        goal = [SIDE - 1, SIDE - 1]
        options = {"search": "astar", "smoothing": "none"}
        bodies = {"/v1/plan/batch": {"map_id": slow_map, "queries": [{"start": [0, 0], "goal": goal}] * 4,
                                     "options": options},
                  "/v1/plan/through_poses": {"map_id": slow_map, "start": [0, 0], "goals": [goal, [0, 0], goal],
                                             "options": options}}
        cancelled = 0.0
        for path, body in bodies.items():
            host, port = url.removeprefix("http://").split(":")
            data = json.dumps(body).encode()
            with socket.create_connection((host, int(port)), timeout=10) as s:
                s.sendall(b"POST %s HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
                          b"Content-Length: %d\r\n\r\n%s" % (path.encode(), len(data), data))
                assert until(c, lambda text: metric(text, "fusion_pool_busy_workers") == 2)
            cancelled += len(body.get("queries", body.get("goals")))
            want = cancelled
            assert until(c, lambda text, want=want: metric(text, "fusion_plans_total", outcome="cancelled") == want)
            assert until(c, lambda text: metric(text, "fusion_pool_busy_workers") == 0)


@pytest.mark.parametrize("http", ["httptools", "h11"])
def test_the_backlog_place_of_a_queued_plan_is_freed_at_once(tmp_path, http: str) -> None:
    """One worker busy, backlog 1: the waiting plan's client hangs up, and the next plan queues (not 503).
    httptools tells the route through its ClientGone, h11 through ``http.disconnect`` (the route's watcher)."""
    env = {**ENV, "FUSION_BACKLOG": "1", "FUSION_HTTP_PROTOCOL": http}
    with run_server(tmp_path, workers=1, env=env) as (url, _), httpx.Client(base_url=url, timeout=30) as c:
        slow_map = c.post("/v1/maps", files={"file": ("enclosed.png", png(enclosed_goal()))}).json()["map_id"]
        slow = {"map_id": slow_map, "start": [0, 0], "goal": [SIDE - 1, SIDE - 1],
                "options": {"search": "astar", "smoothing": "none"}}
        running = post_then_hang_up(url, slow)
        time.sleep(0.3)
        waiting = post_then_hang_up(url, slow)
        time.sleep(0.3)
        assert metric(c.get("/metrics").text, "fusion_pool_queue_depth") == 1
        waiting.close()
        t0 = time.monotonic()
        while metric(c.get("/metrics").text, "fusion_pool_queue_depth") != 0 and time.monotonic() - t0 < 5:
            time.sleep(0.02)
        assert time.monotonic() - t0 < 0.5
        running.close()


def test_client_gone_calls_back_once_and_late_callbacks_at_once() -> None:
    from service.http import ClientGone

    calls: list[str] = []
    gone = ClientGone()
    gone.add(lambda: calls.append("a"))
    kept = lambda: calls.append("b")  # noqa: E731
    gone.add(kept)
    gone.discard(kept)
    gone.discard(kept)  # twice: no error
    assert calls == [] and not gone.gone
    gone.fire()
    gone.fire()
    assert calls == ["a"] and gone.gone
    gone.add(lambda: calls.append("late"))
    assert calls == ["a", "late"]
