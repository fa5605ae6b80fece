"""Fixtures: in-process apps (TestClient runs the lifespan, so the pool is real) and a real uvicorn server."""

from __future__ import annotations

import subprocess
from collections.abc import Iterator

import pytest
from fastapi.testclient import TestClient
from service_testlib import png, run_server, wait_ready, wall_map

from service.app import create_app
from service.config import Settings


def _client(**settings: object) -> Iterator[TestClient]:
    app = create_app(Settings(**settings))  # type: ignore[arg-type]
    with TestClient(app, raise_server_exceptions=False) as client:
        wait_ready(client)
        yield client


@pytest.fixture(scope="session")
def client() -> Iterator[TestClient]:
    """Two workers, small limits so the limit errors are cheap to reach."""
    yield from _client(workers=2, debug_endpoints=True, max_upload_bytes=300_000, max_map_pixels=600 * 600,
                       max_batch=5, request_timeout_s=20, max_json_bytes=100_000)


@pytest.fixture(scope="session")
def tight_client() -> Iterator[TestClient]:
    """One worker, no backlog, a short deadline: for 503 overloaded and 504 timeout."""
    yield from _client(workers=1, backlog=0, request_timeout_s=0.4, kill_grace_s=0.0, debug_endpoints=True)


@pytest.fixture
def map_id(client: TestClient) -> str:
    r = client.post("/v1/maps", files={"file": ("wall.png", png(wall_map()), "image/png")})
    assert r.status_code in (200, 201), r.text
    return r.json()["map_id"]


@pytest.fixture(scope="session")
def server_process(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, subprocess.Popen]]:
    """A real ``fusion-planner serve`` on 127.0.0.1 (2 workers), (url, process); always stopped at the end."""
    with run_server(tmp_path_factory.mktemp("server")) as (url, proc):
        yield url, proc


@pytest.fixture(scope="session")
def server(server_process: tuple[str, subprocess.Popen]) -> str:
    return server_process[0]
