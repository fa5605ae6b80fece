"""In-process tests of every route and error code (TestClient: the lifespan and worker pool are real)."""

from __future__ import annotations

import json
import logging
import re

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient
from service_testlib import png, wall_map

from clients import models

PLAN = {"start": [2, 30], "goal": [60, 30]}


def error(r, status: int, code: str) -> dict:
    assert r.status_code == status, r.text[:500]
    body = r.json()["error"]
    assert body["code"] == code, body
    assert body["message"] and body["request_id"]
    return body


def test_health_and_ready(client: TestClient) -> None:
    assert client.get("/healthz").json() == {"status": "ok"}
    r = client.get("/readyz")
    assert r.status_code == 200 and r.json()["status"] == "ready" and r.json()["workers_ready"] == 2


def test_request_id_is_echoed(client: TestClient) -> None:
    r = client.get("/v1/maps/nope", headers={"X-Request-ID": "abc-123"})
    assert r.headers["x-request-id"] == "abc-123"
    assert error(r, 404, "map_not_found")["request_id"] == "abc-123"


def test_upload_is_idempotent(client: TestClient) -> None:
    free = wall_map(40)
    r1 = client.post("/v1/maps", files={"file": ("a.png", png(free), "image/png")})
    r2 = client.post("/v1/maps", files={"file": ("b.png", png(free), "image/png")})
    assert (r1.status_code, r2.status_code) == (201, 200)
    assert r1.json() == r2.json()
    info = r1.json()
    assert (info["width"], info["height"]) == (40, 40)
    assert info["free_fraction"] == pytest.approx(free.mean())
    assert client.get(f"/v1/maps/{info['map_id']}").json() == info


@pytest.mark.parametrize("ext", [".bmp", ".pgm", ".jpg"])
def test_upload_other_formats(client: TestClient, ext: str) -> None:
    img = np.full((30, 50), 255, np.uint8)
    img[:, 20] = 0
    data = cv2.imencode(ext, img)[1].tobytes()
    r = client.post("/v1/maps", files={"file": ("m" + ext, data)})
    assert r.status_code in (200, 201), r.text[:500]
    assert (r.json()["width"], r.json()["height"]) == (50, 30)


def test_upload_movingai(client: TestClient) -> None:
    text = b"type octile\nheight 3\nwidth 4\nmap\n....\n.@@.\n....\n"
    r = client.post("/v1/maps", files={"file": ("m.map", text)})
    assert r.status_code in (200, 201) and r.json()["width"] == 4


def test_map_image_and_delete(client: TestClient) -> None:
    free = wall_map(32)
    map_id = client.post("/v1/maps", files={"file": ("m.png", png(free))}).json()["map_id"]
    r = client.get(f"/v1/maps/{map_id}/image")
    assert r.headers["content-type"] == "image/png"
    img = cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_GRAYSCALE)
    assert np.array_equal(img > 127, free)
    assert client.delete(f"/v1/maps/{map_id}").status_code == 204
    error(client.get(f"/v1/maps/{map_id}"), 404, "map_not_found")
    error(client.get(f"/v1/maps/{map_id}/image"), 404, "map_not_found")
    error(client.delete(f"/v1/maps/{map_id}"), 404, "map_not_found")


def test_upload_errors(client: TestClient) -> None:
    error(client.post("/v1/maps", files={"file": ("e.png", b"")}), 400, "invalid_map")
    broken = png(wall_map())[:40] + b"\x00" * 40  # a PNG header, then garbage
    error(client.post("/v1/maps", files={"file": ("b.png", broken)}), 400, "invalid_map")
    body = error(client.post("/v1/maps", files={"file": ("t.txt", b"hello world")}), 415, "unsupported_media_type")
    assert "hello" in body["message"]
    error(client.post("/v1/maps", json={"file": "x"}), 415, "unsupported_media_type")
    error(client.post("/v1/maps", data={"other": "x"}, files={"nofile": ("x", b"x")}), 422, "validation_error")


