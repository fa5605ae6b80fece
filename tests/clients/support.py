"""Test helpers: a scripted fake of the service for ``httpx.MockTransport``, and one blocking wrapper that
drives a ``Planner`` or an ``AsyncPlanner`` so every test runs against both."""

from __future__ import annotations

import asyncio
import hashlib
import json
import re
from collections import defaultdict
from collections.abc import Callable
from typing import Any

import httpx

from clients import AsyncPlanner, Planner, RetryPolicy

URL = "http://planner.test"
FAST_RETRY = RetryPolicy(max_retries=2, initial_backoff=0.001, max_backoff=0.002)
Reply = httpx.Response | Exception | Callable[[httpx.Request], httpx.Response]


def error(status: int, code: str, message: str = "", headers: dict[str, str] | None = None,
          **details: Any) -> httpx.Response:
    body = {"error": {"code": code, "message": message or f"{code} happened", "request_id": "rid-" + code,
                      **details}}
    return httpx.Response(status, json=body, headers=headers)


def plan_body(map_id: str, start: list[int], goal: list[int]) -> dict[str, Any]:
    mid = [(start[0] + goal[0]) / 2, (start[1] + goal[1]) / 2]
    return {"map_id": map_id, "start": start, "goal": goal, "waypoints": [start, mid, goal],
            "key_nodes": [start, goal], "grid_path": None, "path_length": 10.0, "grid_path_length": 11.0,
            "key_path_length": 10.5, "run_time_ms": 1.5,
            "timings": {"field": 0.1, "astar": 1.0, "keynodes": 0.1, "smoothing": 0.3, "total": 1.5},
            "expansions": 42, "apf_fallbacks": 0, "max_turn_deg": 12.0, "min_clearance": 1.0, "cache": "miss"}


def uploaded_file(request: httpx.Request) -> bytes:
    """The ``file`` part of a multipart upload."""
    boundary = re.search(r"boundary=([^;]+)", request.headers["content-type"]).group(1).encode()
    for part in request.content.split(b"--" + boundary):
        head, _, body = part.partition(b"\r\n\r\n")
        if b'name="file"' in head:
            return body[:-2] if body.endswith(b"\r\n") else body
    raise AssertionError("no file part in the upload")


class FakeServer:
    """Answers like the service; ``queue(method, path, reply, ...)`` scripts the next answers of a route
    (a response, an exception to raise, or a callable); ``calls`` records every request."""

    def __init__(self) -> None:
        self.calls: list[httpx.Request] = []
        self.maps: dict[str, bytes] = {}
        self.script: dict[tuple[str, str], list[Reply]] = defaultdict(list)

    def queue(self, method: str, path: str, *replies: Reply) -> None:
        self.script[(method, path)].extend(replies)

    def count(self, method: str, path: str) -> int:
        return sum(1 for r in self.calls if r.method == method and r.url.path == path)

    def handler(self, request: httpx.Request) -> httpx.Response:
        self.calls.append(request)
        queued = self.script[(request.method, request.url.path)]
        if queued:
            reply = queued.pop(0)
            if isinstance(reply, Exception):
                raise reply
            return reply(request) if callable(reply) else reply
        return self.default(request)

    def default(self, request: httpx.Request) -> httpx.Response:
        path, method = request.url.path, request.method
        if (method, path) == ("GET", "/healthz"):
            return httpx.Response(200, json={"status": "ok"})
        if (method, path) == ("GET", "/readyz"):
            return httpx.Response(200, json={"status": "ready", "workers": 1, "workers_ready": 1})
        if (method, path) == ("POST", "/v1/maps"):
            data = uploaded_file(request)
            map_id = hashlib.blake2b(data, digest_size=16).hexdigest()
            new = map_id not in self.maps
            self.maps[map_id] = data
            return httpx.Response(201 if new else 200, json=self.info(map_id))
        if method == "GET" and path.startswith("/v1/maps/"):
            map_id = path.split("/")[3]
            return httpx.Response(200, json=self.info(map_id)) if map_id in self.maps else self.not_found(map_id)
        if (method, path) == ("POST", "/v1/plan"):
            body = json.loads(request.content)
            if body["map_id"] not in self.maps:
                return self.not_found(body["map_id"])
            return httpx.Response(200, json=plan_body(body["map_id"], body["start"], body["goal"]))
        if (method, path) == ("POST", "/v1/plan/batch"):
            body = json.loads(request.content)
            items = []
            for i, q in enumerate(body["queries"]):
                if q["start"] == [0, 0]:
                    items.append({"index": i, "result": None, "error": {
                        "code": "start_occupied", "message": "start [0, 0] is on an obstacle", "field": "start"}})
                else:
                    items.append({"index": i, "result": plan_body(body["map_id"], q["start"], q["goal"]),
                                  "error": None})
            failed = sum(it["error"] is not None for it in items)
            return httpx.Response(200, json={"map_id": body["map_id"], "items": items,
                                             "succeeded": len(items) - failed, "failed": failed})
        if (method, path) == ("GET", "/v1/plan/render"):
            return httpx.Response(200, content=b"\x89PNG\r\n\x1a\n" + b"fake", headers={"content-type": "image/png"})
        return error(404, "not_found", f"no route {method} {path}")

    @staticmethod
    def info(map_id: str) -> dict[str, Any]:
        return {"map_id": map_id, "width": 8, "height": 8, "free_fraction": 0.5, "resolution": None, "nbytes": 8}

    @staticmethod
    def not_found(map_id: str) -> httpx.Response:
        return error(404, "map_not_found", f"map_id {map_id!r} is not known", field="map_id", value=map_id)


class SyncOrAsync:
    """``Planner``'s blocking API over either client: async methods are run to completion."""

    def __init__(self, planner: Planner | AsyncPlanner) -> None:
        self.planner = planner
        self.is_async = isinstance(planner, AsyncPlanner)

    @classmethod
    def make(cls, kind: str, fake: FakeServer, **kwargs: Any) -> SyncOrAsync:
        kwargs.setdefault("retry", FAST_RETRY)
        transport = httpx.MockTransport(fake.handler)
        if kind == "sync":
            return cls(Planner(URL, http_client=httpx.Client(transport=transport), **kwargs))
        return cls(AsyncPlanner(URL, http_client=httpx.AsyncClient(transport=transport), **kwargs))

    def __getattr__(self, name: str) -> Any:
        attr = getattr(self.planner, name)
        if not self.is_async or not callable(attr):
            return attr

        def run(*args: Any, **kwargs: Any) -> Any:
            result = attr(*args, **kwargs)
            return asyncio.run(result) if asyncio.iscoroutine(result) else result
        return run

    def close(self) -> None:
        if self.is_async:
            asyncio.run(self.planner.close())
            asyncio.run(self.planner._client.aclose())
        else:
            self.planner.close()
            self.planner._client.close()
