"""Helpers shared by the service tests (a uniquely named module: tests/ has no packages)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.servers import RedisServer, free_port, run_server, wait_ready  # noqa: F401 (re-exported)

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


def serpentine(n: int = 2000, pitch: int = 4) -> np.ndarray:
    """A maze of horizontal walls with alternating gaps: the path from (0, 0) to (0, n-1) zigzags through
    every corridor (~n*n/4 cells long): a slow plan (seconds with SLOW_QUERY) without test-only code."""
    free = np.ones((n, n), dtype=bool)
    for i, y in enumerate(range(pitch - 1, n - 1, pitch)):
        free[y, :] = False
        free[y, 0 if i % 2 else n - 1] = True
    return free


# plain A* with the (inadmissible) Manhattan heuristic on serpentine(): about 6 s on a 2-core machine in
# late 2026, mostly key-node reduction of the 1M-cell path (a key node's scan checks every later cell: no
# shortest-path skip); tests never wait for it to finish. (The map was 1500 a side until the key nodes'
# blocked-cell memo made that plan 3x faster, too quick for a 3 s deadline.)
SLOW_QUERY = {"start": [0, 0], "goal": [0, 1999], "options": {"search": "astar", "heuristic": "manhattan"}}
