"""Fixtures for the SDK tests: a scripted fake server behind ``httpx.MockTransport`` (sync and async), and a
real service on 127.0.0.1 (``fusion-planner serve`` in a subprocess), always stopped at the end."""

from __future__ import annotations

import importlib.util
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from .support import FakeServer, SyncOrAsync

ROOT = Path(__file__).resolve().parents[2]
MOVINGAI = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "movingai"


@pytest.fixture(params=["sync", "async"])
def kind(request: pytest.FixtureRequest) -> str:
    return request.param


@pytest.fixture
def fake() -> FakeServer:
    return FakeServer()


@pytest.fixture
def client(kind: str, fake: FakeServer) -> Iterator[SyncOrAsync]:
    """A ``Planner`` or an ``AsyncPlanner`` (driven through the same blocking wrapper) on the fake server,
    with tiny backoffs so the retry tests are fast."""
    c = SyncOrAsync.make(kind, fake)
    yield c
    c.close()


@pytest.fixture(scope="session")
def movingai_dir() -> Path:
    if not (MOVINGAI / "AR0500SR.map").exists() or not (MOVINGAI / "AR0500SR.map.scen").exists():
        pytest.skip(f"Moving AI data not found in {MOVINGAI} (expected ../shared/data/movingai with "
                    "AR0500SR.map and AR0500SR.map.scen)")
    return MOVINGAI


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _server_command(port: int) -> list[str]:
    if (ROOT / "service" / "cli.py").exists():
        return [sys.executable, "-m", "service.cli", "serve", "--host", "127.0.0.1", "--port", str(port),
                "--workers", "2", "--log-level", "warning"]
    # service/cli.py not written yet: the same app through uvicorn's factory mode
    return [sys.executable, "-m", "uvicorn", "--factory", "service.app:create_app", "--host", "127.0.0.1",
            "--port", str(port), "--log-level", "warning"]


@pytest.fixture(scope="session")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A real service on 127.0.0.1 with 2 workers; its base URL."""
    if importlib.util.find_spec("service") is None or not (ROOT / "service" / "app.py").exists():
        pytest.skip("service/ is missing: the real-server tests need the service package (issue 3)")
    port = _free_port()
    log_path = tmp_path_factory.mktemp("service") / "server.log"
    log = log_path.open("w+")
    env = {**os.environ, "FUSION_WORKERS": "2", "FUSION_REQUEST_TIMEOUT_S": "20"}
    proc = subprocess.Popen(_server_command(port), stdout=log, stderr=subprocess.STDOUT, env=env, cwd=ROOT)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 120
        while True:
            if proc.poll() is not None:
                log.seek(0)
                pytest.fail(f"the service exited with {proc.returncode}:\n{log.read()}")
            try:
                if httpx.get(f"{url}/readyz", timeout=2).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            if time.monotonic() > deadline:
                log.seek(0)
                pytest.fail(f"the service was not ready within 120 s:\n{log.read()}")
            time.sleep(0.2)
        yield url
    finally:
        proc.terminate()
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
        log.close()