def test_upload_too_large(client: TestClient) -> None:
    # more pixels than max_map_pixels (600 x 600), refused from the header: the IHDR is forged, the
    # image data is not even valid
    data = bytearray(png(wall_map(16)))
    data[16:24] = (10_000).to_bytes(4, "big") + (10_000).to_bytes(4, "big")
    body = error(client.post("/v1/maps", files={"file": ("big.png", bytes(data))}), 413, "payload_too_large")
    assert "10000x10000" in body["message"]
    # more bytes than max_upload_bytes (300 kB): a noisy image does not compress
    noisy = np.random.default_rng(0).integers(0, 256, (550, 550), dtype=np.uint8)
    big = cv2.imencode(".bmp", noisy)[1].tobytes()
    error(client.post("/v1/maps", files={"file": ("big.bmp", big)}), 413, "payload_too_large")


def test_plan_and_cache_hit(client: TestClient) -> None:
    free = wall_map(48)
    map_id = client.post("/v1/maps", files={"file": ("c.png", png(free))}).json()["map_id"]
    first = client.post("/v1/plan", json={"map_id": map_id, "start": [2, 20], "goal": [45, 20]})
    assert first.status_code == 200, first.text[:500]
    second = client.post("/v1/plan", json={"map_id": map_id, "start": [2, 20], "goal": [45, 20]})
    a, b = first.json(), second.json()
    assert (a["cache"], b["cache"]) == ("miss", "hit")
    models.PlanResponse.model_validate(a)
    assert a["waypoints"][0] == [2.0, 20.0] and a["waypoints"][-1] == [45.0, 20.0]
    assert a["path_length"] > 43 and a["grid_path"] is None
    assert set(a["timings"]) >= {"field", "astar", "keynodes", "smoothing", "total"}
    assert a["run_time_ms"] == a["timings"]["total"] and a["expansions"] > 0
    with_path = client.post("/v1/plan", json={"map_id": map_id, "start": [2, 20], "goal": [45, 20],
                                              "include_grid_path": True, "options": {"smoothing": "none"}})
    assert with_path.json()["grid_path"][0] == [2, 20]


def test_plan_point_errors(client: TestClient, map_id: str) -> None:
    cases = [([200, 10], [60, 30], "start_outside_map"), ([2, 30], [60, 99], "goal_outside_map"),
             ([32, 10], [60, 30], "start_occupied"), ([2, 30], [32, 10], "goal_occupied")]
    for start, goal, code in cases:
        body = error(client.post("/v1/plan", json={"map_id": map_id, "start": start, "goal": goal}), 422, code)
        assert body["field"] in ("start", "goal")
    body = error(client.post("/v1/plan", json={"map_id": map_id, "start": [200, 10], "goal": [60, 30]}), 422,
                 "start_outside_map")
    assert "start [200, 10] is outside the map of size 64x64" in body["message"]


def test_no_path_and_budget(client: TestClient) -> None:
    closed = client.post("/v1/maps", files={"file": ("w.png", png(wall_map(64, gap=False)))}).json()["map_id"]
    error(client.post("/v1/plan", json={"map_id": closed, **PLAN}), 422, "no_path")
    open_id = client.post("/v1/maps", files={"file": ("o.png", png(wall_map()))}).json()["map_id"]
    body = error(client.post("/v1/plan", json={"map_id": open_id, **PLAN, "options": {"max_expansions": 1}}),
                 422, "budget_exceeded")
    assert "max_expansions=1" in body["message"]


def test_validation_errors(client: TestClient, map_id: str) -> None:
    body = error(client.post("/v1/plan", json={"map_id": map_id, **PLAN, "options": {"bogus": 1}}), 422,
                 "validation_error")
    assert "bogus" in body["message"]
    body = error(client.post("/v1/plan", json={"map_id": map_id, **PLAN, "options": {"step_size": -1}}), 422,
                 "validation_error")
    assert body["field"] == "step_size" and "-1" in body["message"]
    # [x, y, yaw] is a pose (issue 13): four numbers are not
    body = error(client.post("/v1/plan", json={"map_id": map_id, "start": [1, 2, 3, 4], "goal": [1, 1]}), 422,
                 "validation_error")
    assert "start" in body["message"] and "[1, 2, 3, 4]" in body["message"]
    error(client.post("/v1/plan", json={"map_id": map_id, **PLAN, "options": {"heuristic": "x"}}), 422,
          "validation_error")
    error(client.post("/v1/plan", content=b"{not json", headers={"content-type": "application/json"}), 422,
          "validation_error")
    error(client.post("/v1/plan", json={"start": [1, 1], "goal": [2, 2]}), 422, "validation_error")
    error(client.post("/v1/plan", json={"map_id": "unknown", **PLAN}), 404, "map_not_found")
    error(client.post("/v1/plan", content=b"x", headers={"content-type": "text/plain"}), 415,
          "unsupported_media_type")


