"""Fixtures for the SDK tests: a scripted fake server behind ``httpx.MockTransport`` (sync and async), and a
real service on 127.0.0.1 (``fusion-planner serve`` in a subprocess), always stopped at the end."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.servers import run_server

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


@pytest.fixture(scope="session")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A real service on 127.0.0.1 with 2 workers; its base URL."""
    with run_server(tmp_path_factory.mktemp("service"), workers=2) as (url, _):
        yield url
