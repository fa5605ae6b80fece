"""The SDK needs only httpx, pydantic, numpy and Pillow: ``import clients`` works where the service's and
the planner's dependencies (OpenCV, numba, ...) cannot be imported, and its PNG goes through Pillow."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
BLOCKED = ["fastapi", "uvicorn", "numba", "cv2", "starlette", "prometheus_client", "pydantic_settings",
           "multipart", "planner", "service"]

SCRIPT = textwrap.dedent("""
    import importlib.abc, sys

    BLOCKED = set(sys.argv[1].split(","))

    class Blocker(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in BLOCKED:
                raise ImportError(f"{name} is blocked in this test (not installed)")
            return None

    sys.meta_path.insert(0, Blocker())
    for name in BLOCKED:
        try:
            __import__(name)
        except ImportError:
            pass
        else:
            raise SystemExit(f"the blocker does not work for {name}")

    import httpx
    import numpy as np

    import clients
    import clients.cli
    import clients.loadtest
    from clients import Planner, NoPathError

    def handler(request):
        if request.url.path == "/v1/maps":
            return httpx.Response(201, json={"map_id": "ab" * 16, "width": 4, "height": 3,
                                             "free_fraction": 1.0, "resolution": None, "nbytes": 12})
        if request.url.path == "/v1/plan":
            return httpx.Response(422, json={"error": {"code": "no_path", "message": "no path from a to b"}})
        return httpx.Response(200, json={"status": "ok"})

    planner = Planner("http://x.test", http_client=httpx.Client(transport=httpx.MockTransport(handler)))
    assert planner.health().status == "ok"
    assert planner.upload_map(np.ones((3, 4), bool)).map_id == "ab" * 16
    assert "PIL.PngImagePlugin" in sys.modules  # the array was PNG-encoded by Pillow, not by OpenCV
    assert (clients.decode_png(clients.encode_png(np.eye(3, dtype=bool))) == np.eye(3) * 255).all()
    try:
        planner.plan(np.ones((3, 4), bool), (0, 0), (3, 2))
    except NoPathError as exc:
        assert exc.message == "no path from a to b"
    else:
        raise SystemExit("expected NoPathError")
    loaded = sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED)
    assert not loaded, loaded
    print("isolated ok")
""")


def test_import_clients_without_service_dependencies() -> None:
    proc = subprocess.run([sys.executable, "-c", SCRIPT, ",".join(BLOCKED)], cwd=ROOT, capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "isolated ok" in proc.stdout


def test_models_import_nothing_from_the_project() -> None:
    source = (ROOT / "clients" / "models.py").read_text()
    assert "import planner" not in source and "from planner" not in source
    assert "import service" not in source and "from service" not in source