def test_multipart_single_shot(client: TestClient) -> None:
    free = wall_map(56)
    r = client.post("/v1/plan", files={"map": ("m.png", png(free), "image/png")},
                    data={"request": json.dumps({"start": [2, 30], "goal": [50, 30],
                                                 "options": {"smoothing": "none"}})})
    assert r.status_code == 200, r.text[:500]
    map_id = r.json()["map_id"]
    assert client.get(f"/v1/maps/{map_id}").status_code == 200  # stored for later plans
    error(client.post("/v1/plan", files={"map": ("m.png", png(free))}), 422, "validation_error")
    error(client.post("/v1/plan", data={"request": "{}"}, files={"other": ("x", b"x")}), 422, "validation_error")
    body = error(client.post("/v1/plan", files={"map": ("m.png", png(free))},
                             data={"request": json.dumps({"map_id": "x", "start": [2, 30], "goal": [50, 30]})}),
                 422, "validation_error")
    assert "map_id" in body["message"]


def test_batch(client: TestClient, map_id: str) -> None:
    r = client.post("/v1/plan/batch", json={"map_id": map_id, "queries": [
        {"start": [2, 30], "goal": [60, 30]}, {"start": [32, 10], "goal": [60, 30]},
        {"start": [2, 2], "goal": [3, 3]}]})
    assert r.status_code == 200, r.text[:500]
    body = models.BatchResponse.model_validate(r.json())
    assert (body.succeeded, body.failed) == (2, 1)
    assert body.items[1].error is not None and body.items[1].error.code == "start_occupied"
    assert body.items[0].result is not None and body.items[2].result is not None
    too_many = [{"start": [2, 30], "goal": [60, 30]}] * 6
    body = error(client.post("/v1/plan/batch", json={"map_id": map_id, "queries": too_many}), 422,
                 "validation_error")
    assert "max_batch=5" in body["message"]
    error(client.post("/v1/plan/batch", json={"map_id": map_id, "queries": []}), 422, "validation_error")
    error(client.post("/v1/plan/batch", json={"map_id": "nope", "queries": too_many[:1]}), 404, "map_not_found")


def test_render(client: TestClient, map_id: str) -> None:
    r = client.get("/v1/plan/render", params={"map_id": map_id, "start": "2,30", "goal": "60,30", "scale": 2,
                                              "options": json.dumps({"smoothing": "apf"})})
    assert r.status_code == 200 and r.headers["content-type"] == "image/png"
    img = cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (128, 128, 3)
    error(client.get("/v1/plan/render", params={"map_id": map_id, "start": "2;30", "goal": "60,30"}), 422,
          "validation_error")
    error(client.get("/v1/plan/render", params={"map_id": map_id, "start": "2,30", "goal": "60,30",
                                                "options": '{"nope": 1}'}), 422, "validation_error")
    error(client.get("/v1/plan/render", params={"map_id": map_id, "start": "2,30"}), 422, "validation_error")
    error(client.get("/v1/plan/render", params={"map_id": map_id, "start": "32,10", "goal": "60,30"}), 422,
          "start_occupied")


