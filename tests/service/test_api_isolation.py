"""The API process needs neither numba nor OpenCV (issue 14): the app is built, a map is stored and a plan is
served through a real worker pool in a process where importing numba, cv2 or the planner fails. Only the
planner workers (spawned, fresh interpreters) import them. Bad options are refused by the planner in the
worker (the one place for their ranges), naming the field and the value.

The first test blocks the whole planner package and puts the map into the store directly (the app, the plan
route and the pool need nothing of it); the second blocks only numba and OpenCV and goes through an upload
(decoded in the decoder's own process, service/decoder.py), the map image, the render and the cost layer."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
BLOCKED = ["numba", "cv2", "planner"]

SCRIPT = textwrap.dedent("""
    import importlib.abc, sys

    BLOCKED = set(sys.argv[1].split(","))

    class Blocker(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in BLOCKED:
                raise ImportError(f"{name} is blocked in the API process")
            return None

    sys.meta_path.insert(0, Blocker())
    for name in BLOCKED:
        try:
            __import__(name)
        except ImportError:
            pass
        else:
            raise SystemExit(f"the blocker does not work for {name}")

    import numpy as np
    from fastapi.testclient import TestClient

    from service.app import create_app
    from service.config import Settings
    from service.store import StoredMap

    free = np.ones((20, 30), dtype=bool)
    free[2:18, 15] = False  # a wall with gaps at the top and bottom rows
    app = create_app(Settings(workers=1, start_method="spawn"))
    with TestClient(app) as client:
        for _ in range(600):
            if client.get("/readyz").status_code == 200:
                break
            import time; time.sleep(0.1)
        else:
            raise SystemExit("the pool did not become ready")
        map_id = "f" * 32
        app.state.fusion.store.put(StoredMap.from_free(map_id, free))
        r = client.post("/v1/plan", json={"map_id": map_id, "start": [2, 10], "goal": [27, 10]})
        assert r.status_code == 200, r.text
        body = r.json()
        assert body["waypoints"][0] == [2.0, 10.0] and body["path_length"] > 25, body
        r = client.post("/v1/plan/batch", json={"map_id": map_id, "queries": [
            {"start": [2, 10], "goal": [27, 10]}, {"start": [2, 10], "goal": [15, 10]}]})
        items = r.json()["items"]
        assert r.status_code == 200 and items[0]["error"] is None, r.text
        assert items[1]["error"]["code"] == "goal_occupied", r.text
        r = client.post("/v1/plan", json={"map_id": map_id, "start": [2, 10], "goal": [27, 10],
                                          "options": {"step_size": 50.0}})
        error = r.json()["error"]
        assert r.status_code == 422 and error["code"] == "validation_error", r.text
        assert error["field"] == "step_size" and error["value"] == 50.0, error
        r = client.get("/v1/plan/render", params={"map_id": map_id, "start": "2,10", "goal": "27,10"})
        assert r.status_code == 200 and r.content[:8] == b"\\x89PNG\\r\\n\\x1a\\n", r.text[:200]
    loaded = sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED)
    assert not loaded, loaded
    print("ok")
""")


def test_the_api_process_serves_plans_without_numba_opencv_or_the_planner() -> None:
    proc = subprocess.run([sys.executable, "-c", SCRIPT, ",".join(BLOCKED)], cwd=ROOT, capture_output=True,
                          text=True, timeout=240)
    assert proc.returncode == 0 and proc.stdout.strip().endswith("ok"), proc.stdout[-2000:] + proc.stderr[-4000:]


UPLOAD_SCRIPT = SCRIPT.split("    import numpy as np", 1)[0] + textwrap.dedent("""
    import time

    import numpy as np
    from fastapi.testclient import TestClient

    from clients._png import encode_png
    from service.app import create_app
    from service.config import Settings

    free = np.full((20, 30), 255, dtype=np.uint8)
    free[2:18, 15] = 0  # a wall with gaps at the top and bottom rows
    app = create_app(Settings(workers=1, start_method="spawn"))
    with TestClient(app) as client:
        for _ in range(600):
            if client.get("/readyz").status_code == 200:
                break
            time.sleep(0.1)
        else:
            raise SystemExit("the pool did not become ready")
        r = client.post("/v1/maps", files={"file": ("wall.png", encode_png(free))})
        assert r.status_code == 201, r.text
        map_id = r.json()["map_id"]
        r = client.post("/v1/plan", json={"map_id": map_id, "start": [2, 10], "goal": [27, 10],
                                          "options": {"inflation_radius": 3.0, "cost_travel_multiplier": 1.0}})
        assert r.status_code == 200 and r.json()["path_cost"] > 25, r.text
        for path, params in ((f"/v1/maps/{map_id}/image", {}), ("/v1/plan/render", {
                "map_id": map_id, "start": "2,10", "goal": "27,10"}), (f"/v1/maps/{map_id}/costs.png", {
                "options": '{"inflation_radius": 3.0}'})):
            r = client.get(path, params=params)
            assert r.status_code == 200 and r.content[:8] == b"\\x89PNG\\r\\n\\x1a\\n", (path, r.text[:200])
        r = client.post("/v1/maps", files={"file": ("bad.png", b"\\x89PNG\\r\\n\\x1a\\n" + b"\\x00" * 40)})
        assert r.status_code == 400 and r.json()["error"]["code"] == "invalid_map", r.text
    loaded = sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED)
    assert not loaded, loaded
    print("ok")
""")


def test_the_api_process_takes_uploads_without_numba_or_opencv() -> None:
    proc = subprocess.run([sys.executable, "-c", UPLOAD_SCRIPT, "numba,cv2"], cwd=ROOT, capture_output=True,
                          text=True, timeout=240)
    assert proc.returncode == 0 and proc.stdout.strip().endswith("ok"), proc.stdout[-2000:] + proc.stderr[-4000:]
