"""Helpers shared by the service tests (a uniquely named module: tests/ has no packages)."""

from __future__ import annotations

import contextlib
import os
import shutil
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient

ROOT = Path(__file__).resolve().parents[2]
MOVINGAI = ROOT / ".." / "shared" / "data" / "movingai"


def png(free: np.ndarray) -> bytes:
    """A map image: white = free, black = blocked."""
    return cv2.imencode(".png", np.where(free, 255, 0).astype(np.uint8))[1].tobytes()


def wall_map(size: int = 64, gap: bool = True) -> np.ndarray:
    """Open square with a vertical wall at x = size // 2 (with a gap at the bottom when ``gap``)."""
    free = np.ones((size, size), dtype=bool)
    free[: size - 6 if gap else size, size // 2] = False
    return free


def movingai(name: str) -> Path:
    path = MOVINGAI / name
    if not path.exists():
        pytest.skip(f"Moving AI data {path} is missing (check out ../shared/data/movingai)")
    return path


def longest_query(name: str) -> tuple[list[int], list[int]]:
    rows = [ln.split("\t") for ln in movingai(name + ".map.scen").read_text().splitlines()[1:] if ln.strip()]
    r = max(rows, key=lambda r: float(r[8]))
    return [int(r[4]), int(r[5])], [int(r[6]), int(r[7])]


def wait_ready(client: httpx.Client | TestClient, timeout: float = 60.0, workers: int | None = None) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            r = client.get("/readyz")
            if r.status_code == 200 and (workers is None or r.json()["workers_ready"] == workers):
                return
        except httpx.TransportError:
            pass
        time.sleep(0.1)
    raise TimeoutError("the service did not become ready")


def serpentine(n: int = 1500, pitch: int = 4) -> np.ndarray:
    """A maze of horizontal walls with alternating gaps: the path from (0, 0) to (0, n-1) zigzags through
    every corridor (~n*n/4 cells long): a slow plan (seconds with SLOW_QUERY) without test-only code."""
    free = np.ones((n, n), dtype=bool)
    for i, y in enumerate(range(pitch - 1, n - 1, pitch)):
        free[y, :] = False
        free[y, 0 if i % 2 else n - 1] = True
    return free


# plain A* with the (inadmissible) Manhattan heuristic on serpentine(): about 6 s on a 2-core machine in
# late 2026, mostly key-node reduction of the 560k-cell path; tests never wait for it to finish.
SLOW_QUERY = {"start": [0, 0], "goal": [0, 1499], "options": {"search": "astar", "heuristic": "manhattan"}}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stop(proc: subprocess.Popen) -> None:
    proc.terminate()
    try:
        proc.wait(15)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(5)


@contextlib.contextmanager
def run_server(log_dir: Path, *, workers: int = 2, env: dict[str, str] | None = None,
               port: int | None = None) -> Iterator[tuple[str, subprocess.Popen]]:
    """A real ``fusion-planner serve`` on 127.0.0.1, ready when yielded (url, process); always stopped."""
    port = port or free_port()
    log = (log_dir / f"server-{port}.log").open("w+")
    full_env = {**os.environ, "FUSION_DEBUG_ENDPOINTS": "true", "FUSION_REQUEST_TIMEOUT_S": "20", **(env or {})}
    proc = subprocess.Popen([sys.executable, "-m", "service.cli", "serve", "--host", "127.0.0.1", "--port",
                             str(port), "--workers", str(workers), "--log-level", "warning"],
                            stdout=log, stderr=subprocess.STDOUT, env=full_env, cwd=ROOT)
    url = f"http://127.0.0.1:{port}"
    try:
        with httpx.Client(base_url=url, timeout=5) as c:
            try:
                wait_ready(c, timeout=90)
            except TimeoutError:
                log.seek(0)
                pytest.fail(f"server did not start:\n{log.read()}")
        yield url, proc
    finally:
        _stop(proc)
        log.close()


class RedisServer:
    """A real Debian ``redis-server`` on 127.0.0.1 (no persistence), started and stopped by the tests."""

    def __init__(self, workdir: Path) -> None:
        self.binary = shutil.which("redis-server")
        if not self.binary:
            pytest.skip("redis-server is not installed (.ci/run installs Debian's redis-server)")
        self.workdir, self.port, self.proc = workdir, free_port(), None
        self.url = f"redis://127.0.0.1:{self.port}/0"

    def start(self) -> None:
        self.proc = subprocess.Popen([self.binary, "--port", str(self.port), "--bind", "127.0.0.1", "--save", "",
                                      "--appendonly", "no", "--dir", str(self.workdir)],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        end = time.monotonic() + 10
        while time.monotonic() < end:
            with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", self.port), 0.2) as s:
                s.sendall(b"PING\r\n")
                if s.recv(16).startswith(b"+PONG"):
                    return
            time.sleep(0.05)
        raise TimeoutError("redis-server did not start")

    def stop(self) -> None:
        if self.proc is not None:
            _stop(self.proc)
            self.proc = None