def test_render_takes_poses_as_the_json_routes_do(client: TestClient, map_id: str) -> None:
    """'X,Y,YAW' is a pose: a start heading away from the goal bends the drawn path as it bends the plan's."""
    def render(start: str, goal: str = "60,30"):  # noqa: ANN202
        return client.get("/v1/plan/render", params={"map_id": map_id, "start": start, "goal": goal, "scale": 1})

    plain, turned = render("2,50"), render("2,50,1.5708")
    assert plain.status_code == turned.status_code == 200
    assert turned.content != plain.content  # the heading changed the drawing
    bent = client.post("/v1/plan", json={"map_id": map_id, "start": [2, 50, 1.5708], "goal": [60, 30]}).json()
    straight = client.post("/v1/plan", json={"map_id": map_id, "start": [2, 50], "goal": [60, 30]}).json()
    assert bent["waypoints"] != straight["waypoints"]  # as the plan's path
    for bad in ("2,30,nan", "2,30,1,4", "2"):
        body = error(render(bad), 422, "validation_error")
        assert body["field"] == "start" and bad in body["message"]


def test_framework_errors_have_the_shape(client: TestClient) -> None:
    body = error(client.get("/nowhere"), 404, "not_found")
    assert "/nowhere" in body["message"]
    error(client.put("/v1/plan"), 405, "method_not_allowed")
    big = b"x" * 400_000  # over max_upload_bytes + multipart slack
    error(client.post("/v1/plan", content=big, headers={"content-type": "application/json"}), 413,
          "payload_too_large")

    def chunks():
        for _ in range(8):
            yield b"x" * 60_000

    error(client.post("/v1/plan", content=chunks(), headers={"content-type": "application/json"}), 413,
          "payload_too_large")


def test_internal_error_is_logged(client: TestClient, map_id: str, monkeypatch: pytest.MonkeyPatch,
                                  caplog: pytest.LogCaptureFixture) -> None:
    store = client.app.state.fusion.store

    def broken(map_id: str) -> None:
        raise RuntimeError("store is broken")

    monkeypatch.setattr(store, "get", broken)
    monkeypatch.setattr(store, "peek", broken)  # the routes look in-process first
    with caplog.at_level(logging.ERROR, logger="service"):
        r = client.get(f"/v1/maps/{map_id}")
    body = error(r, 500, "internal")
    assert body["request_id"] in body["message"]
    assert any("store is broken" in (rec.exc_text or "") or rec.exc_info for rec in caplog.records)


def test_metrics(client: TestClient, map_id: str) -> None:
    client.post("/v1/plan", json={"map_id": map_id, **PLAN})
    text = client.get("/metrics").text
    for name in ("fusion_http_requests_total", "fusion_http_request_duration_seconds_bucket",
                 "fusion_plan_stage_duration_seconds_bucket", "fusion_cache_lookups_total",
                 "fusion_cache_bytes", "fusion_pool_queue_depth", "fusion_pool_busy_workers"):
        assert name in text, name
    assert 'route="/v1/plan",status="200"' in text
    assert 'route="/v1/maps/{map_id}"' in text or "/v1/maps/{map_id}" not in text
    assert 'stage="astar"' in text and 'cache="store"' in text


def test_docs_are_served_locally(client: TestClient) -> None:
    for page in ("/docs", "/redoc"):
        html = client.get(page).text
        urls = re.findall(r"""(?:src|href)\s*=\s*["']([^"']+)["']""", html)
        urls += re.findall(r"""url\s*:\s*['"]([^'"]+)['"]""", html)
        assert urls, page
        assert not re.search(r"https?://", html.replace("http://www.w3.org", "")), page
        for url in urls:
            assert url.startswith("/"), url
            r = client.get(url)
            assert r.status_code == 200 and r.content, url
    spec = client.get("/openapi.json").json()
    assert "/v1/plan" in spec["paths"] and "/v1/maps/{map_id}/image" in spec["paths"]


def test_openapi_matches_wire_models(client: TestClient) -> None:
    schemas = client.get("/openapi.json").json()["components"]["schemas"]
    for model in (models.PlanResponse, models.MapInfo, models.BatchRequest, models.BatchResponse,
                  models.PlanOptions, models.ErrorResponse):
        mine = model.model_json_schema(ref_template="#/components/schemas/{model}")
        served = schemas[model.__name__]
        assert set(served["properties"]) == set(mine["properties"]), model.__name__
        assert bool(served.get("examples")) == bool(mine.get("examples"))  # /docs shows them
    body = client.get("/openapi.json").json()["paths"]["/v1/plan"]["post"]["requestBody"]["content"]
    assert {"application/json", "multipart/form-data"} <= set(body)
